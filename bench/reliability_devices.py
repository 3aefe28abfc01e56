"""Device-layer reliability under injected faults: prints one JSON object.

    python bench/reliability_devices.py [--quick] [--seed N] [--out FILE]

Everything goes through the emulators and the real protocols (see hardware/emulators/faults/,
the one home of the fault-injection helpers, shared with tests/hardware/emulators/test_faults.py):

* trackers: malformed messages of every kind — Leap v6 JSON over the WebSocket emulator,
  LucidGloves lines over the pty glove, HID reports through the tracker's injected transport —
  mixed with valid ones; each must land in the counter its kind names (``mismatch`` empty) and
  no reader may crash (``crashes`` 0);
* disconnects: aborted connections, service restarts, unplugged gloves; ``max_reconnect_s`` is
  from the device being back to the next frame (≤ 1 s), with the last frame held meanwhile;
* ESP32 gloves: a default reader detects 0…4095, a noisy AVR glove is not taken for one;
* servos: random targets (out of limits, jumps, NaN/Inf/huge) under dropped replies, CRC errors,
  garbage, latency/jitter and servos that die and return; every Goal Position the emulated
  servos received is checked (``unsafe_commands``, ``step_cap_violations`` 0);
* shutdown: child processes (the servo context manager, and ``gshoi servo play``) stopped by
  SIGINT, SIGTERM or exceptions at random points (start-up, streaming, the torque-off itself);
  ``torque_left_on`` counts runs after which any servo's Torque Enable read 1 (0).

``run(full=True)``: ≥ 10,000 messages per tracker (≥ 10,000 malformed in all), 10,000 servo
targets, 60 signal runs (a few minutes); ``run(full=False)``: the CI-sized subset.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gshoi.versions import with_versions  # noqa: E402

#: Must-be-zero totals appear once, at the top (bench/reliability.py sums them over the whole tree).
_TOP_LEVEL = ("violations", "unsafe_commands", "step_cap_violations", "torque_left_on", "crashes", "failures")


def _play_command(track: Path):
    """``gshoi servo play`` as a signal-run child (port → argv)."""

    def make(port: str) -> list[str]:
        return [
            sys.executable,
            "-m",
            "gshoi.cli",
            "servo",
            "play",
            "--servo",
            f"dynamixel:{port}",
            "--config",
            str(REPO / "configs" / "leap_hand.yaml"),
            "--track",
            str(track),
            "--rate",
            "100",
            "--loops",
            "1000",
        ]

    return make


def _write_track(path: Path, seed: int) -> Path:
    """A short replayable track (synthetic keypoints, palm-rigid poses) for ``servo play``."""
    from hardware.trackers.probe import frames_to_track
    from hardware.trackers.synthetic import SyntheticTracker

    with SyntheticTracker(seed, fps=100.0, realtime=False, duration=1.0) as tr:
        end = time.monotonic() + 10.0
        while tr.running and time.monotonic() < end:
            time.sleep(0.01)
        frames = tr.drain()
    return frames_to_track(frames).save(path)


def run(full: bool = True, seed: int = 0) -> dict:
    """The fault-injection runs; see the module docstring. Returns the counted outcomes."""
    from hardware.emulators import faults as F

    t_all = time.perf_counter()
    n_msgs = 12_000 if full else 1_000
    sizes = {
        "messages_per_tracker": n_msgs,
        "reconnect_cycles": 10 if full else 2,
        "servo_targets": 10_000 if full else 500,
        "signal_runs": 60 if full else 6,
    }
    timings: dict[str, float] = {}

    def timed(name, fn, *args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        timings[name] = round(time.perf_counter() - t0, 2)
        return out

    trackers = {
        "leap-ws": timed("leap_fuzz_s", F.fuzz_leap, n_msgs, seed, valid_share=0.15),
        "lucidgloves": timed("glove_fuzz_s", F.fuzz_glove, n_msgs, seed, valid_share=0.15),
        "hid": timed("hid_fuzz_s", F.fuzz_hid, n_msgs, seed, valid_share=0.15),
    }
    cycles = sizes["reconnect_cycles"]
    reconnect = {
        "leap-ws": timed("leap_reconnect_s", F.reconnect_leap, cycles, seed),
        "lucidgloves": timed("glove_reconnect_s", F.reconnect_glove, cycles, seed),
        "hid": timed("hid_reconnect_s", F.reconnect_hid, cycles, seed),
    }
    esp32 = timed("esp32_s", F.esp32_detection, 1.0, seed)
    servo = timed("servo_fuzz_s", F.fuzz_servo, sizes["servo_targets"], seed)
    with tempfile.TemporaryDirectory(prefix="gshoi-rel-") as tmp:
        extra = []
        if full:
            track = _write_track(Path(tmp) / "track.npz", seed)
            extra = [("gshoi servo play", _play_command(track))]
        signals = timed(
            "signal_runs_s", F.signal_runs, sizes["signal_runs"], seed, extra_commands=extra, extra_share=0.4
        )

    times = [r["max_reconnect_s"] for r in reconnect.values() if r["max_reconnect_s"] is not None]
    out = {
        "full": full,
        "seed": seed,
        "sizes": sizes,
        # trackers
        "messages_sent": sum(r["messages_sent"] for r in trackers.values()),
        "malformed_sent": sum(r["malformed_sent"] for r in trackers.values()),
        "by_kind": {name: r["by_kind"] for name, r in trackers.items()},
        "counted": {name: r["counted"] for name, r in trackers.items()},
        "count_mismatches": {name: r["mismatch"] for name, r in trackers.items() if r["mismatch"]},
        "crashes": sum(r["crashes"] for r in trackers.values()),
        # disconnects
        "reconnects": sum(r["reconnected"] for r in reconnect.values()),
        "disconnects": sum(r["disconnects"] for r in reconnect.values()),
        "max_reconnect_s": max(times) if times else None,
        "held_last_frame": all(r["held_last_frame"] for r in reconnect.values()),
        "reconnect": {name: {k: v for k, v in r.items() if k != "events"} for name, r in reconnect.items()},
        "esp32_detection": esp32,
        # servos
        "servo_targets": servo["servo_targets"],
        "faults_injected": servo["faults_injected"],
        "faults_by_kind": servo["faults_by_kind"],
        "retries": servo["retries"],
        "flagged": servo["flagged"],
        "unsafe_commands": servo["unsafe_commands"],
        "step_cap_violations": servo["step_cap_violations"],
        "servo": {k: v for k, v in servo.items() if k not in _TOP_LEVEL},
        "violations": servo["violations"],
        # shutdown
        "signal_runs": signals["signal_runs"],
        "torque_left_on": signals["torque_left_on"],
        "signals": {k: v for k, v in signals.items() if k not in _TOP_LEVEL},
        "timings_s": timings,
        "seconds": round(time.perf_counter() - t_all, 1),
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "load": os.getloadavg()[0]},
    }
    out["ok"] = bool(
        out["crashes"] == 0
        and not out["count_mismatches"]
        and out["max_reconnect_s"] is not None
        and out["max_reconnect_s"] <= 1.0
        and out["reconnects"] == out["disconnects"]
        and out["held_last_frame"]
        and esp32["ok"]
        and out["unsafe_commands"] == 0
        and out["step_cap_violations"] == 0
        and not servo["torque_left_on_after_exit"]
        and out["torque_left_on"] == 0
        and signals["hung"] == 0
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="the CI-sized subset instead of the full run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args()
    report = with_versions(run(full=not args.quick, seed=args.seed))
    text = json.dumps(report)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
