"""``gshoi demo``: denoise the bundled noisy grasp, render before/after, print and save metrics.

The bundled object and sequence (``gshoi/assets/demo/``) come from the benchmark's test
split (an object family the shipped model never saw); see :mod:`gshoi.assets.make_demo`.
Outputs in ``--out``: ``before_after.png`` (rows: noisy input, J2GS + diffusion, + GDP,
ground truth; columns: views), ``report.json`` and ``metrics.md``.
"""

from __future__ import annotations

import json
import logging
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.errors import MissingFileError
from gshoi.io import atomic_path, atomic_write
from gshoi.versions import installed_versions

log = logging.getLogger(__name__)

# The rows of the picture and the table; between the last two, "+ GDP + push" (the steps that ran).
ROWS = ("noisy input", "J2GS + diffusion", "ground truth")
COLUMNS = ("mpjpe_mm", "pd_mean_mm", "pd_all_mm", "pd_max_mm", "contact_iou", "contact_f1", "psnr", "ssim")


def demo_dir() -> Path:
    path = Path(str(resources.files("gshoi.assets") / "demo"))
    missing = [n for n in ("gaussians.ply", "mesh.obj", "gt.npz", "noisy.npz") if not (path / n).is_file()]
    if missing:
        raise MissingFileError(
            f"the demo files {missing} are missing from {path}: reinstall gshoi or make them with "
            "`python -m gshoi.assets.make_demo --data DATASET`"
        )
    return path


def _label(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    ImageDraw.Draw(im).text((4, 3), text, fill=(0, 0, 0))
    return np.asarray(im)


def contact_sheet(renders: dict[str, np.ndarray], path: Path) -> Path:
    """Grid PNG: one row per track (label in the first cell), one column per view."""
    from PIL import Image

    rows = []
    for name, views in renders.items():  # views [V, H, W, 3] in [0, 1]
        cells = [(np.clip(v, 0, 1) * 255).astype(np.uint8) for v in views]
        cells[0] = _label(cells[0], name)
        rows.append(np.concatenate(cells, 1))
    with atomic_path(path) as tmp:
        Image.fromarray(np.concatenate(rows, 0)).save(tmp)
    return path


def _fmt(col: str, v) -> str:
    if v is None:
        return "—"
    return f"{v:.3f}" if "contact" in col or col == "ssim" else f"{v:.2f}"


def markdown(metrics: dict[str, dict[str, float]]) -> str:
    lines = ["| track | " + " | ".join(COLUMNS) + " |", "|---|" + "---|" * len(COLUMNS)]
    for name, m in metrics.items():
        cells = [_fmt(c, m.get(c)) for c in COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_demo(
    out: str | Path, *, denoiser=None, size: int = 192, views: int = 3, seed: int = 0
) -> dict[str, Any]:
    """Run the demo and write its files to ``out``; returns the report."""
    import trimesh

    from gshoi.data.track import PoseTrack
    from gshoi.denoiser import Denoiser
    from gshoi.eval.dataset import hand_gaussians_for
    from gshoi.eval.image_metrics import render_views, sequence_cameras
    from gshoi.eval.metrics import MetricConfig, hand_points, prepare_reference, sequence_metrics
    from gshoi.gaussians.ply import read_ply

    t_start = time.perf_counter()
    src = demo_dir()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    info = json.loads((src / "info.json").read_text()) if (src / "info.json").is_file() else {}
    gaussians = read_ply(src / "gaussians.ply")
    mesh = trimesh.load(src / "mesh.obj", force="mesh", process=False)
    gt, noisy = PoseTrack.load(src / "gt.npz"), PoseTrack.load(src / "noisy.npz")
    den = denoiser or Denoiser()
    res = den(noisy, gaussians, seed=seed)
    steps = [n for n, on in (("GDP", den.config.gdp != "off"), ("push", den.config.push),
                             ("closing", den.config.close)) if on]  # fmt: skip
    tracks = {ROWS[0]: noisy, ROWS[1]: res.diffused}
    if steps:  # "+ GDP + push" by default
        tracks["+ " + " + ".join(steps)] = res.track
    tracks[ROWS[2]] = gt

    hg = hand_gaussians_for(gt.side)
    cfg = MetricConfig(views=views, size=size, render_frames=1)
    ref = prepare_reference(gt, mesh, gaussians, hg, cfg)
    metrics = {
        n: sequence_metrics(t, gt, mesh, gaussians, hg, config=cfg, reference=ref) for n, t in tracks.items()
    }
    last = [len(gt) - 1]
    cams = sequence_cameras(mesh, hand_points(gt.frames(slice(-1, None)), hg), cfg)
    renders = {n: render_views(t, last, gaussians, hg, cams, cfg)[0] for n, t in tracks.items()}
    png = contact_sheet(renders, out / "before_after.png")
    for name, t in tracks.items():
        t.save(out / f"{name.replace(' ', '_').replace('+', 'plus')}.npz")
    table = markdown(metrics)
    atomic_write(out / "metrics.md", table + "\n")
    report = {
        "demo": info,
        "denoiser": den.describe(),
        "timings_s": {**res.timings, "demo_total_s": time.perf_counter() - t_start},
        "gdp": res.gdp,
        "metrics": metrics,
        "files": {"png": str(png), "metrics": str(out / "metrics.md")},
        "versions": installed_versions(),
    }
    atomic_write(out / "report.json", json.dumps(report, indent=1, default=str))
    return report
