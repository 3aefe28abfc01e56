"""Servo hands: config validation, the safety filter, the DYNAMIXEL driver against the bus emulator
(faults included), torque-off on every way out, the software hand, and `gshoi servo scan|play`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import REPO_ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gshoi.errors import GshoiError, ShapeError
from hardware.constants import LEAP_JOINT_NAMES, NUM_LEAP_JOINTS
from hardware.emulators.dynamixel_bus import DynamixelBusEmulator
from hardware.errors import DeviceError, NoResponseError
from hardware.servo import ConfigError, ServoConfig, load_servo_config, open_servo
from hardware.servo.base import CommandFilter
from hardware.servo.config import config_from_dict
from hardware.servo.dynamixel import DynamixelServoHand
from hardware.servo.sim import SimServoHand

#: The driver talks to the bus (a real one or the emulator's pty) through dynamixel-sdk; the configs,
#: the command filter, the simulated hand and the emulator alone do not need it.
needs_sdk = pytest.mark.usefixtures("dxl")  # tests/hardware/conftest.py

LEAP_YAML = REPO_ROOT / "configs" / "leap_hand.yaml"
GENERIC_YAML = REPO_ROOT / "configs" / "dynamixel_generic_hand.yaml"
TPR = 4096 / (2 * math.pi)  # ticks per radian


def joint_of_ticks(cfg: ServoConfig, i: int, ticks) -> np.ndarray:
    """The config's documented mapping, inverted: servo angle = π + offset + direction · q."""
    j = cfg.joints[i]
    return (np.asarray(ticks, dtype=np.float64) / TPR - math.pi - j.zero_offset) * j.direction


@pytest.fixture(scope="module")
def leap() -> ServoConfig:
    return load_servo_config(LEAP_YAML)


def settle(hand) -> None:
    """A read is a round trip: afterwards the emulator has handled every packet sent before it."""
    hand.read()


# --- configs --------------------------------------------------------------------------------------
def test_shipped_configs_load(leap):
    assert leap.joint_names == LEAP_JOINT_NAMES and leap.ids == list(range(NUM_LEAP_JOINTS))
    assert (leap.baudrate, leap.operating_mode, leap.p_gain, leap.i_gain, leap.d_gain) == (
        4_000_000,
        5,
        600,
        0,
        200,
    )
    assert leap.goal_current_ma == 350 and 0 < leap.max_step_rad < 0.5
    try:  # the retargeting engineer's robot model, when present, must agree on the limits
        from hardware.robots.leap_hand import LEAP_LIMITS
    except ImportError:
        pass
    else:
        np.testing.assert_allclose(np.stack([leap.lower, leap.upper], 1), LEAP_LIMITS, atol=1e-9)
    gen = load_servo_config(GENERIC_YAML)
    assert gen.num_joints == 6 and gen.ids == [11, 12, 13, 14, 15, 16] and -1 in gen.directions


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda d: d["joints"][3].update(lower=3.0), "joints[3].lower"),
        (lambda d: d["joints"][5].update(id=2), "joints[5].id"),
        (lambda d: d["joints"][1].update(direction=2), "joints[1].direction"),
        (lambda d: d["joints"][0].update(colour="red"), "joints[0]"),
        (lambda d: d.update(baudrate=12345), "baudrate"),
        (lambda d: d.update(max_step_rad=0), "max_step_rad"),
        (lambda d: d.update(gains={"p": 20000}), "gains.p"),
        (lambda d: d.update(spped=1), "spped"),
        (lambda d: d.update(operating_mode=1), "operating_mode"),
        (lambda d: d["joints"][2].pop("upper"), "joints[2].upper"),
    ],
)
def test_config_errors_name_file_and_key(tmp_path, edit, key):
    import yaml

    data = yaml.safe_load(LEAP_YAML.read_text())
    edit(data)
    path = tmp_path / "bad_hand.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as err:
        load_servo_config(path)
    assert str(path) in str(err.value) and key in str(err.value)


def test_config_file_problems(tmp_path):
    with pytest.raises(GshoiError, match="does not exist"):
        load_servo_config(tmp_path / "nope.yaml")
    (tmp_path / "x.yaml").write_text("joints: [a, : b")
    with pytest.raises(ConfigError, match=r"x\.yaml: not a readable servo config YAML file"):
        load_servo_config(tmp_path / "x.yaml")


# --- the safety filter ----------------------------------------------------------------------------
finite_or_not = st.one_of(
    st.floats(-5, 5),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, math.nan]),
)


@settings(max_examples=300, deadline=None, database=None, derandomize=True)
@given(
    target=st.lists(finite_or_not, min_size=4, max_size=4),
    last=st.lists(st.floats(-1, 1), min_size=4, max_size=4),
)
def test_command_filter_bounds(target, last):
    lo, hi = np.array([-1.0, -0.5, 0.0, -1.0]), np.array([1.0, 0.5, 1.0, 0.2])
    last = np.clip(last, lo, hi)
    res = CommandFilter(lo, hi, max_step=0.1, reject_abs=2 * math.pi).apply(np.array(target), last)
    q = res.command
    assert np.isfinite(q).all() and (q >= lo).all() and (q <= hi).all()
    assert (np.abs(q - last) <= 0.1 + 1e-12).all()
    t = np.array(target)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(t) | (np.abs(t) > 2 * math.pi)
    np.testing.assert_array_equal(res.rejected, bad)
    np.testing.assert_array_equal(q[bad], last[bad])  # rejected joints hold
    ok = ~bad & (np.abs(np.clip(t, lo, hi) - last) <= 0.1)
    np.testing.assert_allclose(q[ok], np.clip(t, lo, hi)[ok], atol=1e-12)  # reachable targets are met exactly


# --- the DYNAMIXEL driver against the emulator ----------------------------------------------------
@needs_sdk
def test_connect_configures_with_torque_off_then_enables(leap):
    with DynamixelBusEmulator(range(16)) as emu:
        emu.set_position(6, 2048 + 300)  # a finger resting bent
        with DynamixelServoHand(leap, port=emu.port) as hand:
            for j in leap.joints:
                p, ig, d = (450, 0, 150) if j.name.endswith("_abd") else (600, 0, 200)
                got = [
                    emu.get(j.id, n)
                    for n in (
                        "operating_mode",
                        "position_p_gain",
                        "position_i_gain",
                        "position_d_gain",
                        "goal_current",
                        "return_delay_time",
                        "torque_enable",
                    )
                ]
                assert got == [5, p, ig, d, 350, 0, 1], j.name
                log = [(name, v) for _, dxl_id, name, v in emu.write_log if dxl_id == j.id]
                names = [n for n, _ in log]
                on = log.index(("torque_enable", 1))
                assert names.index("torque_enable") < names.index("operating_mode") < on
                assert max(names.index(n) for n in ("position_p_gain", "goal_current", "goal_position")) < on
            # torque came on holding the present position: no jump
            assert emu.goal_history(6) == [2048 + 300]
            np.testing.assert_allclose(hand.command[6], 300 / TPR, atol=1e-12)
            state = hand.read()
            assert state.alive.all()
            np.testing.assert_allclose(state.position[6], 300 / TPR, atol=1e-9)
            assert hand.stats()["dead_ids"] == []
        assert [emu.get(i, "torque_enable") for i in range(16)] == [0] * 16


@needs_sdk
def test_send_moves_present_position_towards_goal_and_read_converts(tmp_path):
    import yaml

    data = yaml.safe_load(LEAP_YAML.read_text())
    data["joints"] = data["joints"][:3]
    data["joints"][1].update(direction=-1, zero_offset=0.2)
    data["max_step_rad"] = 1.0
    cfg = config_from_dict(data, "three.yaml")
    target = np.array([0.3, 0.5, -0.2])
    with (
        DynamixelBusEmulator([0, 1, 2], time_constant_s=0.02) as emu,
        DynamixelServoHand(cfg, port=emu.port) as hand,
    ):
        hand.send(np.zeros(3))  # servo 1 first walks to its zero (offset 0.2 rad, within one step)
        sent = hand.send(target)
        np.testing.assert_allclose(sent, target, atol=0.5 / TPR)
        settle(hand)
        want = [
            round((math.pi + j.zero_offset + j.direction * q) * TPR)
            for j, q in zip(cfg.joints, target, strict=True)
        ]
        assert [emu.get(i, "goal_position") for i in range(3)] == want
        time.sleep(0.15)  # ≈ 7 time constants
        s = hand.read()
        np.testing.assert_allclose(s.position, target, atol=2 / TPR)
        np.testing.assert_allclose(
            s.position,
            [joint_of_ticks(cfg, i, emu.get(i, "present_position")) for i in range(3)],
            atol=2 / TPR,
        )
        assert np.all(np.abs(s.velocity) < 0.5) and np.all(np.abs(s.current) <= 350)


@needs_sdk
def test_random_targets_on_the_wire_stay_within_limits_and_step_cap(leap):
    """10,000 random targets (NaN, ±inf, huge, jumps): every goal the emulated servos received is
    inside the joint limits and within max_step_rad of the previous one."""
    sends = 0
    with DynamixelBusEmulator(range(16), record=True) as emu, DynamixelServoHand(leap, port=emu.port) as hand:
        lo, hi, cap = leap.lower, leap.upper, leap.max_step_rad
        specials = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e6, -7.0, 7.0, 3.0, -3.0])

        @settings(
            max_examples=50,
            deadline=None,
            database=None,
            derandomize=True,
            suppress_health_check=list(HealthCheck),
        )
        @given(
            seed=st.integers(0, 2**32 - 1),
            kind=st.sampled_from(["uniform", "walk", "jumps", "huge"]),
            spikes=st.lists(st.tuples(st.integers(0, 199), st.integers(0, 15), specials), max_size=60),
        )
        def run(seed, kind, spikes):
            nonlocal sends
            rng = np.random.default_rng(seed)
            if kind == "uniform":
                q = rng.uniform(lo - 1, hi + 1, (200, 16))
            elif kind == "walk":
                q = np.cumsum(rng.normal(0, 0.2, (200, 16)), axis=0)
            elif kind == "jumps":
                q = rng.choice([-4.0, 0.0, 4.0], (200, 16))
            else:
                q = rng.standard_cauchy((200, 16)) * 10.0 ** rng.integers(0, 300, (200, 16))
            for f, j, v in spikes:
                q[f, j] = v
            prev = hand.command
            for row in q:
                sent = hand.send(row)
                sends += 1
                assert np.isfinite(sent).all() and (sent >= lo - 1e-9).all() and (sent <= hi + 1e-9).all()
                assert (np.abs(sent - prev) <= cap + 1e-9).all()
                prev = sent

        run()
        settle(hand)
        assert sends == 10_000
        for i in range(16):
            q = joint_of_ticks(leap, i, emu.goal_history(i))  # what servo i actually received
            assert len(q) == 1 + sends  # the hold-position goal at connect, then one per send
            assert (q >= lo[i] - 1e-9).all() and (q <= hi[i] + 1e-9).all(), LEAP_JOINT_NAMES[i]
            assert np.abs(np.diff(q)).max() <= cap + 1e-9, LEAP_JOINT_NAMES[i]
        st_ = hand.stats()
        assert st_["nonfinite_rejected"] > 0 and st_["clipped"] > 0 and st_["step_capped"] > 0


@needs_sdk
def test_out_of_limit_start_walks_back_at_the_step_cap(leap):
    with DynamixelBusEmulator(range(16)) as emu:
        emu.set_position(1, 2048 - 600)  # index MCP pushed to −0.92 rad, below its −0.314 limit
        with DynamixelServoHand(leap, port=emu.port) as hand:
            for _ in range(10):
                hand.send(np.zeros(16))
            settle(hand)
        q = joint_of_ticks(leap, 1, emu.goal_history(1))
        assert q[0] == pytest.approx(-600 / TPR)
        assert np.abs(np.diff(q)).max() <= leap.max_step_rad + 1e-9 and q[-1] == pytest.approx(0, abs=1e-9)


@needs_sdk
def test_dead_servo_is_reported_others_keep_working_and_it_rejoins(leap, caplog):
    cfg = dataclasses.replace(leap, dead_retry_s=0.2)
    with (
        DynamixelBusEmulator(range(16), time_constant_s=0.01) as emu,
        DynamixelServoHand(cfg, port=emu.port) as hand,
    ):
        emu.kill(5)
        target = np.full(16, 0.2)
        for _ in range(5):
            hand.send(target)
            state = hand.read()
        s = hand.stats()
        assert s["dead_ids"] == [5] and s["died"] == 1 and not state.alive[5] and state.alive.sum() == 15
        assert (
            sum("servo 5" in r.getMessage() and "stopped answering" in r.getMessage() for r in caplog.records)
            == 1
        )
        n5 = len(emu.goal_history(5))
        time.sleep(0.05)
        state = hand.read()
        others = np.delete(np.arange(16), 5)
        np.testing.assert_allclose(state.position[others], 0.2, atol=2 / TPR)  # the rest tracked
        assert len(emu.goal_history(5)) == n5  # nothing is sent to a dead servo
        emu.revive(5)
        deadline = time.monotonic() + 3
        while hand.stats()["dead_ids"] and time.monotonic() < deadline:
            hand.send(target)
            hand.read()
        assert hand.stats()["dead_ids"] == [] and hand.stats()["revived"] == 1
        assert emu.get(5, "torque_enable") == 1 and emu.get(5, "operating_mode") == 5
        for _ in range(3):
            hand.send(target)  # rejoined from its present position, at the step cap
        settle(hand)
        q5 = joint_of_ticks(leap, 5, emu.goal_history(5))
        assert np.abs(np.diff(q5[n5:])).max() <= leap.max_step_rad + 1e-9


@needs_sdk
def test_fast_sync_read_driver_and_a_cut_chain(leap):
    data = _yaml(LEAP_YAML)
    cfg = config_from_dict({**data, "joints": data["joints"][:4], "fast_sync_read": True}, "fast.yaml")
    with (
        DynamixelBusEmulator([0, 1, 2, 3], time_constant_s=1e6) as emu,  # shafts stay where they are put
        DynamixelServoHand(cfg, port=emu.port) as hand,
    ):
        for i, ticks in enumerate((1900, 2100, 2300, 2500)):
            emu.set_position(i, ticks)
        s = hand.read()
        np.testing.assert_allclose(s.position, [joint_of_ticks(cfg, i, emu.get(i, "present_position"))
                                                for i in range(4)], atol=1 / TPR)  # fmt: skip
        assert emu.stats()["inst_0x8a"] >= 2
        emu.kill(2)  # the fast chain is cut short at servo 2: per-servo reads find the silent one
        s = hand.read()
        assert s.alive.tolist() == [True, True, False, True] and hand.stats()["dead_ids"] == [2]


@needs_sdk
def test_dropped_and_corrupted_replies_are_counted_and_retried(leap):
    with DynamixelBusEmulator(range(16)) as emu, DynamixelServoHand(leap, port=emu.port) as hand:
        emu.faults.drop_rate, emu.faults.crc_error_rate = 0.02, 0.02
        for k in range(30):
            hand.send(np.full(16, 0.01 * k))
            state = hand.read()
        emu.faults.drop_rate = emu.faults.crc_error_rate = 0.0
        s = hand.stats()
        assert s["rx_timeouts"] > 0 and s["rx_corrupt"] > 0 and s["retries"] > 0
        assert s["comm_errors"] == s["rx_timeouts"] + s["rx_corrupt"] + s["tx_errors"] + s["port_busy"]
        assert s["dead_ids"] == [] and state.alive.all()  # transient errors never kill a servo


@needs_sdk
def test_latency_slows_reads_and_too_much_latency_is_reported(leap):
    with DynamixelBusEmulator([0, 1, 2, 3]) as emu:
        cfg = config_from_dict({**_yaml(LEAP_YAML), "joints": _yaml(LEAP_YAML)["joints"][:4]}, "four.yaml")
        with DynamixelServoHand(cfg, port=emu.port) as hand:
            emu.faults.latency_s = 0.002  # well inside the SDK's ~34 ms timeout
            t = time.perf_counter()
            state = hand.read()
            assert time.perf_counter() - t >= 4 * 0.002 and state.alive.all()
            emu.faults.latency_s = 0.1  # replies arrive after the SDK gave up (late ones may then be
            state = (
                hand.read()
            )  # taken for the answer to a later request: the protocol has no sequence numbers)
            s = hand.stats()
            assert s["rx_timeouts"] >= 1 and s["retries"] >= 1 and np.isfinite(state.position).all()
            emu.faults.latency_s = 0.0
        deadline = time.monotonic() + 5  # the emulator first works off the late replies queued before it
        while any(emu.get(i, "torque_enable") for i in range(4)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [emu.get(i, "torque_enable") for i in range(4)] == [0] * 4  # the broadcast reached them


def _yaml(path):
    import yaml

    return yaml.safe_load(Path(path).read_text())


@needs_sdk
def test_no_servo_answering_is_a_clear_error(leap):
    with DynamixelBusEmulator([40]) as emu:
        with pytest.raises(NoResponseError, match=r"no servo answered.*servo scan"):
            with DynamixelServoHand(leap, port=emu.port):
                pass
        assert emu.get(40, "torque_enable") == 0
    with pytest.raises(DeviceError, match="cannot open"):
        DynamixelServoHand(leap, port="/dev/does-not-exist").connect()


def test_shape_errors_and_not_connected(leap):
    hand = SimServoHand(leap)
    with pytest.raises(GshoiError, match="not connected"):
        hand.send(np.zeros(16))
    with hand:
        with pytest.raises(ShapeError):
            hand.send(np.zeros(15))
        with pytest.raises(ShapeError):
            hand.send("fist")


# --- torque off on every exit ---------------------------------------------------------------------
@needs_sdk
def test_torque_off_after_exception_and_handlers_restored(leap):
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with DynamixelBusEmulator(range(16)) as emu:
        with pytest.raises(RuntimeError, match="boom"):
            with DynamixelServoHand(leap, port=emu.port) as hand:
                hand.send(np.full(16, 0.1))
                assert emu.get(3, "torque_enable") == 1
                raise RuntimeError("boom")
        assert [emu.get(i, "torque_enable") for i in range(16)] == [0] * 16
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


@needs_sdk
def test_signal_disables_torque_and_chains_to_the_previous_handler(leap):
    seen = []
    old = signal.signal(signal.SIGINT, lambda s, f: seen.append(s))
    try:
        with DynamixelBusEmulator(range(16)) as emu, DynamixelServoHand(leap, port=emu.port) as hand:
            hand.send(np.full(16, 0.1))
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(100):
                if seen:
                    break
                time.sleep(0.01)
            assert seen == [signal.SIGINT]  # our handler ran, then the user's one (which does not raise)
            hand.read()  # a round trip: the broadcast torque-off has been handled
            assert [emu.get(i, "torque_enable") for i in range(16)] == [0] * 16
        assert (
            signal.getsignal(signal.SIGINT) is not None and signal.getsignal(signal.SIGINT) != hand._on_signal
        )
    finally:
        signal.signal(signal.SIGINT, old)


CHILD = textwrap.dedent(
    """
    import signal, sys, time
    import numpy as np
    from hardware.servo import open_servo
    # Ctrl-C as in a terminal, also when the suite runs under nohup or in a background job,
    # whose children inherit SIGINT ignored (Python then never raises KeyboardInterrupt).
    signal.signal(signal.SIGINT, signal.default_int_handler)
    with open_servo("dynamixel:" + sys.argv[1], sys.argv[2]) as hand:
        print("ready", flush=True)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30:
            hand.send(np.full(16, 0.3 * np.sin(time.monotonic() - t0)))
            hand.read()
    print("finished", flush=True)
    """
)


@needs_sdk
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_torque_off_after_signal_in_a_subprocess(leap, sig):
    with DynamixelBusEmulator(range(16)) as emu:
        env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
        proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, emu.port, str(LEAP_YAML)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=REPO_ROOT,
        )
        try:
            assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
            time.sleep(0.2)
            assert [emu.get(i, "torque_enable") for i in range(16)] == [1] * 16
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=20)
        finally:
            proc.kill()
        assert "finished" not in out
        assert proc.returncode != 0 and (
            "KeyboardInterrupt" in err if sig == signal.SIGINT else proc.returncode == 143
        )
        assert [emu.get(i, "torque_enable") for i in range(16)] == [0] * 16


# --- the software hand ----------------------------------------------------------------------------
class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_sim_hand_first_order_tracking(leap):
    clock = FakeClock()
    hand = SimServoHand(leap, time_constant_s=0.05, clock=clock)
    with hand:
        sent = hand.send(np.full(16, 0.1))
        np.testing.assert_allclose(sent, 0.1)
        for dt in (0.01, 0.05, 0.2):
            clock.t += dt
            s = hand.read()
        np.testing.assert_allclose(s.position, 0.1 * (1 - math.exp(-0.26 / 0.05)), rtol=1e-9)
        assert hand.send(np.full(16, math.nan))[0] == pytest.approx(0.1)  # NaN holds
        assert hand.stats()["nonfinite_rejected"] == 1
        assert hand.send(np.full(16, 5.0))[1] == pytest.approx(0.1 + leap.max_step_rad)
    assert not hand.torque_on


def test_open_servo_specs(leap, tmp_path):
    assert isinstance(open_servo("sim-kinematic", LEAP_YAML), SimServoHand)
    with pytest.raises(GshoiError, match="make_plant"):  # the MuJoCo hand is injected by the CLI
        open_servo("sim", LEAP_YAML)
    h = open_servo("dynamixel:/dev/ttyX@1000000", leap)
    assert isinstance(h, DynamixelServoHand) and (h.port, h.baudrate) == ("/dev/ttyX", 1_000_000)
    assert open_servo("dynamixel", leap).port == "/dev/ttyUSB0"
    for bad in ("can:0", "dynamixel:/dev/x@fast"):
        with pytest.raises(GshoiError):
            open_servo(bad, leap)


# --- CLI ------------------------------------------------------------------------------------------
def _parser():
    from gshoi.cli import emulate, servo

    p = argparse.ArgumentParser(prog="gshoi")
    sub = p.add_subparsers(dest="command", required=True)
    servo.register(sub)
    emulate.register(sub)
    return p


@needs_sdk
def test_cli_scan_lists_the_emulated_servos(capsys):
    with DynamixelBusEmulator([1, 4, 9], model="XM430-W350", baudrate=1_000_000) as emu:
        args = _parser().parse_args(["servo", "scan", "--port", emu.port, "--baud", "1000000"])
        t = time.perf_counter()
        assert args.func(args) == 0
        assert time.perf_counter() - t < 5
        out = capsys.readouterr().out
        rows = [ln.split() for ln in out.splitlines()[1:-1]]
        assert [(int(r[0]), r[1], int(r[2])) for r in rows] == [(i, "XM430-W350", 1020) for i in (1, 4, 9)]
        assert out.splitlines()[-1].startswith("3 servo(s)")
        args = _parser().parse_args(["servo", "scan", "--port", emu.port, "--baud", "4000000", "--json"])
        assert args.func(args) == 0
        assert json.loads(capsys.readouterr().out)["servos"] == []  # wrong baud: nobody hears the host


@pytest.fixture(scope="module")
def small_track(tmp_path_factory):
    import torch

    from gshoi.data.track import PoseTrack
    from gshoi.hand import OpenHand, named_pose

    hand = OpenHand()
    names = ("open", "grasp", "fist", "pinch", "open")
    a = torch.stack([named_pose(hand, n) for n in names])
    pose = torch.stack([a[k] + (a[k + 1] - a[k]) * w for k in range(4) for w in torch.linspace(0, 1, 6)[:-1]])
    path = tmp_path_factory.mktemp("track") / "grasp.npz"
    PoseTrack.from_pose(hand, pose, torch.zeros(len(pose), 3), fps=50.0).save(path)
    return path


@pytest.mark.parametrize("servo", ["sim-kinematic", "sim", "dynamixel"])
def test_cli_play_streams_a_track_and_writes_stats(small_track, tmp_path, capsys, servo, request):
    if servo == "dynamixel":
        request.getfixturevalue("dxl")  # skips without dynamixel-sdk
    if servo == "sim":
        request.getfixturevalue("mujoco")  # the MuJoCo LEAP hand
    out = tmp_path / "stats.json"
    with DynamixelBusEmulator(range(16), time_constant_s=0.01) as emu:
        spec = f"dynamixel:{emu.port}" if servo == "dynamixel" else servo
        argv = ["servo", "play", "--servo", spec, "--config", str(LEAP_YAML), "--track", str(small_track)]
        args = _parser().parse_args([*argv, "--rate", "100", "--out", str(out)])
        assert args.func(args) == 0
        stats = json.loads(out.read_text())
        assert json.loads(capsys.readouterr().out) == stats
        assert stats["frames"] == stats["commands"] == 20 and stats["dead_ids"] == []
        assert stats["retargeter"] in ("LeapRetargeter", "fallback_euler")
        for key in ("clipped", "step_capped", "nonfinite_rejected", "comm_errors", "retries", "achieved_hz"):
            assert key in stats
        assert 20 <= stats["achieved_hz"] <= 110
        if servo == "sim":  # the MuJoCo LEAP hand followed the track
            assert stats["servo_stats"]["plant"] == "LeapHandSim" and stats["servo_stats"]["sim_steps"] > 0
            assert stats["tracking_error_rad"]["max"] < 1.0
        if servo == "dynamixel":
            assert len(emu.goal_history(1)) == 21 and emu.get(1, "torque_enable") == 0
            assert stats["tracking_error_rad"]["max"] < 1.0


@needs_sdk
def test_cli_play_generic_hand_through_sources(small_track, tmp_path):
    from hardware.servo.playback import play_track

    with DynamixelBusEmulator(range(11, 17), model="XM430-W350", baudrate=1_000_000) as emu:
        stats = play_track(f"dynamixel:{emu.port}", GENERIC_YAML, small_track, rate=200)
        assert stats["commands"] == 20 and stats["dead_ids"] == []
        assert emu.get(11, "goal_current") == round(500 / 2.69)  # mA → XM430 current units
        gen = load_servo_config(GENERIC_YAML)
        for i, j in enumerate(gen.joints):
            q = joint_of_ticks(gen, i, emu.goal_history(j.id))
            assert (q >= j.lower - 1e-9).all() and (q <= j.upper + 1e-9).all()


def test_emulate_dynamixel_command_prints_the_port(capsys):
    args = _parser().parse_args(
        ["emulate", "dynamixel", "--ids", "0-2", "--seconds", "0.2", "--faults", "drop=0.1"]
    )
    assert args.func(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("/dev/") and "3 x XC330-M288" in lines[1]
    assert "emulator_stats" in json.loads(lines[-1])
