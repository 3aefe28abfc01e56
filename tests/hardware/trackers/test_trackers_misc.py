"""HID gloves (injected transport), LeapC (fake module), replay, synthetic, the base
tracker, spec strings, and ``gshoi tracker probe`` / ``gshoi emulate`` in-process."""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import threading
import time
import types
from enum import Enum
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from helpers import REPO_ROOT, wait_until

from gshoi.cli import emulate as emulate_cli
from gshoi.cli import tracker as tracker_cli
from gshoi.data.track import PoseTrack
from gshoi.errors import FileFormatError, GshoiError, MissingDependencyError
from gshoi.hand import OpenHand, named_pose
from gshoi.hand.topology import KEYPOINT_PARENTS
from hardware.emulators.glove import GloveEmulator, constant_script
from hardware.emulators.leap_ws_server import LeapWsEmulator
from hardware.errors import NoResponseError
from hardware.trackers import Tracker, open_tracker
from hardware.trackers.hid_glove import HidGloveTracker, load_hid_layout, parse_hid_layout
from hardware.trackers.synthetic import CLEAN, SyntheticMotion, SyntheticTracker, TrackerNoise

EXAMPLE_LAYOUT = REPO_ROOT / "configs" / "hid_glove_example.yaml"
PARENTS = list(KEYPOINT_PARENTS[1:])


# -- base tracker and specs ----------------------------------------------------------------------
class _ListTracker(Tracker):
    source = "list"

    def __init__(self, items, **kw):
        super().__init__(**kw)
        self.items = items

    def _run(self):
        for kp, side in self.items:
            self._publish(kp, 1.0, side)
        self._stop.wait()


def test_base_tracker_validates_publishes_and_goes_stale():
    good = np.zeros((21, 3))
    bad = good.copy()
    bad[3, 1] = np.nan
    items = [(good, "right"), (bad, "right"), (np.zeros((20, 3)), "right"), (good + 1, "left")]
    with _ListTracker(items, stale_after=0.2) as tr:
        assert wait_until(lambda: tr.stats()["frames"] == 2)
        assert tr.latest().side == "right" and tr.latest("left").keypoints[0, 0] == 1.0
        assert tr.latest("any").side == "left"  # the newest
        frames = tr.drain()
        assert [f.seq for f in frames] == [1, 2] and tr.drain() == []
        time.sleep(0.25)
        assert tr.latest() is None
        stats = tr.stats()
    assert stats["nonfinite"] == 1 and stats["malformed"] == 1 and stats["stale"] == 1
    assert frames[0].confidence_array().shape == (21,)


def test_spec_errors_are_gshoi_errors():
    for spec in ("kinect:0", "hid:zz:01:x.yaml", "hid:1234", "lucidgloves:", "replay:", "synthetic:abc"):
        with pytest.raises(GshoiError):
            open_tracker(spec)
    with pytest.raises(GshoiError, match="no_such_option"):
        open_tracker("synthetic:1?no_such_option=3")
    tr = open_tracker("lucidgloves:/dev/ttyACM0@57600?esp32=true&side=left")
    assert (tr.port, tr.baud, tr.max_value, tr.side) == ("/dev/ttyACM0", 57600, 4095, "left")
    assert open_tracker("leap-ws:").url == "ws://127.0.0.1:6437/v6.json"


# -- HID -----------------------------------------------------------------------------------------
class _FakeHid:
    """Injected transport: hands out prepared reports, then times out (empty reads)."""

    def __init__(self, reports):
        self.reports = list(reports)
        self.closed = False

    def read(self, size, timeout_ms):
        if self.reports:
            return list(self.reports.pop(0))
        time.sleep(timeout_ms / 1000)
        return []

    def close(self):
        self.closed = True


def _report(curls, splay=0.0, thumb_abd=0.0, rid=1, raw_index=None):
    raw = [round(c * 4095) for c in curls]
    if raw_index is not None:
        raw[1] = raw_index
    return struct.pack("<B5Hhhx", rid, *raw, round(splay * 32767), round(thumb_abd * 1000))


def test_hid_glove_through_an_injected_transport():
    layout = load_hid_layout(EXAMPLE_LAYOUT)
    assert layout.report_length == 16 and len(layout.values) == 7
    reports = [
        _report([0.0, 0.5, 1.0, 0.25, 0.0], splay=0.0, thumb_abd=0.1),
        _report([0.0] * 5, rid=2),  # another report id
        _report([0.0] * 5)[:10],  # short read
        _report([0.0] * 5, raw_index=5000),  # raw value above the layout's max
    ]
    fake = _FakeHid(reports)
    with HidGloveTracker(0x1D50, 0x615E, EXAMPLE_LAYOUT, transport=fake) as tr:
        f = tr.wait_frame(5.0, newer_than=0)
        assert wait_until(lambda: tr.stats()["messages"] == 4)
        stats = tr.stats()
    assert fake.closed and stats["frames"] == 1 and stats["malformed"] == 2 and stats["out_of_range"] == 1
    hand = OpenHand()
    euler = np.degrees(hand.pose_to_euler(torch.as_tensor(f.data["pose"], dtype=torch.float32)).numpy())
    assert euler[0, 2] == pytest.approx(40.0, abs=0.05)  # index MCP: 0.5 · 80°
    assert euler[4, 2] == pytest.approx(95.0, abs=0.05)  # middle PIP at full curl
    assert euler[11, 2] == pytest.approx(0.25 * 95 * 2 / 3, abs=0.05)  # ring DIP (MANO joint 12)
    assert euler[12, 1] == pytest.approx(math.degrees(0.1), abs=0.05)  # thumb CMC abduction drive
    with torch.no_grad():
        kp = hand.forward(torch.as_tensor(f.data["pose"], dtype=torch.float32)[None]).keypoints[0]
    np.testing.assert_allclose(f.keypoints, kp.numpy(), atol=1e-5)


def test_hid_float_nan_and_layout_errors(tmp_path):
    layout = parse_hid_layout(
        {
            "report_length": 4,
            "values": [{"name": "i", "offset": 0, "type": "f32le"}],
            "drives": [{"value": "i", "curl": "index"}],
        }
    )
    fake = _FakeHid([struct.pack("<f", math.nan), struct.pack("<f", 0.5)])
    with HidGloveTracker(1, 2, layout, transport=fake) as tr:
        assert tr.wait_frame(5.0, newer_than=0) is not None
        assert tr.stats()["nonfinite"] == 1
    bad = [
        ({"values": [], "drives": []}, "report_length"),
        (
            {"report_length": 2, "values": [{"name": "a", "offset": 1, "type": "u16le"}], "drives": []},
            "outside",
        ),
        ({"report_length": 2, "values": [{"name": "a", "offset": 0, "type": "u12"}], "drives": []}, "u12"),
        (
            {
                "report_length": 2,
                "values": [{"name": "a", "offset": 0, "type": "u8"}],
                "drives": [{"value": "a", "joint": "index_knuckle"}],
            },
            "index_knuckle",
        ),
    ]
    for data, word in bad:
        with pytest.raises(FileFormatError, match=word):
            parse_hid_layout(data, "test.yaml")


# -- LeapC through a fake `leap` module ---------------------------------------------------------
def _fake_leap_module(events):
    leap = types.ModuleType("leap")

    class HandType(Enum):
        Left = 0
        Right = 1

    class TrackingMode(Enum):
        Desktop = 0
        HMD = 1
        ScreenTop = 2

    class Listener:
        def on_event(self, event):
            pass

    class Connection:
        def __init__(self):
            self.listeners = []
            self.mode = None
            self._thread = None

        def add_listener(self, listener):
            self.listeners.append(listener)

        def connect(self, *, auto_poll=True, timeout=10):
            def run():
                for lst in self.listeners:
                    lst.on_connection_event(None)
                for ev in events:
                    time.sleep(0.005)
                    for lst in self.listeners:
                        lst.on_tracking_event(ev)

            self._thread = threading.Thread(target=run, daemon=True)
            self._thread.start()

        def set_tracking_mode(self, mode):
            self.mode = mode

        def disconnect(self):
            self._thread.join()

    leap.HandType, leap.TrackingMode, leap.Listener, leap.Connection = (
        HandType,
        TrackingMode,
        Listener,
        Connection,
    )
    return leap


def _vec(p):
    return SimpleNamespace(x=p[0], y=p[1], z=p[2])


def _bone(a, b):
    return SimpleNamespace(prev_joint=_vec(a), next_joint=_vec(b))


def _leap_hand(kp_gshoi, hand_type, hand_id):
    """A bindings-style hand for gshoi keypoints, converted with the documented mapping."""
    mm = np.stack([kp_gshoi[:, 0], kp_gshoi[:, 2], -kp_gshoi[:, 1]], -1) * 1000.0  # (x, z, −y)
    digits = []
    cmc, mcp, ip, tip = mm[1:5]
    digits.append(SimpleNamespace(metacarpal=_bone(cmc, cmc), proximal=_bone(cmc, mcp),
                                  intermediate=_bone(mcp, ip), distal=_bone(ip, tip)))  # fmt: skip
    for f in range(1, 5):
        m, p, d, t = mm[1 + 4 * f : 5 + 4 * f]
        carp = mm[0] + 0.1 * (m - mm[0])
        digits.append(SimpleNamespace(metacarpal=_bone(carp, m), proximal=_bone(m, p),
                                      intermediate=_bone(p, d), distal=_bone(d, t)))  # fmt: skip
    return SimpleNamespace(
        id=hand_id, type=hand_type, confidence=0.9, digits=digits, arm=_bone(mm[0] - [0, 0, 250], mm[0])
    )


def test_leapc_with_a_fake_leap_module(monkeypatch):
    hand = OpenHand()
    kp = hand.forward(named_pose(hand, "pinch")[None], torch.tensor([[0.0, -0.05, 0.2]])).keypoints[0]
    kp = kp.double().numpy()
    types_ = _fake_leap_module([])  # for HandType only
    broken = _leap_hand(kp, types_.HandType.Right, 2)
    broken.digits[2].proximal.next_joint.y = float("nan")
    events = [
        SimpleNamespace(
            tracking_frame_id=10, timestamp=1_000_000, hands=[_leap_hand(kp, types_.HandType.Right, 1)]
        ),
        SimpleNamespace(tracking_frame_id=13, timestamp=1_030_000, hands=[]),  # 2 frames lost
        SimpleNamespace(tracking_frame_id=14, timestamp=1_040_000, hands=[broken]),
        SimpleNamespace(
            tracking_frame_id=15, timestamp=1_050_000, hands=[_leap_hand(kp, types_.HandType.Left, 3)]
        ),
    ]
    fake = _fake_leap_module(events)
    fake.HandType = types_.HandType
    monkeypatch.setitem(sys.modules, "leap", fake)
    with open_tracker("leapc") as tr:
        assert wait_until(lambda: tr.stats()["messages"] == 4)
        right, left = tr.latest("right", max_age=5), tr.latest("left", max_age=5)
        stats = tr.stats()
        mode = tr._connection.mode
    np.testing.assert_allclose(right.keypoints, kp, atol=1e-9)
    np.testing.assert_allclose(left.keypoints, kp, atol=1e-9)
    assert right.confidence == pytest.approx(0.9) and right.device_time == pytest.approx(1.0)
    assert stats["dropped"] == 2 and stats["no_hand"] == 1 and stats["malformed"] == 1
    assert stats["frames"] == 2 and mode == fake.TrackingMode.Desktop


def test_leapc_missing_bindings_names_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "leap", None)  # import leap → ImportError
    with pytest.raises(MissingDependencyError, match="leapc-python-bindings"):
        open_tracker("leapc")


# -- replay --------------------------------------------------------------------------------------
def _track(n=20, fps=50.0, with_tracker_kp=True) -> PoseTrack:
    hand = OpenHand()
    pose = torch.stack([named_pose(hand, "grasp")] * n)
    trans = torch.zeros(n, 3)
    trans[:, 0] = torch.linspace(0, 0.1, n)
    track = PoseTrack.from_pose(hand, pose, trans, fps=fps)
    if with_tracker_kp:
        track.extras["tracker_keypoints"] = track.keypoints + np.float32(0.003)
    return track


def test_replay_plays_tracker_keypoints_at_the_track_rate(tmp_path):
    track = _track()
    path = track.save(tmp_path / "rec.npz")
    with open_tracker(f"replay:{path}") as tr:
        assert wait_until(lambda: tr.stats()["finished"], 5.0)
        frames = tr.drain()
        stats = tr.stats()
    assert len(frames) == 20 and stats["loops"] == 0
    np.testing.assert_allclose(
        np.stack([f.keypoints for f in frames]), track.extras["tracker_keypoints"], atol=1e-6
    )
    span = frames[-1].timestamp - frames[0].timestamp
    assert 0.3 < span < 0.7  # 19 intervals at 50 fps = 0.38 s
    plain = _track(with_tracker_kp=False)
    with _replay(plain) as tr:
        assert wait_until(lambda: tr.stats()["loops"] >= 1, 5.0)
        first = tr.drain()[0]
    np.testing.assert_allclose(first.keypoints, plain.keypoints[0], atol=1e-6)


def _replay(track):
    from hardware.trackers.replay import ReplayTracker

    return ReplayTracker(track, loop=True, speed=4.0)


# -- synthetic -----------------------------------------------------------------------------------
def _synthetic_frames(seed, n, noise="default"):
    tr = SyntheticTracker(seed, fps=60.0, realtime=False, duration=n / 60.0, noise=noise)
    with tr:
        assert wait_until(lambda: tr.frame_index >= n, 10.0)
        time.sleep(0.01)
        frames = tr.drain()
        stats = tr.stats()
    return frames, stats


def test_synthetic_tracker_is_seeded_and_smooth():
    a, sa = _synthetic_frames(5, 120)
    b, _ = _synthetic_frames(5, 120)
    c, _ = _synthetic_frames(6, 120)
    assert len(a) == len(b) and sa["dropped"] == 120 - len(a)
    np.testing.assert_array_equal(np.stack([f.keypoints for f in a]), np.stack([f.keypoints for f in b]))
    assert not np.allclose(a[0].keypoints, c[0].keypoints)
    clean, _ = _synthetic_frames(5, 120, noise="clean")
    gt = np.stack([f.data["gt_keypoints"] for f in clean])
    np.testing.assert_allclose(np.stack([f.keypoints for f in clean]), gt, rtol=0, atol=1e-12)
    speed = np.linalg.norm(np.diff(gt, axis=0), axis=-1).max() * 60.0
    assert speed < 2.0  # m/s: smooth motion, no jumps
    hand = OpenHand(dtype=torch.float64)
    np.testing.assert_allclose(
        np.linalg.norm(gt[:, 1:] - gt[:, PARENTS], axis=-1)[0], hand.bone_lengths().numpy()
    )


def test_synthetic_motion_visits_named_poses():
    m = SyntheticMotion(2)
    t = np.linspace(0.0, 10.0, 2001)
    e = m.euler(t)
    visited = {name for arrive, leave, name in m._knots if leave < 10.0}
    assert len(visited) >= 3
    for arrive, leave, name in m._knots[:5]:  # during each hold the pose is exactly the named one
        mid = 0.5 * (arrive + leave)
        np.testing.assert_allclose(m.euler(np.array([mid]))[0], m._euler[name], atol=1e-12)
    assert np.abs(np.diff(e, axis=0)).max() < 0.1  # rad per 5 ms


def test_noise_model_components():
    rng = np.random.default_rng(0)
    gt = OpenHand(dtype=torch.float64).rest_keypoints().numpy()
    n = 3000
    jit = TrackerNoise(jitter_m=0.002, drift_m=0.0, finger_bias_m=0.0, length_mismatch=0.0, drop_prob=0.0)
    st: dict = {}
    res = np.stack([jit(gt, 1 / 60, st, rng) - gt for _ in range(n)])
    assert res.std() == pytest.approx(0.002, rel=0.05) and abs(res.mean()) < 1e-4
    bias = TrackerNoise(0.0, 0.0, 0.5, 0.004, 0.0, 0.0)
    st = {}
    r = np.stack([bias(gt, 1 / 60, st, rng) - gt for _ in range(5)])
    assert np.allclose(r, r[0]) and np.allclose(r[:, 0], 0.0)  # constant per finger, wrist untouched
    np.testing.assert_allclose(r[0, 5], r[0, 8])  # one offset for the whole index finger
    length = TrackerNoise(0.0, 0.0, 0.5, 0.0, 0.05, 0.0)
    st = {}
    out = length(gt, 1 / 60, st, rng)
    ratio = np.linalg.norm(out[6:9] - out[5:8], axis=1) / np.linalg.norm(gt[6:9] - gt[5:8], axis=1)
    np.testing.assert_allclose(ratio, st["scale"][1])  # the index finger's phalanges scale together
    drop = TrackerNoise(0.0, 0.0, 0.5, 0.0, 0.0, 0.3)
    st = {}
    frac = np.mean([drop(gt, 1 / 60, st, rng) is None for _ in range(n)])
    assert frac == pytest.approx(0.3, abs=0.03)
    assert CLEAN(gt, 1 / 60, {}, rng) is not None


# -- CLI ----------------------------------------------------------------------------------------
def _parser():
    parser = argparse.ArgumentParser(prog="gshoi")
    sub = parser.add_subparsers(dest="command", required=True)
    tracker_cli.register(sub)
    emulate_cli.register(sub)
    return parser


def _probe(capsys, spec, out, *extra):
    args = _parser().parse_args(["tracker", "probe", "--tracker", spec, "--out", str(out), *extra])
    assert args.func(args) == 0
    report = json.loads(capsys.readouterr().out)
    return report, PoseTrack.load(out)


@pytest.mark.usefixtures("websockets")
def test_probe_leap(tmp_path, capsys):
    with LeapWsEmulator(fps=100.0, seed=4, synthetic_seconds=2.0) as emu:
        report, track = _probe(capsys, f"leap-ws:{emu.url}", tmp_path / "leap.npz", "--seconds", "0.6")
    assert report["stats"]["frames"] >= 20 and report["frames_saved"] == len(track) >= 20
    # The saved keypoints are the tracker's own: each equals a frame the server served.
    d = np.linalg.norm(track.keypoints[:, None] - emu.keypoints[None].astype(np.float32), axis=-1).max(-1)
    assert d.min(1).max() < 1e-5
    assert str(track.extras["pose_source"]) == "palm_rigid" and 60 < track.fps < 140
    # The rigid palm pose puts the flat hand's wrist on the tracked wrist.
    np.testing.assert_allclose(track.trans, track.keypoints[:, 0], atol=2e-3)


@pytest.mark.usefixtures("pyserial")
def test_probe_glove(tmp_path, capsys):
    with GloveEmulator(constant_script([0.2, 0.4, 0.6, 0.8, 1.0]), rate=100) as emu:
        report, track = _probe(capsys, emu.spec, tmp_path / "glove.npz", "--seconds", "0.5")
    assert report["stats"]["source"] == "lucidgloves" and len(track) >= 10
    np.testing.assert_allclose(track.keypoints, track.keypoints[0:1].repeat(len(track), 0), atol=1e-6)


@pytest.mark.parametrize("method", ["fit_pose", "stream"])
def test_probe_synthetic_with_fit(tmp_path, capsys, method):
    report, track = _probe(
        capsys, "synthetic:9?fps=20", tmp_path / "syn.npz", "--seconds", "0.6", "--fit", "--fit-window", "6",
        "--fit-method", method,
    )  # fmt: skip
    want = "stream_ik" if method == "stream" else "fit_pose"
    assert 6 <= len(track) <= 14 and str(track.extras["pose_source"]) == want
    fitted = track.extras["fitted_keypoints"]
    err = np.linalg.norm(fitted - track.keypoints, axis=-1).mean()
    assert err < 0.008 and report["fit"]["mean_error_mm"] == pytest.approx(err * 1e3, rel=0.05)
    hand = OpenHand()
    with torch.no_grad():
        kp = hand.forward(track.pose, torch.from_numpy(track.trans)).keypoints.numpy()
    np.testing.assert_allclose(kp, fitted, atol=1e-5)  # the saved pose is the fitted pose
    assert not np.allclose(track.keypoints, fitted)  # raw tracker keypoints are kept, not replaced


def test_probe_without_frames_is_a_user_error(tmp_path, capsys):
    track = _track(n=5, fps=50.0)
    track.side = "left"
    path = track.save(tmp_path / "left.npz")
    args = _parser().parse_args(["tracker", "probe", "--tracker", f"replay:{path}", "--seconds", "0.2"])
    with pytest.raises(NoResponseError, match="no right hand frames"):
        args.func(args)
    assert json.loads(capsys.readouterr().out)["frames_saved"] == 0


@pytest.mark.usefixtures("websockets")
def test_emulate_commands_print_where_to_connect(capsys):
    for argv, needle in (
        (["emulate", "leap", "--port", "0", "--seconds", "0.2"], "--tracker leap-ws:ws://127.0.0.1:"),
        (["emulate", "glove", "--esp32", "--seconds", "0.2"], "?esp32=true"),
    ):
        args = _parser().parse_args(argv)
        assert args.func(args) == 0
        out = capsys.readouterr().out
        assert needle in out
        json.loads(out.strip().splitlines()[-1])  # final stats line
