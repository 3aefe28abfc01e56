"""The torch backend of the fast depth renderer on CUDA: agreement with numba and timing; ONE JSON object.

Prepared for a machine with a GPU (the torch backend has only run on CPUs so far). On the
20k-surfel test mug of bench/splat.py with its J2GS-like cameras (8×8, 16×16, 32×32), and with
the default early stop and with depth_tol=0, it renders with numba (CPU, float64) and with
torch on CUDA in float64 and float32, and reports the largest differences (alpha everywhere;
expected and median depth where alpha > 0.5) and the CUDA time (best of --repeat, after a
warm-up, synchronised). Exit status 1 if float64 CUDA disagrees with numba beyond the CPU
tests' tolerances (alpha 1e-4, depth 0.1 mm). Without CUDA it prints {"skipped": ...} and
exits 0.

    .venv/bin/python bench/splat_cuda.py [--cameras 5250] [--sizes 8,16,32] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.append(str(Path(__file__).resolve().parent))  # bench/splat.py (last: bench/sim.py ≠ sim/)

from gshoi.versions import with_versions

ALPHA_TOL, DEPTH_TOL_M = 1e-4, 1e-4


def _diff(a, b) -> dict:
    """Largest differences of two DepthOutputs (b is the numba one, on the CPU)."""
    a = {k: getattr(a, k).detach().double().cpu() for k in ("depth_expected", "depth_median", "alpha")}
    b = {k: getattr(b, k).detach().double().cpu() for k in ("depth_expected", "depth_median", "alpha")}
    m = b["alpha"] > 0.5
    d = {"alpha_max_abs": float((a["alpha"] - b["alpha"]).abs().max())}
    for k in ("depth_expected", "depth_median"):
        d[f"{k}_max_abs_mm_where_alpha_gt_0.5"] = (
            float((a[k] - b[k])[m].abs().max() * 1e3) if m.any() else 0.0
        )
    return d


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cameras", type=int, default=5250)
    ap.add_argument("--sizes", default="8,16,32")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--device", default="cuda", help="cpu: run the same checks on the CPU (to test this script)"
    )
    args = ap.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        print(json.dumps({"bench": "splat_cuda", "skipped": "torch.cuda.is_available() is False"}))
        return 0
    from splat import _mesh, make_cameras, make_object

    from gshoi.render.fast_depth import render_depth

    dev = torch.device(args.device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    mesh, name = _mesh(args.seed)
    obj = make_object(mesh, 20000, inside_frac=0.1, seed=args.seed)
    keys = ("means", "quats", "scales", "opacities")
    result: dict = {
        "bench": "splat_cuda",
        "device": torch.cuda.get_device_name(0) if dev.type == "cuda" else "cpu",
        "object": f"{name}, 20000 surfels",
        "cameras": args.cameras,
        "runs": {},
    }
    ok = True
    for size in (int(s) for s in args.sizes.split(",")):
        cams = make_cameras(obj, args.cameras, size, seed=args.seed)
        for tol_name, kw in (("stopped", {}), ("unstopped", {"depth_tol": 0.0})):
            cpu64 = [obj[k].double() for k in keys]
            want = render_depth(*cpu64, cams.to(dtype=torch.float64), backend="numba", **kw)
            row = {}
            for dt in (torch.float64, torch.float32):
                g = [obj[k].to(dev, dt) for k in keys]
                cg = cams.to(device=dev, dtype=dt)
                got = render_depth(*g, cg, backend="torch", **kw)  # warm-up (and the result)
                sync()
                best = float("inf")
                for _ in range(args.repeat):
                    t = time.perf_counter()
                    render_depth(*g, cg, backend="torch", **kw)
                    sync()
                    best = min(best, time.perf_counter() - t)
                d = _diff(got, want)
                row[str(dt).replace("torch.", "")] = {"s": best, "vs_numba": d}
                if dt == torch.float64:
                    bad = d["alpha_max_abs"] > ALPHA_TOL or any(
                        d[f"{k}_max_abs_mm_where_alpha_gt_0.5"] > DEPTH_TOL_M * 1e3
                        for k in ("depth_expected", "depth_median")
                    )
                    row["float64_agrees"] = not bad
                    ok &= not bad
            t = time.perf_counter()
            render_depth(*cpu64, cams.to(dtype=torch.float64), backend="numba", **kw)
            row["numba_cpu_s"] = time.perf_counter() - t
            result["runs"][f"{size}x{size}_{tol_name}"] = row
    result["float64_agrees_everywhere"] = ok
    print(json.dumps(with_versions(result), indent=1, default=float))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
