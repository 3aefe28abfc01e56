"""LucidGloves: wire parsing, the coupling model, and the reader against the pty emulator."""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest
import torch
from helpers import wait_until

from gshoi import geometry as geo
from gshoi.errors import ShapeError
from gshoi.hand import OpenHand
from gshoi.hand.poses import named_euler
from hardware.emulators.glove import GloveEmulator, GloveState, constant_script, sine_script
from hardware.errors import DeviceError
from hardware.trackers import open_tracker
from hardware.trackers.coupling import GlovePoser, NumpyHandFK, curls_to_euler
from hardware.trackers.lucidgloves import (
    DETECT_HIGH,
    GloveCalibration,
    GloveParseError,
    LucidGlovesTracker,
    encode_force_feedback,
    parse_glove_line,
)

CURLS = np.array([0.1, 0.3, 0.5, 0.7, 0.9])


# -- wire format ---------------------------------------------------------------------------------
def test_parse_alpha_line_with_every_field():
    r = parse_glove_line(b"A0B512C1023D700E650F511G512P4HI(AB)512(BB)480(CAB)300\r\n", 1023)
    np.testing.assert_array_equal(r.fingers, [0, 512, 1023, 700, 650])
    np.testing.assert_array_equal(r.joystick, [511, 512])
    assert r.trigger == 4 and r.buttons == {"joy_click", "trigger"}
    assert r.splay[0] == 512 and r.splay[1] == 480 and np.isnan(r.splay[2:]).all()
    assert r.joints[2, 1] == 300 and np.isnan(r.joints[2, [0, 2, 3]]).all()


def test_parse_legacy_line():
    r = parse_glove_line(b"100&200&300&400&500&511&512&1&0&1&0&0&1\n", 1023)
    np.testing.assert_array_equal(r.fingers, [100, 200, 300, 400, 500])
    np.testing.assert_array_equal(r.joystick, [511, 512])
    assert r.buttons == {"joy_click", "a", "pinch"}
    assert parse_glove_line("1&2&3&4&5", 1023).buttons == frozenset()


@pytest.mark.parametrize(
    ("line", "kind"),
    [
        (b"A1B2C3D4", "malformed"),  # truncated: no pinky
        (b"A1B2C3D4E5A6", "malformed"),  # a truncated line glued to the next one
        (b"A1B2C3D4E5 x", "malformed"),
        (b"\xff\xfeA1", "malformed"),
        (b"A1024B0C0D0E0", "out_of_range"),
        (b"A1B2C3D4E5F9999", "out_of_range"),
        (b"A1B2C3DE5", "malformed"),  # a finger key without a value
        (b"1&2&3&4", "malformed"),
        (b"1&2&3&4&5000", "out_of_range"),
        (b"1&2&3&-4&5", "out_of_range"),
        (b"1&2&3&4&5&6&7&2", "malformed"),
        (b"A" + b"1" * 600, "malformed"),
    ],
)
def test_parse_rejects_bad_lines(line, kind):
    with pytest.raises(GloveParseError) as info:
        parse_glove_line(line, 1023)
    assert info.value.kind == kind


def test_esp32_range():
    assert parse_glove_line(b"A4095B0C0D0E0", 4095).fingers[0] == 4095
    with pytest.raises(GloveParseError):
        parse_glove_line(b"A4096B0C0D0E0", 4095)


def test_force_feedback_encoding_is_clamped_and_nan_safe():
    assert encode_force_feedback([0, 250.4, math.nan, 2000, -5]) == b"A0B250C0D1000E0\n"
    assert encode_force_feedback([1, 2, 3, 4, math.inf], legacy=True) == b"1&2&3&4&0\n"
    with pytest.raises(ShapeError):
        encode_force_feedback([1, 2, 3])


# -- coupling model --------------------------------------------------------------------------------
def test_coupling_model_angles():
    e = np.degrees(curls_to_euler(np.ones(5)))
    assert e[0, 2] == pytest.approx(80.0) and e[1, 2] == pytest.approx(95.0)  # index MCP, PIP
    assert e[2, 2] == pytest.approx(95.0 * 2 / 3)  # index DIP = 2/3 PIP
    np.testing.assert_allclose(np.radians(e[12:15]), named_euler("fist", torch.float64)[12:15].numpy())
    rng = np.random.default_rng(0)
    for _ in range(20):
        c = rng.random(5)
        e = curls_to_euler(c)
        for mcp in (0, 3, 6, 9):  # index, middle, pinky, ring chains (MANO order)
            assert e[mcp + 2, 2] == pytest.approx(2 / 3 * e[mcp + 1, 2])
            assert e[mcp, 2] / e[mcp + 1, 2] == pytest.approx(80 / 95)


@pytest.mark.parametrize("side", ["right", "left"])
def test_numpy_fk_matches_openhand(side):
    hand = OpenHand(side=side, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    lim = hand.limits
    euler = lim[..., 0] + (lim[..., 1] - lim[..., 0]) * torch.rand(8, 15, 3, generator=g, dtype=torch.float64)
    go = torch.randn(8, 3, generator=g, dtype=torch.float64)
    trans = 0.1 * torch.randn(8, 3, generator=g, dtype=torch.float64)
    shape = 0.1 * torch.randn(hand.shape_dim, generator=g, dtype=torch.float64)
    ref = hand.forward(hand.euler_to_pose(euler, go), trans, shape).keypoints.numpy()
    fk = NumpyHandFK(hand, shape)
    R = geo.axis_angle_to_matrix(go).numpy()
    got = np.stack([fk.keypoints(euler[i].numpy(), R[i], trans[i].numpy()) for i in range(8)])
    np.testing.assert_allclose(got, ref, atol=1e-12)


def test_splay_spreads_fingers_away_from_the_middle_finger():
    poser = GlovePoser("right")
    kp0, _ = poser(np.zeros(5))
    kp1, _ = poser(np.zeros(5), splay=np.array([0.0, 1.0, 0.0, 1.0, 1.0]))
    tips = {"index": 8, "middle": 12, "ring": 16, "pinky": 20}
    for f in ("index", "ring", "pinky"):
        d0 = np.linalg.norm(kp0[tips[f]] - kp0[12])
        d1 = np.linalg.norm(kp1[tips[f]] - kp1[12])
        assert d1 > d0 + 0.005, f
    kp2, _ = poser(np.zeros(5), splay=np.array([0.0, 0.0, 1.0, 0.0, 0.0]))
    assert np.linalg.norm(kp2[12] - kp2[8]) < np.linalg.norm(kp0[12] - kp0[8]) - 0.005  # middle → index


def test_left_glove_is_the_mirror_image():
    splay = np.array([0.2, -0.5, 0.3, 0.4, -0.2])
    kr, _ = GlovePoser("right")(CURLS, splay)
    kl, _ = GlovePoser("left")(CURLS, splay)
    np.testing.assert_allclose(kl, kr * [1.0, 1.0, -1.0], atol=1e-5)  # mirror through canonical z = 0


def test_calibration_maps_min_max_to_full_curl(tmp_path):
    cal = GloveCalibration([200] * 5, [700] * 5, max_value=1023)
    np.testing.assert_allclose(cal.apply(np.array([200, 450, 700, 100, 900.0])), [0, 0.5, 1, 0, 1])
    back = GloveCalibration.load(cal.save(tmp_path / "cal.json"))
    np.testing.assert_array_equal(back.lo, cal.lo)
    auto = GloveCalibration(max_value=1023, auto=True)
    np.testing.assert_allclose(auto.apply(np.full(5, 512.0)), 512 / 1023)  # not calibrated yet
    for v in (300.0, 800.0):
        auto.update(np.full(5, v))
    np.testing.assert_allclose(auto.apply(np.full(5, 550.0)), 0.5)


# -- reader against the emulator -------------------------------------------------------------------
def _expected_keypoints(curls, side="right"):
    """Keypoints of the documented coupling, written out here: MCP = 80°c, PIP = 95°c, DIP = ⅔ PIP."""
    hand = OpenHand(side=side)
    euler = torch.zeros(15, 3)
    for f, mcp in zip(range(1, 5), (0, 3, 9, 6), strict=True):  # index, middle, ring, pinky
        c = float(curls[f])
        euler[mcp, 2] = math.radians(80 * c)
        euler[mcp + 1, 2] = math.radians(95 * c)
        euler[mcp + 2, 2] = math.radians(95 * c * 2 / 3)
    euler[12:15] = float(curls[0]) * named_euler("fist")[12:15]
    pose = hand.euler_to_pose(euler, torch.zeros(3))
    return hand.forward(pose[None]).keypoints[0].double().numpy()


@pytest.mark.usefixtures("pyserial")
@pytest.mark.parametrize("esp32", [False, True])
def test_reader_decodes_avr_and_esp32_gloves(esp32):
    with GloveEmulator(constant_script(CURLS), esp32=esp32, rate=200, splay=False) as emu:
        assert emu.spec.endswith("?esp32=true") == esp32
        with open_tracker(emu.spec) as tr:
            assert tr.wait_frame(5.0) is not None
            f = tr.wait_frame(2.0)
            stats = tr.stats()
    m = 4095 if esp32 else 1023
    np.testing.assert_allclose(f.data["curls"], np.rint(CURLS * m) / m, atol=1e-9)
    np.testing.assert_allclose(f.keypoints, _expected_keypoints(np.rint(CURLS * m) / m), atol=2e-5)
    assert stats["malformed"] == 0 and stats["out_of_range"] == 0 and stats["max_value"] == m


@pytest.mark.usefixtures("pyserial")
def test_avr_reader_rejects_an_esp32_glove_and_says_what_to_pass():
    with GloveEmulator(constant_script(CURLS), esp32=True, rate=200) as emu:
        with LucidGlovesTracker(emu.port, esp32=False) as tr:  # forced AVR (0…1023)
            assert wait_until(lambda: tr.stats()["out_of_range"] >= 10)
            assert tr.stats()["frames"] == 0 and tr.latest() is None
            stats = tr.stats()
    assert stats["max_raw_seen"] > 1023 and "?esp32=true" in stats["hint"]


@pytest.mark.usefixtures("pyserial")
def test_default_reader_detects_an_esp32_glove():
    with GloveEmulator(constant_script(CURLS), esp32=True, rate=200, splay=False) as emu:
        with LucidGlovesTracker(emu.port) as tr:  # esp32 not given: detected from the data
            assert tr.wait_frame(5.0) is not None
            f = tr.wait_frame(2.0)
            stats = tr.stats()
    np.testing.assert_allclose(f.data["curls"], np.rint(CURLS * 4095) / 4095, atol=1e-9)
    assert stats["max_value"] == 4095 and stats["range_detected"] == "esp32"
    assert stats["out_of_range"] < 8 and "hint" not in stats  # only lines before the switch


def test_range_detection_ignores_sporadic_noisy_lines():
    tr = LucidGlovesTracker("/dev/unused")  # auto range; lines are fed directly
    good = b"A100B200C300D400E500\n"
    noisy = b"A100B2000C300D400E500\n"  # one value above 1023: a corrupted AVR line
    for k in range(400):
        tr.feed(noisy if k % 5 == 0 else good)  # 20 % noisy lines never make it an ESP32
    stats = tr.stats()
    assert stats["max_value"] == 1023 and stats["range_detected"] is None
    assert stats["out_of_range"] == 80 and stats["frames"] == 320
    for _ in range(DETECT_HIGH):
        tr.feed(noisy)
    assert tr.stats()["range_detected"] == "esp32" and tr.max_value == 4095


def test_a_runaway_line_is_one_malformed_message_and_its_tail_is_not_parsed():
    tr = LucidGlovesTracker("/dev/unused", esp32=False)
    tr.feed(b"x" * 600)  # no newline yet
    tr.feed(b"y" * 100 + b"A1B2C3D4E5\n")  # the tail of the runaway line looks like a good line
    tr.feed(b"A1B2C3D4E5\n")
    stats = tr.stats()
    assert stats["messages"] == 2 and stats["malformed"] == 1 and stats["frames"] == 1


_CLEAN = re.compile(rb"A(\d+)B(\d+)C(\d+)D(\d+)E(\d+)F(\d+)G(\d+)P(\d+)[H-O]*(?:\([A-E]B\)(\d+)){5}")


@pytest.mark.usefixtures("pyserial")
def test_faulty_lines_are_counted_and_skipped():
    emu = GloveEmulator(
        sine_script(0.5),
        rate=300,
        garbage_every=5,
        truncate_every=7,
        out_of_range_every=11,
        max_lines=300,
        start_paused=True,
        seed=4,
    )
    with emu, open_tracker(emu.spec) as tr:
        emu.resume()
        assert wait_until(lambda: emu.done, 10.0)
        assert wait_until(lambda: tr.stats()["lines"] >= len(b"".join(emu.sent_lines).split(b"\n")) - 1)
        stats = tr.stats()
        frames = tr.drain()
    # An independent reference: classify the byte stream the glove sent with one regex.
    lines = [ln for ln in b"".join(emu.sent_lines).split(b"\n")[:-1] if ln.strip()]
    shaped = [m for m in map(_CLEAN.fullmatch, lines) if m]
    good = [m for m in shaped if max(int(g) for g in m.groups()) <= 1023]
    assert stats["frames"] == len(good) == len(frames)
    assert stats["out_of_range"] == len(shaped) - len(good) > 0
    assert stats["malformed"] == len(lines) - len(shaped) > emu.stats["garbage"]
    assert stats["errors"] == 0
    for f, m in zip(frames, good, strict=True):
        assert np.isfinite(f.keypoints).all()
        np.testing.assert_allclose(f.data["raw"], [int(g) for g in m.groups()[:5]])


@pytest.mark.usefixtures("pyserial")
def test_auto_calibration_stretches_a_partial_sensor_range():
    def glove():
        return GloveEmulator(sine_script(0.4, splay_amp=0.0), rate=250, sensor_range=(0.2, 0.7))

    with glove() as e1, glove() as e2:  # one port per reader: two readers would split the bytes
        with open_tracker(e1.spec + "?calibration=auto") as auto, open_tracker(e2.spec) as raw:
            time.sleep(1.0)  # two and a half open/close cycles
            a = np.array([f.data["curls"] for f in auto.drain()])
            r = np.array([f.data["curls"] for f in raw.drain()])
    assert len(a) > 50 and len(r) > 50
    assert r.min() == pytest.approx(0.2, abs=0.02) and r.max() == pytest.approx(0.7, abs=0.02)
    late = a[len(a) // 2 :]  # after the first full sweep
    assert late.min() == pytest.approx(0.0, abs=0.03) and late.max() == pytest.approx(1.0, abs=0.03)


@pytest.mark.usefixtures("pyserial")
def test_force_feedback_reaches_the_glove():
    with GloveEmulator(constant_script(CURLS), rate=100) as emu, open_tracker(emu.spec) as tr:
        assert tr.wait_frame(5.0) is not None
        sent = tr.send_force_feedback([100, 200.2, math.nan, 400, 1500])
        assert wait_until(lambda: len(emu.force_feedback) >= 1)
    assert sent == b"A100B200C0D400E1000\n"
    assert emu.force_feedback == [[100, 200, 0, 400, 1000]]
    assert emu.received == sent


@pytest.mark.usefixtures("pyserial")
def test_legacy_glove_end_to_end():
    def script(t):
        return GloveState(CURLS, joystick=(1.0, -1.0), buttons=frozenset({"a", "grab"}))

    with GloveEmulator(script, encoding="legacy", rate=200) as emu, open_tracker(emu.spec) as tr:
        f = tr.wait_frame(5.0)
        assert f is not None
        tr.send_force_feedback([10, 20, 30, 40, 50])
        assert wait_until(lambda: len(emu.force_feedback) >= 1)
    np.testing.assert_allclose(f.data["curls"], np.rint(CURLS * 1023) / 1023)
    np.testing.assert_allclose(f.data["joystick"], [1.0, -1.0])
    assert f.data["buttons"] == ["a", "grab"]
    assert emu.received == b"10&20&30&40&50\n"  # a legacy glove gets legacy force feedback
    assert emu.force_feedback == [[10, 20, 30, 40, 50]]


class _FlakyPort:
    """A pyserial stand-in: serves glove lines, then fails once (a cable pulled out)."""

    opened = 0

    def __init__(self, port, baud, timeout):
        type(self).opened += 1
        self.n = 0
        self.fail_at = 5 if type(self).opened == 1 else None
        self.written = b""

    in_waiting = 0

    def read(self, size):
        self.n += 1
        if self.fail_at is not None and self.n == self.fail_at:
            raise OSError("device disconnected")
        time.sleep(0.005)
        return b"A100B200C300D400E500\n"

    def write(self, data):
        self.written += data

    def reset_input_buffer(self):
        pass

    def close(self):
        pass


def test_reader_reopens_a_failed_port():
    _FlakyPort.opened = 0
    tr = LucidGlovesTracker("/dev/fake", serial_factory=_FlakyPort, backoff=0.01)
    with tr:
        assert wait_until(lambda: tr.stats()["reconnects"] == 1 and tr.stats()["frames"] > 10)
        stats = tr.stats()
    assert _FlakyPort.opened == 2 and stats["disconnects"] == 1
    assert stats["last_error"].endswith("device disconnected")


@pytest.mark.usefixtures("pyserial")
def test_missing_port_is_a_clear_error():
    with pytest.raises(DeviceError, match="cannot open the LucidGloves serial port"):
        LucidGlovesTracker("/dev/gshoi-no-such-port").connect()
