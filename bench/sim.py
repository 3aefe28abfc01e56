"""Simulation benchmark: prints one JSON object.

    python bench/sim.py [--workers W] [--grasps N] [--duration S] [--coacd default|quick] [--seed K]
                        [--abort-candidates M] [--only-abort]

* six-direction test throughput (grasps/s) on N grasps (a constructed power grasp of the
  built-in can, perturbed with seeded noise), with 1 and with W worker processes (pool start-up
  included);
* CoACD time per built-in object (no cache; convex objects use their hull and skip CoACD);
* simulated steps/s of a held grasp of the can and of the mug (CoACD pieces);
* the held fraction of the perturbed grasps, so speed is never bought with wrong physics;
* early abort (``early_abort``): M strongly perturbed can grasps, each tested with the release
  criterion, the settle criterion with full-length runs, with early abort, and with early abort
  plus ``min_rate=1`` (the grasp filter's default); seconds and simulated steps per candidate,
  split into candidates that fail and that pass, and whether the verdicts agree;
* the settle (``settle``): constructed grasps of the can, a 5 x 4 x 8 cm box and the mug (three
  sides): settle displacement after 0.5 and 1 s, both criteria's rates and displacements.
  ``--only-abort`` runs these two parts alone.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

# This file is bench/sim.py: keep its folder off the path so ``import sim`` finds the package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from gshoi.versions import with_versions  # noqa: E402


def _steps_per_s(scene, state, steps: int) -> float:
    import mujoco

    from sim.scene import apply_frame

    data = mujoco.MjData(scene.model)
    apply_frame(scene, data, state)
    t = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(scene.model, data)
    return steps / (time.perf_counter() - t)


def _early_abort(hand, mesh, cfg, pose, trans, n: int, seed: int) -> dict:
    """Seconds and steps per candidate of the four ways of running the six-direction test."""
    import torch

    from sim.scene import build_scene, frame_states
    from sim.stability import six_direction_test

    g = torch.Generator().manual_seed(seed + 1)
    euler = hand.pose_to_euler(pose[None]).repeat(n, 1, 1)
    euler[:, :, 2] += 0.15 * torch.randn(n, 15, generator=g)  # ±9° of flexion
    poses = hand.euler_to_pose(euler, pose[0].expand(n, 3))
    transes = trans.expand(n, 3).clone() + 0.006 * torch.randn(n, 3, generator=g)  # ±6 mm of wrist
    scene = build_scene(hand, mesh, config=cfg)
    states = frame_states(hand, poses, transes)
    modes = {
        "release": {"criterion": "release"},
        "settle_full": {"criterion": "settle", "early_abort": False},
        "settle_abort": {"criterion": "settle"},
        "settle_abort_min_rate_1": {"criterion": "settle", "min_rate": 1.0},
    }
    runs: dict[str, list] = {m: [] for m in modes}
    for st in states:
        for m, kw in modes.items():
            t = time.perf_counter()
            r = six_direction_test(scene, st, **kw)
            dt = time.perf_counter() - t
            ok = r["settle"] is None or r["settle"]["ok"]
            runs[m].append((dt, r["steps"], r["success_6dir"] == 1.0, r["success_6dir"], ok))
    passed = [r[2] for r in runs["settle_full"]]
    settled = [r[4] for r in runs["settle_full"]]
    out: dict = {"candidates": n}
    groups = {
        "failing_at_settle": [i for i in range(n) if not settled[i]],
        "failing_in_directions": [i for i in range(n) if settled[i] and not passed[i]],
        "passing": [i for i in range(n) if passed[i]],
    }
    for group, idx in groups.items():
        row: dict = {"count": len(idx)}
        if idx:
            for m in modes:
                row[m] = {
                    "s_per_candidate": round(float(np.mean([runs[m][i][0] for i in idx])), 4),
                    "steps_per_candidate": round(float(np.mean([runs[m][i][1] for i in idx])), 1),
                }
            full = row["settle_full"]["s_per_candidate"]
            for m in ("settle_abort", "settle_abort_min_rate_1"):
                row[f"speedup_{m}"] = round(full / row[m]["s_per_candidate"], 2)
        out[group] = row
    pairs = zip(runs["settle_abort"], runs["settle_full"], strict=True)
    pairs_min = zip(runs["settle_abort_min_rate_1"], runs["settle_full"], strict=True)
    out["verdicts_agree"] = {
        "abort_vs_full_rate": all(a[3] == b[3] for a, b in pairs),
        "min_rate_vs_full_6_of_6": all(a[2] == b[2] for a, b in pairs_min),
    }
    out["release_6_of_6"] = int(sum(r[2] for r in runs["release"]))
    return out


def _settle_table(hand, cfg) -> dict:
    """Constructed grasps (can, a 5 x 4 x 8 cm box, the mug from three sides), per squeeze
    mode (``hand.squeeze``): the settle displacement after 0.5 and 1 s, the rates of both
    criteria, the displacement range over the directions."""
    import copy

    import mujoco
    import trimesh

    from gshoi.data.shapes import make_shape
    from sim.constructed_grasp import side_grasp
    from sim.scene import build_scene, frame_states
    from sim.squeeze import SQUEEZE_MODES
    from sim.stability import settle, six_direction_test

    box = trimesh.creation.box(extents=(0.05, 0.04, 0.08))
    box.apply_translation([0.0, 0.0, 0.04])
    cases = [("can", make_shape("cylinder"), "+x"), ("box_5x4x8cm", box, "+x")]
    mug = make_shape("mug")
    cases += [(f"mug{a}", mug, a) for a in ("-x", "-y", "+y")]
    out: dict = {}
    scenes: dict[int, object] = {}
    for name, mesh, approach in cases:
        base = scenes.setdefault(id(mesh), build_scene(hand, mesh, config=cfg))
        pose, trans = side_grasp(hand, mesh, approach=approach)
        state = frame_states(hand, pose[None], trans[None])[0]
        for mode in SQUEEZE_MODES:
            scene = copy.copy(base)
            scene.config = copy.deepcopy(base.config)
            scene.config.hand.squeeze = mode
            row: dict = {}
            for T in (0.5, 1.0):
                r = settle(scene, state, mujoco.MjData(scene.model), seconds=T)
                row[f"settle_disp_mm_{T:g}s"] = round(r["settle_disp_mm"], 2)
            for crit in ("release", "settle"):
                r = six_direction_test(scene, state, criterion=crit, early_abort=False)
                d = [v["disp_mm"] for v in r["directions"].values()]
                row[crit] = {
                    "success_6dir": round(r["success_6dir"], 3),
                    "disp_mm": [round(min(d), 2), round(max(d), 2)],
                }
            out.setdefault(name, {})[mode] = row
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--grasps", type=int, default=8)
    ap.add_argument("--duration", type=float, default=1.0, help="seconds per gravity direction")
    ap.add_argument("--coacd", choices=("default", "quick"), default="default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--abort-candidates", type=int, default=12, help="perturbed grasps for early abort")
    ap.add_argument("--only-abort", action="store_true", help="run only the early-abort comparison")
    args = ap.parse_args()

    import torch  # not at module level: spawned workers re-import this file

    torch.set_num_threads(1)

    from gshoi.data.shapes import BASIC_SHAPES, make_shape
    from gshoi.hand import OpenHand
    from sim.config import load_config
    from sim.constructed_grasp import side_grasp
    from sim.objects import load_object
    from sim.scene import build_scene, frame_states
    from sim.stability import evaluate_frames

    quick = {
        "resolution": 300,
        "mcts_iterations": 30,
        "mcts_nodes": 10,
        "preprocess_resolution": 30,
        "max_convex_hull": 12,
    }
    out: dict = {"machine": platform.machine(), "torch_threads": 1}
    with tempfile.TemporaryDirectory() as tmp:
        over = {"object": {"cache_dir": tmp}, "stability": {"duration_s": args.duration}}
        if args.coacd == "quick":
            over["object"]["coacd"] = quick
        cfg = load_config(overrides=over)

        if args.only_abort:
            hand, mesh = OpenHand(), make_shape("cylinder")
            pose, trans = side_grasp(hand, mesh)
            out["early_abort"] = _early_abort(hand, mesh, cfg, pose, trans, args.abort_candidates, args.seed)
            out["settle"] = _settle_table(hand, cfg)
            print(json.dumps(with_versions(out), indent=1))
            return

        coacd = {}
        for name in BASIC_SHAPES:
            t = time.perf_counter()
            obj = load_object(f"shape:{name}", cfg.object)
            coacd[name] = {
                "seconds": round(time.perf_counter() - t, 3),
                "pieces": len(obj.hulls),
                "method": "hull" if obj.convex else "coacd",
            }
        out["coacd_settings"] = args.coacd
        out["decomposition_s_per_object"] = coacd

        hand = OpenHand()
        mesh = make_shape("cylinder")
        t = time.perf_counter()
        pose, trans = side_grasp(hand, mesh)
        out["grasp_construction_s"] = round(time.perf_counter() - t, 2)
        g = torch.Generator().manual_seed(args.seed)
        n = args.grasps
        euler = hand.pose_to_euler(pose[None]).repeat(n, 1, 1)
        euler[1:, :, 2] += 0.03 * torch.randn(n - 1, 15, generator=g)  # ±2° of flexion
        poses = hand.euler_to_pose(euler, pose[0].expand(n, 3))
        transes = trans.expand(n, 3).clone()
        transes[1:] += 0.002 * torch.randn(n - 1, 3, generator=g)  # ±2 mm of wrist
        scene = build_scene(hand, mesh, config=cfg)
        states = frame_states(hand, poses, transes)

        timing = {}
        results = None
        for w in sorted({1, args.workers}):
            t = time.perf_counter()
            results = evaluate_frames(scene, states, workers=w, progress=False)
            dt = time.perf_counter() - t
            timing[f"workers_{w}"] = {"seconds": round(dt, 2), "grasps_per_s": round(n / dt, 3)}
        out["six_direction_test"] = {
            "grasps": n,
            "simulated_s_per_grasp": 6 * args.duration,
            **timing,
            "held_all_six": sum(r["success_6dir"] == 1.0 for r in results),
            "mean_success_6dir": round(float(np.mean([r["success_6dir"] for r in results])), 3),
            "mean_sim_disp_mm": round(float(np.mean([r["sim_disp_mm"] for r in results])), 2),
        }

        steps = max(200, round(args.duration / cfg.physics.timestep))
        mug_mesh = make_shape("mug")
        mug = build_scene(hand, mug_mesh, config=cfg)
        mp, mt = side_grasp(hand, mug_mesh, approach="-x")  # the body, away from the handle
        out["steps_per_s"] = {
            "held_can": round(_steps_per_s(scene, states[0], steps)),
            "held_mug": round(_steps_per_s(mug, frame_states(hand, mp[None], mt[None])[0], steps)),
            "mug_pieces": len(mug.object_geoms),
            "timestep_s": cfg.physics.timestep,
            "dofs": int(scene.model.nv),
            "hand_geoms": len(scene.hand_geoms),
        }
        out["early_abort"] = _early_abort(hand, mesh, cfg, pose, trans, args.abort_candidates, args.seed)
        out["settle"] = _settle_table(hand, cfg)
    print(json.dumps(with_versions(out), indent=1))


if __name__ == "__main__":
    main()
