"""Teleop loop benchmark: prints one JSON object (save it with ``> docs/results/bench_teleop.json``).

    python bench/teleop.py [--seconds S] [--rate HZ] [--skip-denoise] [--emulators process|both]
                            [--rt-priority N]

* the live loop with ``--denoise off``: Leap WebSocket emulator (110 fps) → tracker thread →
  control thread → DYNAMIXEL bus emulator on a pty (16 XC330 through dynamixel-sdk):
  sustained loop rate, overruns, tracker-to-servo-write latency p50/p99, per-stage p50/p99
  (targets: ≥ 120 Hz, p99 ≤ 15 ms), and what the emulated servos received (wire safety).
  The emulators run in child processes, as real devices do (``live_loop_denoise_off``); with
  ``--emulators both`` (default) also as threads of this process, where they compete with the
  loop for the GIL (``live_loop_denoise_off_inprocess_emulators``, a pessimistic second figure);
  and with ``--rt-priority N`` (default 50) once more with the teleop config's ``rt_priority``,
  the control thread on the real-time scheduler (``live_loop_denoise_off_rt_priority``: what a
  tuned deployment gets on a busy machine; ``rt_priority`` 0 in it means it was refused);
* the same live loop with ``--denoise online`` (``live_loop_denoise_online``): the loop's own
  figures, and the online worker's result rate, its latency (submit → result) and the added
  latency (a frame's undenoised servo write → its denoised one; target ≥ 30 Hz, p99 ≤ 50 ms);
* streaming IK frames/s (one thread) on the emulator's keypoints;
* trigger mode: the full denoise pipeline (J2GS + diffusion + GDP, shipped checkpoint, the
  demo object) on one window, median of three (target ≤ 1 s).
Timings depend on the machine and its load; the JSON says which machine it was.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np
import torch

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, ROOT)  # the repository's `hardware` package, not bench/hardware.py

from gshoi.versions import with_versions  # noqa: E402


def live_loop(
    seconds: float, rate: float, emulators: str = "process", rt_priority: int = 0, online: bool = False
) -> dict:
    """The live loop against the Leap and bus emulators, run in child processes (``"process"``:
    like real devices, outside the loop's GIL) or as threads of this process (``"inprocess"``:
    they then compete with the loop for the GIL, which no real device does). ``online``: with
    ``--denoise online`` (the shipped online denoiser and the demo object, placed where the
    emulator's hand is)."""
    from contextlib import ExitStack

    from hardware.emulators.dynamixel_bus import DynamixelBusEmulator
    from hardware.emulators.leap_ws_server import LeapWsEmulator
    from hardware.emulators.process import EmulatorProcess
    from hardware.servo.config import load_servo_config
    from hardware.servo.dynamixel import DynamixelServoHand
    from hardware.teleop.config import TeleopConfig
    from hardware.teleop.loop import TeleopLoop
    from hardware.trackers.factory import open_tracker

    config_path = os.path.join(ROOT, "configs", "leap_hand.yaml")
    hand = load_servo_config(config_path)
    bus_opts = {
        "ids": list(hand.ids),
        "model": hand.model,
        "baudrate": hand.baudrate,
        "return_delay_time": 0,  # docs/servo.md: Return Delay 0 on a real hand
        "record": False,
    }
    leap_opts = {"fps": 110, "seed": 0, "synthetic_seconds": seconds + 5}
    with ExitStack() as stack:
        if emulators == "process":
            bus = stack.enter_context(EmulatorProcess("dynamixel", monitor_config=config_path, **bus_opts))
            leap = stack.enter_context(EmulatorProcess("leap", **leap_opts))
            port, url = bus.address, leap.address
        else:
            emu = stack.enter_context(DynamixelBusEmulator(**bus_opts))
            leap_emu = stack.enter_context(LeapWsEmulator(**leap_opts))
            port, url = emu.port, leap_emu.url
        online_fn = _demo_online_fn(leap_opts) if online else None
        loop = TeleopLoop(
            open_tracker(f"leap-ws:{url}"),
            DynamixelServoHand(hand, port=port),
            TeleopConfig(
                rate_hz=rate, reengage_s=0.1, ramp_s=0.3, rt_priority=rt_priority,
                denoise="online" if online else "off",
            ),
            status=False,
            online_fn=online_fn,
        )  # fmt: skip
        with loop:
            time.sleep(1.0)  # warm-up: re-engage, ramp, the retargeter's cold start
            loop.clear_measures()  # measure the steady state only
            n0, o0, w0 = loop.counts["ticks"], loop.counts["overruns"], time.perf_counter()
            c0 = time.process_time()
            time.sleep(seconds)
            n1, o1, w1 = loop.counts["ticks"], loop.counts["overruns"], time.perf_counter()
            c1 = time.process_time()
        s = loop.stats()
    out = {
        "emulators": emulators,
        "seconds": seconds,
        "rate_hz": rate,
        "rt_priority": s["rt_priority"],  # the control thread's SCHED_FIFO priority (0: normal)
        "loop_hz": round((n1 - n0) / (w1 - w0), 2),
        "overruns": o1 - o0,
        "latency_p50_ms": s["latency_p50_ms"],
        "latency_p99_ms": s["latency_p99_ms"],
        "latency_max_ms": s["latency_max_ms"],
        # where the latency goes: the frame's age when its tick starts, and the tick's wake-up delay
        "frame_age_p50_ms": s["frame_age_p50_ms"],
        "frame_age_p99_ms": s["frame_age_p99_ms"],
        "wake_late_p50_ms": s["wake_late_p50_ms"],
        "wake_late_p99_ms": s["wake_late_p99_ms"],
        "stages": {k: {"p50_ms": v["p50_ms"], "p99_ms": v["p99_ms"]} for k, v in s["stages"].items()},
        "tracker_fps": s["tracker"]["mean_fps"],
        "loop_process_cpu": round((c1 - c0) / (w1 - w0), 3),  # CPU-seconds per second, all threads
        "holds": s["holds"],
        "tracking_lost": s["tracking_lost"],
        "servo_comm_errors": s["servo"].get("comm_errors"),
    }
    if online:
        keys = ("rate_hz", "latency_p50_ms", "latency_p99_ms", "compute_p50_ms", "compute_p99_ms",
                "added_latency_p50_ms", "added_latency_p99_ms", "submitted", "applied", "carried",
                "superseded", "late", "failures")  # fmt: skip
        out["online"] = {k: s["online"][k] for k in keys}
    if emulators == "process":
        wire = (bus.result or {}).get("wire_safety")
        out["wire_safety"] = None if wire is None else {k: v for k, v in wire.items() if k != "violations"}
    return out


def _demo_online_fn(leap_opts: dict):
    """The online denoiser over the demo object, placed at the emulator hand's mean palm position
    (so that the anchors are near the hand, as in a grasp)."""
    from gshoi.gaussians.ply import read_ply
    from gshoi.online import OnlineDenoiser
    from hardware.emulators.leap_ws_server import LeapWsEmulator
    from hardware.teleop.denoise import make_online_fn

    emu = LeapWsEmulator(**{k: v for k, v in leap_opts.items() if k in ("fps", "seed", "synthetic_seconds")})
    kp = np.stack([emu.hands_at(i)[0][0] for i in range(0, 200, 10)]).astype(np.float64)
    pose = np.eye(4)
    pose[:3, 3] = kp[:, [0, 5, 9, 13, 17]].reshape(-1, 3).mean(0)
    g = read_ply(os.path.join(ROOT, "gshoi", "assets", "demo", "gaussians.ply"))
    return make_online_fn(OnlineDenoiser(g), pose)


def stream_ik(frames: int = 3000) -> dict:
    from gshoi.hand import OpenHand
    from gshoi.hand.stream_ik import StreamingIK
    from hardware.emulators.leap_ws_server import LeapWsEmulator

    emu = LeapWsEmulator(fps=110, seed=1, synthetic_seconds=frames / 110 + 1)
    kp = np.stack([emu.hands_at(i)[0][0] for i in range(frames)]).astype(np.float64)
    ik = StreamingIK(OpenHand())
    ik.warmup()
    ik.step(kp[0])
    t0 = time.perf_counter()
    errs = [ik.step(k).error_m for k in kp]
    dt = time.perf_counter() - t0
    return {
        "frames": frames,
        "frames_per_s": round(frames / dt, 1),
        "mean_error_mm": round(1e3 * float(np.nanmean(errs)), 3),
    }


def trigger_denoise(repeats: int = 3) -> dict:
    from gshoi.data.track import PoseTrack
    from gshoi.denoiser import Denoiser
    from gshoi.gaussians.ply import read_ply
    from hardware.retarget import LeapRetargeter
    from hardware.teleop.denoise import make_denoise_fn

    demo = os.path.join(ROOT, "gshoi", "assets", "demo")
    track = PoseTrack.load(os.path.join(demo, "noisy.npz"))
    g = read_ply(os.path.join(demo, "gaussians.ply"))
    rt = LeapRetargeter()
    fn = make_denoise_fn(Denoiser(), g, lambda kp: rt.retarget(kp))
    poses = np.concatenate([track.global_orient[:10, None], track.finger_pose[:10]], axis=1).astype(
        np.float64
    )
    trans = np.asarray(track.trans[:10], dtype=np.float64)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(poses, trans, 30.0)
        times.append(time.perf_counter() - t0)
    return {
        "window_frames": 10,
        "seconds": [round(t, 3) for t in times],
        "median_s": round(statistics.median(times), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=120.0)
    ap.add_argument("--skip-denoise", action="store_true")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=50,
        help="also run the loop with this teleop rt_priority (SCHED_FIFO; 0: skip that run)",
    )
    ap.add_argument(
        "--emulators",
        choices=("process", "both"),
        default="both",
        help="process: emulators in child processes (the headline figure); both: also in-process",
    )
    a = ap.parse_args()
    torch.set_num_threads(1)
    out = {
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "load_avg": os.getloadavg(),
        },
        "live_loop_denoise_off": live_loop(a.seconds, a.rate, "process"),
        "stream_ik": stream_ik(),
    }
    if not a.skip_denoise:  # the online mode: its worker's rate and the latency it adds
        out["live_loop_denoise_online"] = live_loop(a.seconds, a.rate, "process", online=True)
    if a.rt_priority > 0:  # the same, with the control thread on the real-time scheduler
        out["live_loop_denoise_off_rt_priority"] = live_loop(a.seconds, a.rate, "process", a.rt_priority)
    if a.emulators == "both":  # second figure: the emulators' threads share the loop's GIL
        out["live_loop_denoise_off_inprocess_emulators"] = live_loop(a.seconds, a.rate, "inprocess")
    if not a.skip_denoise:
        out["trigger_denoise"] = trigger_denoise()
    print(json.dumps(with_versions(out), indent=1))


if __name__ == "__main__":
    main()
