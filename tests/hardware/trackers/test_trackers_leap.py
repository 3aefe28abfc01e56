"""Leap Motion trackers: the v6 WebSocket client against the emulator, the frame mapping."""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest
from helpers import wait_until

from gshoi.errors import GshoiError
from gshoi.hand import OpenHand
from hardware.emulators.leap_ws_server import GARBAGE_KINDS, LeapWsEmulator
from hardware.trackers import open_tracker
from hardware.trackers.leap_frame import LeapTransform
from hardware.trackers.leap_ws import LeapParseError, backoff_delays, parse_leap_message

FPS = 100.0


def _leap_to_gshoi(p_mm) -> np.ndarray:
    """The documented desktop mapping, written out: (x, y, z) mm → (x, −z, y) m."""
    p = np.asarray(p_mm, dtype=np.float64) / 1000.0
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1)


@pytest.fixture(scope="module")
def emulator(websockets):
    with LeapWsEmulator(fps=FPS, seed=3, synthetic_seconds=4.0) as emu:
        yield emu


def test_transform_is_the_documented_rotation():
    T = LeapTransform()
    p = np.array([[10.0, 200.0, 30.0], [-55.0, 80.0, -120.0]])
    np.testing.assert_allclose(T.to_gshoi(p), [[0.010, -0.030, 0.200], [-0.055, 0.120, 0.080]], atol=1e-12)
    np.testing.assert_allclose(T.to_leap(T.to_gshoi(p)), p, atol=1e-9)
    assert np.isclose(np.linalg.det(T.rotation), 1.0)
    with pytest.raises(GshoiError):
        LeapTransform(rotation=np.diag([1.0, 1.0, -1.0]))  # a reflection is not a placement


def _pointable(hand_id, t, joints):
    keys = ("carpPosition", "mcpPosition", "pipPosition", "dipPosition", "btipPosition")
    return {
        "handId": hand_id,
        "type": t,
        **{k: list(map(float, v)) for k, v in zip(keys, joints, strict=True)},
    }


def test_parse_maps_leap_bones_and_the_zero_length_thumb_metacarpal():
    cmc = [20.0, 150.0, 10.0]
    thumb = [cmc, cmc, [45.0, 155.0, -20.0], [60.0, 158.0, -40.0], [70.0, 160.0, -60.0]]
    fingers = [thumb]
    for f in range(1, 5):
        x = 20.0 - 15.0 * f
        fingers.append([[x, 150, 40], [x, 150, -30], [x, 150, -75], [x, 150, -100], [x, 150, -120]])
    frame = {
        "id": 7,
        "timestamp": 123456,
        "hands": [{"id": 3, "type": "right", "confidence": 0.8, "wrist": [0.0, 150.0, 60.0]}],
        "pointables": [_pointable(3, t, fingers[t]) for t in range(5)],
    }
    msg = parse_leap_message(json.dumps(frame))
    assert msg.kind == "frame" and msg.frame_id == 7 and msg.bad_hands == 0
    (hand,) = msg.hands
    kp = hand.keypoints
    assert hand.side == "right" and hand.confidence == pytest.approx(0.8)
    np.testing.assert_allclose(kp[0], _leap_to_gshoi([0.0, 150.0, 60.0]))
    # Thumb: CMC at the (zero-length) metacarpal, then pip → MCP, dip → IP, btip → tip.
    np.testing.assert_allclose(kp[1:5], _leap_to_gshoi(thumb[1:]))
    for f in range(1, 5):  # other fingers: mcp, pip, dip, btip (never the carp)
        np.testing.assert_allclose(kp[1 + 4 * f : 5 + 4 * f], _leap_to_gshoi(fingers[f][1:]))
    # No wrist field: the mean metacarpal base of fingers 1–4 stands in, flagged as estimated.
    del frame["hands"][0]["wrist"]
    est = parse_leap_message(json.dumps(frame)).hands[0]
    assert est.wrist_estimated
    np.testing.assert_allclose(est.keypoints[0], _leap_to_gshoi(np.mean([f[0] for f in fingers[1:]], 0)))


@pytest.mark.parametrize(
    "text",
    ["not json", "[1, 2]", '{"hands": []}', '{"id": 1, "hands": [], "pointables": 3}', b"\xff\xfe"],
)
def test_parse_rejects_unusable_messages(text):
    with pytest.raises(LeapParseError):
        parse_leap_message(text)


def test_parse_survives_random_corruption(emulator):
    """Fuzz: mutated frames raise LeapParseError or yield finite hands, nothing else."""
    rng = np.random.default_rng(0)
    base = json.loads(emulator.frame_json(5))
    junk = [None, "x", -1, [1, 2], {"a": 1}, float("nan"), 1e308, [float("inf"), 0, 0]]
    for _ in range(300):
        frame = json.loads(json.dumps(base))
        for _ in range(int(rng.integers(1, 4))):
            target = frame["hands"][0] if rng.random() < 0.3 else frame["pointables"][int(rng.integers(0, 5))]
            key = list(target)[int(rng.integers(0, len(target)))]
            if rng.random() < 0.3:
                del target[key]
            else:
                target[key] = junk[int(rng.integers(0, len(junk)))]
        try:
            msg = parse_leap_message(json.dumps(frame))
        except LeapParseError:
            continue
        for hand in msg.hands:
            assert np.isfinite(hand.keypoints).all()


def test_backoff_doubles_up_to_the_cap():
    gen = backoff_delays(0.1, 0.5)
    assert [round(next(gen), 6) for _ in range(6)] == [0.1, 0.2, 0.4, 0.5, 0.5, 0.5]


def test_handshake_and_frames_match_the_served_keypoints(emulator):
    with open_tracker(f"leap-ws:{emulator.url}?focused=true") as tr:
        assert tr.wait_frame(5.0) is not None
        assert wait_until(lambda: tr.stats()["frames"] >= 20)

        # The client's control messages reach the server thread asynchronously (slowly when loaded).
        def sent() -> bool:
            got = emulator.stats["client_messages"]
            return {"background": True} in got and {"focused": True} in got

        assert wait_until(sent, 10.0), emulator.stats["client_messages"]
        frames = tr.drain()
        stats = tr.stats()
    assert stats["handshakes"] == 1 and stats["server_version"] == 6 and stats["malformed"] == 0
    hand = OpenHand()
    bones = hand.bone_lengths().double().numpy()
    F = len(emulator.keypoints)
    for f in frames:
        served = emulator.keypoints[(f.data["frame_id"] - 1) % F]
        np.testing.assert_allclose(f.keypoints, served, atol=1e-9)
        assert f.side == "right" and f.source == "leap-ws"
        # Independent of the mapping code: a rigid map keeps the hand's bone lengths.
        par = [0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19]
        got = np.linalg.norm(f.keypoints[1:] - f.keypoints[par], axis=1)
        np.testing.assert_allclose(got, bones, atol=1e-6)
        assert 0.15 < f.keypoints[0, 2] < 0.25  # the hand hovers ~20 cm above the device (z up)
    # The wire really carries Leap millimetres with +y up: check the raw JSON of one frame.
    raw = json.loads(emulator.frame_json(0))
    np.testing.assert_allclose(_leap_to_gshoi(raw["hands"][0]["wrist"]), emulator.keypoints[0, 0], atol=1e-9)
    assert raw["hands"][0]["wrist"][1] > 150.0
    thumb = next(p for p in raw["pointables"] if p["type"] == 0)
    assert thumb["carpPosition"] == thumb["mcpPosition"]  # the zero-length thumb metacarpal


def test_reconnects_after_a_dropped_connection(emulator):
    with open_tracker(f"leap-ws:{emulator.url}?backoff=0.05") as tr:
        assert tr.wait_frame(5.0) is not None
        emulator.drop_connections()
        assert wait_until(lambda: tr.stats()["reconnects"] >= 1)
        n = tr.stats()["frames"]
        assert wait_until(lambda: tr.stats()["frames"] > n + 5)
        stats = tr.stats()
    assert stats["disconnects"] >= 1 and stats["handshakes"] >= 2 and stats["connected"]


@pytest.mark.usefixtures("websockets")
def test_connects_once_the_server_appears():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with open_tracker(f"leap-ws:ws://127.0.0.1:{port}/v6.json?backoff=0.05&max_backoff=0.1") as tr:
        assert wait_until(lambda: tr.stats()["disconnects"] >= 2)
        assert tr.latest() is None and not tr.stats()["connected"]
        with LeapWsEmulator(port=port, fps=FPS, seed=1, synthetic_seconds=1.0):
            assert tr.wait_frame(5.0) is not None
        assert tr.stats()["reconnects"] == 0  # the first connection is not a re-connection


def test_garbage_is_counted_and_skipped(emulator):
    with open_tracker(f"leap-ws:{emulator.url}") as tr:
        assert tr.wait_frame(5.0) is not None
        emulator.inject_garbage(len(GARBAGE_KINDS))
        assert wait_until(lambda: tr.stats()["malformed"] + tr.stats()["nonfinite"] >= len(GARBAGE_KINDS))
        n = tr.stats()["frames"]
        assert wait_until(lambda: tr.stats()["frames"] > n + 5)  # still tracking afterwards
        stats = tr.stats()
        frames = tr.drain()
    # not_json, truncated, array, no_pointables and binary break the message; nan,
    # missing_finger and bad_type break the frame's only hand: the message counts under the
    # hand's reason (nonfinite for nan, malformed for the others) and the hand in malformed_hands.
    assert stats["malformed"] == 7 and stats["nonfinite"] == 1 and stats["malformed_hands"] == 3
    assert stats["errors"] == 0 and stats["no_hand"] == 0
    assert all(np.isfinite(f.keypoints).all() for f in frames)


@pytest.mark.usefixtures("websockets")
def test_left_and_right_hands():
    with LeapWsEmulator(fps=FPS, seed=2, synthetic_seconds=2.0, two_hands=True) as emu:
        with open_tracker(f"leap-ws:{emu.url}", side="left") as tr:
            assert wait_until(lambda: tr.latest("left") is not None and tr.latest("right") is not None)
            frames = tr.drain()
            stats = tr.stats()
    by_id: dict = {}
    for f in frames:
        by_id.setdefault(f.data["frame_id"], {})[f.side] = f
    pairs = [d for d in by_id.values() if len(d) == 2]
    assert pairs
    for d in pairs:  # the emulator's left hand is the right one mirrored through world x = 0
        np.testing.assert_allclose(d["left"].keypoints, d["right"].keypoints * [-1.0, 1.0, 1.0], atol=1e-9)
    # The thumb of a palm-down right hand points to the user's left (−x), of a left hand to +x.
    d = pairs[0]
    assert d["right"].keypoints[4, 0] < d["right"].keypoints[20, 0]
    assert d["left"].keypoints[4, 0] > d["left"].keypoints[20, 0]
    assert stats["frames_by_side"]["left"] > 0 and stats["frames_by_side"]["right"] > 0


def test_vanishing_hand_goes_stale_then_returns(emulator):
    with open_tracker(f"leap-ws:{emulator.url}?stale_after=0.1") as tr:
        assert tr.wait_frame(5.0) is not None
        emulator.set_visible(False)
        try:
            assert wait_until(lambda: tr.stats()["no_hand"] >= 5)
            time.sleep(0.15)
            assert tr.latest() is None
            assert tr.stats()["stale"] >= 1
        finally:
            emulator.set_visible(True)
        assert tr.wait_frame(5.0) is not None and tr.latest() is not None
        emulator.pause()
        try:
            time.sleep(0.1)
            n = tr.stats()["frames"]
            time.sleep(0.2)
            assert tr.stats()["frames"] == n  # paused: nothing arrives
        finally:
            emulator.resume()
        assert tr.wait_frame(5.0) is not None
        assert tr.stats()["gaps"] >= 1


def test_emulator_binds_loopback_only():
    with pytest.raises(GshoiError, match="loopback"):
        LeapWsEmulator(np.zeros((1, 21, 3)), host="0.0.0.0")
