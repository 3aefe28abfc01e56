"""The gshoi command line: hand info, hand render, demo, error handling."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from gshoi.cli import main


def test_hand_info_json(capsys):
    assert main(["hand", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert len(info["keypoint_names"]) == 21 and info["keypoint_names"][0] == "wrist"
    assert len(info["bone_lengths_mm"]) == 20
    assert all(5.0 < v < 80.0 for v in info["bone_lengths_mm"].values())
    for finger, d in info["finger_lengths"].items():
        assert abs(d["phalanges_mm"] - d["published_mean_mm"]) < 0.15 * d["published_mean_mm"], finger
    assert set(info["joint_limits_deg"]["index_pip"]) == {"twist_x", "abduction_y", "flexion_z"}


def test_hand_render_writes_hand_pictures(tmp_path, capsys):
    rc = main(
        [
            "hand",
            "render",
            "--out",
            str(tmp_path),
            "--poses",
            "open,fist",
            "--views",
            "palm,side",
            "--size",
            "96",
        ]
    )
    assert rc == 0
    files = sorted(p.name for p in tmp_path.glob("*.png"))
    assert files == sorted(["hand_open_palm.png", "hand_open_side.png", "hand_fist_palm.png",
                            "hand_fist_side.png", "hand_poses.png"])  # fmt: skip
    open_palm = np.asarray(Image.open(tmp_path / "hand_open_palm.png"))
    fist_palm = np.asarray(Image.open(tmp_path / "hand_fist_palm.png"))
    assert open_palm.shape == (96, 96, 3)
    covered = (open_palm < 250).any(-1).mean()
    assert 0.1 < covered < 0.8  # a hand, not an empty or a full frame
    assert not np.array_equal(open_palm, fist_palm)


def test_demo_prints_keypoints_and_bones(tmp_path, capsys):
    assert main(["hand", "demo", "--out", str(tmp_path), "--size", "64"]) == 0
    out = capsys.readouterr().out
    assert "bone lengths (mm)" in out and "keypoints of 'pinch'" in out
    record = json.loads((tmp_path / "keypoints_mm.json").read_text())
    assert set(record) == {"open", "fist", "pinch", "grasp"}
    wrist = record["open"]["wrist"]
    assert wrist == [0.0, 0.0, 0.0]
    assert (tmp_path / "hand_poses.png").exists()


def test_user_errors_exit_2_without_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "gshoi.cli", "hand", "render", "--out", str(tmp_path), "--poses", "bogus"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "unknown or no pose names ['bogus']" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "gshoi.cli", "hand", "info", "--model", str(tmp_path / "MANO_RIGHT.pkl")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "MANO_RIGHT.pkl" in proc.stderr


def test_registration_imports_nothing_heavy():
    """`gshoi --help` must stay fast: no torch, mujoco, numba, device packages, sim or hardware."""
    code = (
        "import sys; from gshoi.cli.main import build_parser; build_parser(); "
        "print(sorted(k for k in ('torch', 'mujoco', 'numba', 'serial', 'dynamixel_sdk', 'hid', "
        "'websockets', 'trimesh', 'sim', 'hardware') if k in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_old_command_names_are_hidden_aliases(caplog, capsys):
    from gshoi.cli.main import ALIASES, _expand_alias, build_parser

    assert _expand_alias(["-v", "sim-eval", "--frames", "last"]) == ["-v", "sim", "eval", "--frames", "last"]
    assert "deprecated; use 'gshoi sim eval'" in caplog.text
    assert _expand_alias(["demo", "sim-eval"]) == ["demo", "sim-eval"]  # only the command word
    help_text = build_parser().format_help()
    for old, new in ALIASES.items():
        assert old not in help_text and new[0] in help_text
        with pytest.raises(SystemExit):  # the alias reaches the new command's own parser
            main([old, "--help"])
        assert f"gshoi {' '.join(new)}" in capsys.readouterr().out
