"""``--servo sim`` benchmark: prints one JSON object.

    python bench/teleop_sim.py [--seconds S] [--rate HZ]

* the live loop (synthetic tracker → control thread) on the same machine, one after the other,
  with ``--servo none``, ``--servo sim`` (the MuJoCo LEAP hand, a sphere in the scene), and
  ``--servo sim`` with the video worker and with force feedback (sim contacts → a null writer):
  sustained loop rate, overruns, latency p50/p99, the ``send`` stage (where MuJoCo steps) and the
  ``observe`` stage (the hooks' cost on the control thread);
* the plant alone: one control period of MuJoCo steps (8.3 ms = 4 steps of 2 ms);
* one offscreen frame (320×240) and one fingertip SDF query (the human force-feedback source),
  exact (MeshSDF) and sampled (GridSdf, with its one-off build time).
Timings depend on the machine and its load; the JSON says which machine it was and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, ROOT)
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "1")

from gshoi.versions import with_versions  # noqa: E402

SPHERE = np.array([[1, 0, 0, 0.16], [0, 1, 0, 0.06], [0, 0, 1, -0.0375], [0, 0, 0, 1.0]])


def _plant(hand):
    from hardware.robots.chain import load_robot_spec
    from hardware.robots.leap_hand import LEAP_YAML
    from sim.leap_hand import LeapHandSim, build_leap_model

    return LeapHandSim(build_leap_model(load_robot_spec(LEAP_YAML), "shape:sphere", SPHERE), hand.joint_names)


def live(kind: str, seconds: float, rate: float, video_dir: str) -> dict:
    from hardware.servo.config import load_servo_config
    from hardware.servo.null import NullServoHand
    from hardware.servo.plant import PlantServoHand
    from hardware.teleop.config import TeleopConfig
    from hardware.teleop.haptics import ForceFeedback, sim_forces
    from hardware.teleop.loop import TeleopLoop
    from hardware.trackers.factory import open_tracker

    hand = load_servo_config(os.path.join(ROOT, "configs", "leap_hand.yaml"))
    observers, video, ff = [], None, None
    if kind == "none":
        servo = NullServoHand(hand)
    else:
        plant = _plant(hand)
        servo = PlantServoHand(hand, plant)
        if "video" in kind:
            from sim import constants as C
            from sim.video import SimVideo

            video = SimVideo(plant.model, os.path.join(video_dir, "bench.gif"), camera=C.LEAP_CAMERA)
            observers.append(lambda t, c, kp: video.offer(t, plant.snapshot))
        if "ff" in kind:
            ff = ForceFeedback(lambda v: None).start()
            chains = plant.lm.chain_names
            observers.append(lambda t, c, kp: ff.publish(sim_forces(servo.contact_forces(), chains, 2.0)))
    loop = TeleopLoop(
        open_tracker("synthetic:0"),
        servo,
        TeleopConfig(rate_hz=rate, reengage_s=0.1, ramp_s=0.3),
        status=False,
        observers=observers,
    )
    with loop:
        time.sleep(1.0)
        loop.clear_measures()
        n0, o0, w0 = loop.counts["ticks"], loop.counts["overruns"], time.perf_counter()
        time.sleep(seconds)
        n1, o1, w1 = loop.counts["ticks"], loop.counts["overruns"], time.perf_counter()
        s = loop.stats()
    out = {
        "loop_hz": round((n1 - n0) / (w1 - w0), 1),
        "overruns": o1 - o0,
        "latency_p50_ms": s["latency_p50_ms"],
        "latency_p99_ms": s["latency_p99_ms"],
        "send": {k: s["stages"]["send"][k] for k in ("p50_ms", "p99_ms")},
        "observe": {k: s["stages"]["observe"][k] for k in ("p50_ms", "p99_ms")} if observers else None,
    }
    if video is not None:
        v = video.close()
        out["video"] = {k: v[k] for k in ("offered", "dropped", "rendered", "render_ms_mean")}
    if ff is not None:
        out["force_feedback"] = ff.close()
    return out


def micro() -> dict:
    import mujoco

    from gshoi.data.object_spec import load_object_mesh
    from gshoi.mesh import MeshSDF
    from hardware.servo.config import load_servo_config
    from hardware.teleop.haptics import FingertipSdfDepth, GridSdf

    hand = load_servo_config(os.path.join(ROOT, "configs", "leap_hand.yaml"))
    plant = _plant(hand)
    plant.reset(np.zeros(16))
    plant.set_torque(True)
    plant.set_target(np.full(16, 0.6))
    t = time.perf_counter()
    n = 300
    for _ in range(n):
        plant.advance(1 / 120)
    period_ms = (time.perf_counter() - t) / n * 1e3
    r = mujoco.Renderer(plant.model, 240, 320)
    d = mujoco.MjData(plant.model)
    mujoco.mj_forward(plant.model, d)
    times = []
    for _ in range(5):
        a = time.perf_counter()
        r.update_scene(d, camera="teleop_view")
        r.render()
        times.append(time.perf_counter() - a)
    r.close()
    mesh = load_object_mesh("shape:sphere")
    kp = np.random.default_rng(0).normal(0, 0.05, (21, 3))
    exact = FingertipSdfDepth(MeshSDF.of(mesh))
    a = time.perf_counter()
    for _ in range(20):
        exact(kp)
    exact_ms = (time.perf_counter() - a) / 20 * 1e3
    a = time.perf_counter()
    grid = FingertipSdfDepth(GridSdf.of(mesh))
    build_s = time.perf_counter() - a
    a = time.perf_counter()
    for _ in range(1000):
        grid(kp)
    return {
        "plant_period_ms": round(period_ms, 4),
        "render_320x240_ms_median": round(float(np.median(times)) * 1e3, 2),
        "fingertip_sdf_exact_ms": round(exact_ms, 3),
        "fingertip_sdf_grid_ms": round((time.perf_counter() - a) / 1000 * 1e3, 4),
        "grid_sdf_build_s": round(build_s, 3),
    }


def main() -> None:
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=120.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        runs = {k: live(k, args.seconds, args.rate, tmp) for k in ("none", "sim", "sim+video", "sim+ff")}
    out = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_avg": os.getloadavg()},
        "rate_hz": args.rate,
        "seconds": args.seconds,
        "live": runs,
        "micro": micro(),
    }
    print(json.dumps(with_versions(out), indent=1))


if __name__ == "__main__":
    main()
