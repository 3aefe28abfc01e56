"""``gshoi dataset show``: one contact sheet per grasp kind, and a sequence's video with the object moving.

The dataset is written by hand with :class:`DatasetWriter` (no fits, no grasp synthesis): a
blue box and a torus, hands in a fixed pose beside them, tracks of format 2 whose object
slides (and turns) through the world, or stays put.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest
import torch
from PIL import Image, ImageSequence

from gshoi.data.dataset import DatasetWriter
from gshoi.data.families import make_object
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

FRAMES = 8
KINDS = {"box-0000": ("power", "pinch"), "torus-0000": ("power", "hook")}
SLIDE = 0.12  # metres the moving object travels along world +y


def _track(hand, oid: str, *, moving: bool, turn: float = 0.0, noise: float = 0.0) -> PoseTrack:
    """The hand held still beside the object (object frame); the object slides SLIDE along +y (and
    turns ``turn`` rad about z) in the world when ``moving``."""
    pose = torch.zeros(FRAMES, 16, 3)
    trans = torch.tensor([-0.2, 0.0, 0.02]).repeat(FRAMES, 1) + noise
    s = np.linspace(0.0, 1.0, FRAMES, dtype=np.float32)[:, None]
    rot = (s * np.array([0.0, 0.0, turn], np.float32)) if moving else None
    shift = (s * np.array([0.0, SLIDE, 0.0], np.float32)) if moving else None
    phase = np.minimum(np.arange(FRAMES) * 5 // FRAMES, 4).astype(np.int8)
    return PoseTrack.from_pose(hand, pose, trans, object_id=oid, fps=10.0, object_rot=rot, object_trans=shift,
                               phase=phase)  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from gshoi.hand import OpenHand

    root = tmp_path_factory.mktemp("show") / "ds"
    hand = OpenHand()
    w = DatasetWriter(root)
    box = make_object("box", 0)
    box.visual.vertex_colors = np.tile([0, 0, 255, 255], (len(box.vertices), 1)).astype(np.uint8)
    w.add_object("box-0000", box, split="train", meta={"family": "box"})
    w.add_object("torus-0000", make_object("torus", 0), split="test", meta={"family": "torus"})
    for oid, kinds in KINDS.items():
        for k, kind in enumerate(kinds):
            gt = _track(hand, oid, moving=True)
            w.add_sequence(f"{oid}_g{k:02d}", oid, gt, _track(hand, oid, moving=True, noise=0.004), kind=kind)
    w.add_sequence("box-0000_turn", "box-0000", _track(hand, "box-0000", moving=True, turn=math.pi / 2))
    w.add_sequence("box-0000_still", "box-0000", _track(hand, "box-0000", moving=False))
    w.write_manifest()
    return root


def _show(argv):
    from gshoi.cli.dataset import register

    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="cmd", required=True))
    args = p.parse_args(["dataset", "show", *map(str, argv)])
    return args.func(args)


def test_one_sheet_per_kind_present(dataset, tmp_path, capsys):
    size = 64
    assert (
        _show([dataset, "--out", tmp_path / "sheet.png", "--by-kind", "--size", size, "--per-object", 1]) == 0
    )
    printed = capsys.readouterr().out.split()
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["sheet_hook.png", "sheet_pinch.png", "sheet_power.png"]
    assert sorted(printed) == sorted(str(tmp_path / n) for n in names)
    rows = {"power": 2, "pinch": 1, "hook": 1}  # objects with a sequence of the kind
    for kind, n in rows.items():
        img = np.asarray(Image.open(tmp_path / f"sheet_{kind}.png").convert("RGB"))
        assert img.shape == (n * size, 2 * size, 3), kind  # gt and noisy cells
    from gshoi.data.contact_sheet import render_kind_sheets

    res = render_kind_sheets(dataset, tmp_path / "k.png", per_object=2, size=48, split="test")
    assert list(res) == ["power", "hook"]  # the synthesiser's order; only the test split's kinds
    assert res["hook"]["sequences"] == ["torus-0000_g01"] and res["hook"]["objects"] == ["torus-0000"]


def _gif(path) -> list[np.ndarray]:
    with Image.open(path) as im:
        return [np.asarray(f.convert("RGB")).astype(int) for f in ImageSequence.Iterator(im)]


def _centroid(mask: np.ndarray) -> np.ndarray:
    assert mask.sum() > 20, "nothing of it in view"
    return np.argwhere(mask).mean(0)


def _blue(img):
    return img[..., 2] > 2 * np.maximum(img[..., 0], img[..., 1]) + 30


def _skin(img):  # the GT hand's tone, shaded: red > green > blue, warm
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (r > g + 12) & (g > b + 8) & (r > 80)


def test_video_of_a_moving_object(dataset, tmp_path):
    gif = tmp_path / "clip.gif"
    assert _show([dataset, "--video", "box-0000_g00", "--out", gif, "--size", 96, "--quiet"]) == 0
    frames = _gif(gif)
    assert len(frames) == FRAMES and frames[0].shape == (96, 96, 3)
    with Image.open(gif) as im:
        assert im.info["duration"] == 100  # the track's 10 fps
    # The object slid 12 cm: its pixels moved; the hand, held in the object's frame, went with it.
    obj = _centroid(_blue(frames[-1])) - _centroid(_blue(frames[0]))
    hand = _centroid(_skin(frames[-1])) - _centroid(_skin(frames[0]))
    assert np.linalg.norm(obj) > 8
    assert hand @ obj / (np.linalg.norm(hand) * np.linalg.norm(obj)) > 0.9
    assert 0.5 < np.linalg.norm(hand) / np.linalg.norm(obj) < 2.0
    # A still object (as a version-1 track loads): the object's pixels do not move.
    still = tmp_path / "still.gif"
    _show([dataset, "--video", "box-0000_still", "--out", still, "--size", 96, "--quiet"])
    a, b = _gif(still)[0], _gif(still)[-1]
    body = slice(16, None)  # below the caption strip (frame number, phase)
    assert (_blue(a)[body] == _blue(b)[body]).all() and _blue(a).sum() > 20


def test_video_turns_the_object_and_writes_mp4(dataset, tmp_path):
    av = pytest.importorskip("av")
    from gshoi.data.contact_sheet import render_sequence_video

    res = render_sequence_video(
        dataset, "box-0000_turn", tmp_path / "turn.mp4", size=64, fps=5, progress=False
    )
    assert res["frames"] == FRAMES and not res["static"]
    with av.open(res["path"]) as f:
        decoded = [fr.to_ndarray(format="rgb24").astype(int) for fr in f.decode(video=0)]
    assert len(decoded) == FRAMES and decoded[0].shape == (64, 64, 3)
    first, last = _blue(decoded[0]), _blue(decoded[-1])
    assert (first ^ last).sum() > 0.2 * max(first.sum(), last.sum())  # turned a quarter and slid
    with pytest.raises(GshoiError, match="even"):
        render_sequence_video(dataset, "box-0000_turn", tmp_path / "odd.mp4", size=65, progress=False)
    with pytest.raises(GshoiError, match=r"use a \.gif or"):
        render_sequence_video(dataset, "box-0000_turn", tmp_path / "clip.avi", progress=False)
    with pytest.raises(GshoiError, match="no sequence"):
        render_sequence_video(dataset, "nope", tmp_path / "x.gif", progress=False)
    with pytest.raises(GshoiError, match="not both"):
        _show([dataset, "--video", "box-0000_turn", "--by-kind", "--out", tmp_path / "x.gif"])
