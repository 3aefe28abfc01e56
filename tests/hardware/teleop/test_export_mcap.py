"""MCAP export of teleop recordings (hardware/teleop/export_mcap.py): a real stepped run with a
trigger, recorded, exported and read back with mcap's own reader; a torn tail; the CLI."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from helpers import tick_steps

from hardware.servo.config import load_servo_config
from hardware.servo.null import NullServoHand
from hardware.teleop.config import TeleopConfig
from hardware.teleop.loop import Step, TeleopLoop
from hardware.teleop.record import CHUNK_HEAD, MAGIC, read_recording
from hardware.trackers.base import HandFrame

pytestmark = pytest.mark.usefixtures("one_torch_thread")
mcap_reader = pytest.importorskip("mcap.reader")
HAND = load_servo_config("configs/leap_hand.yaml")
NAN_FRAME = 12  # a frame with a NaN keypoint: refused by the loop, kept raw in the recording


def steps(rate: float = 120.0, fps: float = 30.0) -> list[Step]:
    """The demo track's keypoints as 30 Hz tracker frames ticked at 120 Hz; a trigger and a release."""
    from gshoi.data.track import PoseTrack

    kp = np.asarray(PoseTrack.load("gshoi/assets/demo/gt.npz").keypoints, dtype=np.float64)
    frames = []
    for i, k in enumerate(kp):
        k = k.copy()
        if i == NAN_FRAME:
            k[8] = np.nan
        frames.append(HandFrame(100.0 + i / fps, k, np.ones(21), "right", "test", i + 1))
    out = tick_steps(frames, rate, 100.0, int(len(kp) / fps * rate) + 1)
    out[80].events = ("trigger",)
    out[140].events = ("release",)
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A recording of a real stepped run (trigger mode, a stub denoiser) and the commands sent."""
    path = tmp_path_factory.mktemp("mcap") / "run.gstl"
    goal = np.clip(np.full(16, 0.6), HAND.lower, HAND.upper)

    def denoise(poses, trans, fps):
        return goal, poses[-1] + 0.01, trans[-1]

    cfg = TeleopConfig(reengage_s=0.1, ramp_s=0.2, denoise="trigger", trigger_ease_s=0.2, denoise_frames=6)
    loop = TeleopLoop(None, NullServoHand(HAND), cfg, record=path, status=False, denoise_fn=denoise)
    cmds = []
    tick = loop.tick
    loop.tick = lambda s: cmds.append(tick(s)) or cmds[-1]
    loop.run_stepped(steps())
    return path, np.array(cmds)


def read_mcap(path) -> tuple[dict, dict[str, list]]:
    """(the summary, {topic: [(log_time, publish_time, sequence, schema name, decoded body)]})."""
    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        reader = mcap_reader.make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            json.loads(schema.data)  # a JSON schema
            row = (msg.log_time, msg.publish_time, msg.sequence, schema.name, json.loads(msg.data))
            out.setdefault(channel.topic, []).append(row)
    return {"summary": summary, "meta": meta}, out


def nan_to_none(a) -> list:
    return [None if not np.isfinite(x) else float(x) for x in np.ravel(a)]


def test_a_recorded_run_exports_to_mcap_with_every_value(recorded, tmp_path):
    from hardware.teleop.export_mcap import recording_to_mcap

    path, cmds = recorded
    rec = read_recording(path)
    counts = recording_to_mcap(path, tmp_path / "run.mcap")
    info, topics = read_mcap(tmp_path / "run.mcap")
    n_ticks = len(steps())
    # what the run did, independently of the file: one tick per step, 40 frames, the loop's commands
    assert rec.num_ticks == n_ticks == len(cmds) and len(rec.frame_time) == 40
    assert counts["ticks"] == n_ticks and counts["frames"] == 40 and not counts["torn"] and counts["clean"]
    assert {k: len(v) for k, v in topics.items() if v} == {k: v for k, v in counts["messages"].items() if v}
    stats = info["summary"].statistics
    assert stats.message_count == counts["total_messages"] == sum(len(v) for v in topics.values())

    cmd = topics["/servo/command"]
    assert len(cmd) == n_ticks and all(r[3] == "gshoi.teleop.JointState" for r in cmd)
    assert all(r[4]["name"] == list(HAND.joint_names) for r in cmd)
    assert np.array_equal(np.array([r[4]["position"] for r in cmd]), cmds)  # bit for bit (JSON floats)
    times = [round((100.0 + n / 120.0) * 1e9) for n in range(n_ticks)]
    assert (
        [r[0] for r in cmd] == times
        and [r[1] for r in cmd] == times
        and [r[2] for r in cmd] == list(range(n_ticks))
    )

    ticks = topics["/teleop/tick"]
    assert [r[4]["index"] for r in ticks] == list(range(n_ticks))
    assert ticks[0][4]["state"] == "wait" and "track" in {r[4]["state"] for r in ticks}
    lat = np.array([np.nan if r[4]["latency_ms"] is None else r[4]["latency_ms"] for r in ticks])
    assert np.allclose(lat, rec.ticks["latency_s"] * 1e3, equal_nan=True) and np.isfinite(lat).sum() > 20
    assert [r[4]["trigger"] for r in ticks] == [bool(f & 4) for f in rec.ticks["flags"]]
    assert ticks[0][4]["timestamp"] == {"sec": 100, "nsec": 0}

    frames = topics["/tracker/frame"]
    assert [r[4]["seq"] for r in frames] == list(range(1, 41))
    assert [r[0] for r in frames] == [round((100.0 + i / 30.0) * 1e9) for i in range(40)]
    for i, r in enumerate(frames):
        assert nan_to_none(np.array(r[4]["keypoints"], dtype=float)) == nan_to_none(rec.keypoints[i])
    assert frames[NAN_FRAME][4]["keypoints"][8] == [None, None, None]
    hand = topics["/tracker/hand"]
    assert len(hand) == 40 and hand[0][3] == "foxglove.SceneUpdate"
    ent = hand[0][4]["entities"][0]
    assert len(ent["spheres"]) == 21 and len(ent["lines"][0]["points"]) == 2 * 20  # 20 bones
    ent = hand[NAN_FRAME][4]["entities"][0]  # index tip (8) is NaN: no sphere, no DIP→tip bone
    assert len(ent["spheres"]) == 20 and len(ent["lines"][0]["points"]) == 2 * 19
    p0 = ent["lines"][0]["points"][0]
    assert [p0["x"], p0["y"], p0["z"]] == rec.keypoints[NAN_FRAME, 0].tolist()  # wrist → thumb CMC

    solved = np.isfinite(rec.ticks["ik_pose"]).all((1, 2))
    ik = topics["/teleop/ik_pose"]
    assert len(ik) == solved.sum() > 20
    assert np.array_equal(np.array([r[4]["pose"] for r in ik]), rec.ticks["ik_pose"][solved])
    den = np.isfinite(rec.ticks["denoised_pose"]).all((1, 2))
    assert len(topics["/teleop/denoised"]) == den.sum() > 10
    got = np.array([r[4]["pose"] for r in topics["/teleop/denoised"]])
    assert np.array_equal(got, rec.ticks["denoised_pose"][den])
    has_target = np.isfinite(rec.ticks["target"]).all(1)
    assert len(topics["/servo/target"]) == has_target.sum()

    events = topics["/teleop/events"]
    assert [r[4]["kind"] for r in events] == [e["kind"] for e in rec.events]
    assert [r[4]["kind"] for r in events] == ["trigger", "release"]
    assert [r[0] for r in events] == [round(e["t"] * 1e9) for e in rec.events]
    header = json.loads(info["meta"]["gshoi.recording"]["header"])
    assert header["joint_names"] == list(HAND.joint_names) and info["meta"]["gshoi.recording"]["end"]


def count_chunks(data: bytes) -> dict[bytes, int]:
    """Complete chunks by type, walking the layout independently of the reader."""
    pos, out = len(MAGIC), {}
    while pos + CHUNK_HEAD.size <= len(data):
        kind, n, _ = CHUNK_HEAD.unpack_from(data, pos)
        if pos + CHUNK_HEAD.size + n > len(data):
            break
        out[kind] = out.get(kind, 0) + 1
        pos += CHUNK_HEAD.size + n
    return out


def test_a_torn_recording_exports_what_is_readable(recorded, tmp_path):
    from hardware.teleop.export_mcap import recording_to_mcap

    path, cmds = recorded
    data = path.read_bytes()
    cut = int(len(data) * 0.6) + 7  # mid-chunk, as after a kill -9
    torn = tmp_path / "torn.gstl"
    torn.write_bytes(data[:cut])
    whole = count_chunks(data[:cut])
    counts = recording_to_mcap(torn, tmp_path / "torn.mcap")
    _, topics = read_mcap(tmp_path / "torn.mcap")
    assert counts["torn"] and not counts["clean"] and counts["dropped_bytes"] > 0
    assert len(topics["/teleop/tick"]) == whole[b"T"] < len(cmds)
    assert len(topics["/tracker/frame"]) == whole[b"F"]
    got = np.array([r[4]["position"] for r in topics["/servo/command"]])
    assert np.array_equal(got, cmds[: whole[b"T"]])


def test_the_cli_exports_and_refuses_bad_arguments(recorded, tmp_path, capsys, monkeypatch):
    from gshoi.cli.main import main

    path, _ = recorded
    out = tmp_path / "cli.mcap"
    assert main(["teleop-export", str(path), str(out)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["path"] == str(out) and report["bytes"] == out.stat().st_size > 0
    assert main(["teleop-export", str(path), str(tmp_path / "x.gstl")]) == 2
    assert "must end in .mcap" in capsys.readouterr().err
    assert main(["teleop-export", str(tmp_path / "missing.gstl"), str(out)]) == 2
    assert "no such recording" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "mcap", None)  # as if the extra were not installed
    assert main(["teleop-export", str(path), str(out)]) == 2
    assert "pip install 'gshoi[mcap]'" in capsys.readouterr().err
