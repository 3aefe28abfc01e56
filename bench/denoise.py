"""Latency of the denoiser on one 10-frame window (2 CPU cores); prints ONE JSON object.

Breakdown: representation (anchor selection + J2GS depth maps + unprojection), diffusion
(per network step and total), decoding, pose fit (and its share of the total) and GDP, for
the few-step DDIM sampler and the full DDPM chain from t0. ``fit_alone``: the pose fit of
the window on its own, with the autodiff (JVP, the old) and the analytic Jacobian, and with
the legacy and the metric smoothness, timed in this process (ratios are what to compare).
``online``: the live model (:class:`gshoi.online.OnlineDenoiser`, the online default
checkpoint or ``--online-checkpoint``) frame by frame over the demo track:
median and p99 milliseconds per frame (goal ≤ 10 ms on 1 thread).
The window is the first 10 frames of the bundled demo sequence (gshoi/assets/demo) when it
exists, else a grasp hovering over a synthetic box.
The checkpoint is the shipped one (``--checkpoint`` to change); without one, a randomly
initialised network of the default size is timed (latency does not depend on the weights).

    .venv/bin/python bench/denoise.py [--checkpoint DIR] [--repr j2gs|anchor] [--repeats 3] [--threads 1] \
        [--out docs/results/bench_denoise.json]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from gshoi.versions import emit_report

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _window():
    from gshoi.data.track import PoseTrack
    from gshoi.gaussians.ply import read_ply

    demo = Path(__file__).resolve().parents[1] / "gshoi" / "assets" / "demo"
    if (demo / "noisy.npz").is_file():
        track = PoseTrack.load(demo / "noisy.npz").frames(slice(0, 10))
        return track, read_ply(demo / "gaussians.ply"), "demo"
    from gshoi.data.shapes import make_shape
    from gshoi.gaussians.synthetic import synthetic_object_gaussians
    from gshoi.hand import OpenHand, named_pose

    mesh = make_shape("box")
    g = synthetic_object_gaussians(mesh, n_surface=3000, n_interior=200, seed=0)
    hand = OpenHand()
    trans = torch.tensor([[-0.03, 0.0, float(mesh.bounds[1, 2]) + 0.02]]).repeat(10, 1)
    track = PoseTrack.from_pose(hand, named_pose(hand, "grasp").expand(10, 16, 3).clone(), trans)
    return track, g, "synthetic box"


def _random_checkpoint(repr_name: str) -> Path:
    from gshoi.diffusion import DenoiserNet, ModelConfig, save_checkpoint
    from gshoi.diffusion.schedule import GaussianDiffusion
    from gshoi.reprs import get_representation

    rep = get_representation(repr_name)
    mc = ModelConfig(anchors=rep.num_anchors, channels=rep.channels)
    net = DenoiserNet(mc)
    out = Path(tempfile.mkdtemp(prefix="gshoi-bench-"))
    cfg = {"model": mc.to_dict(), "representation": {"name": rep.name, "config": rep.config},
           "diffusion": GaussianDiffusion().config}  # fmt: skip
    save_checkpoint(out, net, config=cfg, step=0)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint")
    p.add_argument("--repr", default="j2gs")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--online-checkpoint", help="online timing checkpoint (default: shipped:anchor_v2)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--ddim-steps", type=int, default=None, help="default: the checkpoint's")
    p.add_argument("--t0", type=int, default=None, help="default: the checkpoint's")
    p.add_argument("--out", help="also write the JSON here")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    from gshoi.denoiser import DenoiseConfig, Denoiser, shipped_checkpoint

    track, gaussians, source = _window()
    untrained = False
    ckpt = a.checkpoint
    if ckpt is None:
        try:
            ckpt = shipped_checkpoint(a.repr)
        except Exception:  # no shipped checkpoint: time an untrained network
            ckpt, untrained = _random_checkpoint(a.repr), True
    base = Denoiser(ckpt, config=DenoiseConfig(t0=a.t0, steps=a.ddim_steps))
    t0, ddim_steps = base.t0, base.steps
    result: dict = {
        "benchmark": "denoise one 10-frame window",
        "window": source,
        "checkpoint": str(ckpt),
        "untrained_weights": untrained,
        "representation": base.repr.config,
        "threads": a.threads,
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "python": platform.python_version(),
        "samplers": {},
    }
    den = base.with_config(sampler="ddim", steps=ddim_steps)
    den(track, gaussians)  # warm-up (numba compile cache, allocator)
    for name, cfg in (("ddim", {"sampler": "ddim", "steps": ddim_steps}), ("ddpm", {"sampler": "ddpm"})):
        den = base.with_config(**cfg)
        runs = []
        for r in range(a.repeats):
            t = time.perf_counter()
            res = den(track, gaussians, seed=r)
            runs.append({**res.timings, "wall_s": time.perf_counter() - t})
        med = {k: statistics.median(x[k] for x in runs) for k in runs[0]}
        n_steps = ddim_steps if name == "ddim" else t0 + 1
        med["diffusion_per_step_s"] = med["diffusion_s"] / n_steps
        med["network_steps"] = n_steps
        med["fit_share"] = med["fit_s"] / med["total_s"]
        result["samplers"][name] = med
    result["fit_alone"] = _fit_alone(base, track, gaussians, a.repeats)
    result["online"] = _online(a.online_checkpoint, gaussians)
    result["goal_end_to_end_s"] = 1.0
    result["ddim_meets_goal"] = result["samplers"]["ddim"]["total_s"] <= 1.0
    emit_report(result, a.out)


def _online(checkpoint, gaussians) -> dict:
    """Milliseconds per frame of the online denoiser over the demo track (3 passes)."""
    import numpy as np

    from gshoi.data.track import PoseTrack
    from gshoi.errors import MissingFileError
    from gshoi.online import OnlineDenoiser

    try:
        live = OnlineDenoiser(gaussians, checkpoint)
    except MissingFileError as exc:
        return {"skipped": str(exc)}
    demo = Path(__file__).resolve().parents[1] / "gshoi" / "assets" / "demo" / "noisy.npz"
    kp = np.asarray(PoseTrack.load(demo).keypoints) if demo.is_file() else np.zeros((0, 21, 3))
    per = []
    for _ in range(3):
        live.reset()
        for f in kp:
            t = time.perf_counter()
            live.step(f)
            per.append(time.perf_counter() - t)
    per = np.asarray(per[len(kp) :]) if len(per) > len(kp) else np.asarray(per)  # the first pass warms up
    return {
        "checkpoint": str(live.checkpoint), "frames": len(kp), "window": live.window,
        "reselect_every": live.reselect_every, "t0": live.t0,
        "per_frame_ms_p50": round(float(np.median(per)) * 1e3, 3) if len(per) else None,
        "per_frame_ms_p99": round(float(np.percentile(per, 99)) * 1e3, 3) if len(per) else None,
        "goal_ms": 10.0,
    }  # fmt: skip


def _fit_alone(den, track, gaussians, repeats: int) -> dict:
    """Median seconds of the window's pose fit: JVP vs analytic Jacobian, legacy vs metric smoothness."""
    from gshoi.hand.fit import Smoothness, fit_pose

    joints, _ = den.denoise_joints(torch.as_tensor(track.keypoints), gaussians)
    hand = den._hand_for(track)
    kw = dict(
        shape=torch.as_tensor(track.shape).float(), init_pose=track.pose.float(),
        init_trans=torch.as_tensor(track.trans).float(), iterations=den.config.fit_iterations,
    )  # fmt: skip
    out: dict = {"frames": len(track), "iterations_cap": den.config.fit_iterations}
    for sname, smooth in (
        ("legacy", Smoothness.legacy(den.config.smooth_weight)),
        ("metric", den.smoothness()),
    ):
        for jac in ("jvp", "analytic"):
            fit_pose(hand, joints, smooth=smooth, jacobian=jac, **kw)  # warm-up
            times, its = [], 0
            for _ in range(repeats):
                t = time.perf_counter()
                its = fit_pose(hand, joints, smooth=smooth, jacobian=jac, **kw).iterations
                times.append(time.perf_counter() - t)
            out[f"{sname}_{jac}_s"] = statistics.median(times)
            out[f"{sname}_{jac}_iterations"] = its
        out[f"{sname}_speedup_analytic_vs_jvp"] = out[f"{sname}_jvp_s"] / out[f"{sname}_analytic_s"]
    return out


if __name__ == "__main__":
    main()
