"""Fast batched depth splatting of 2D Gaussian surfels into thousands of tiny cameras.

Why: J2GS renders 10 frames × 25 anchors × 21 joints = 5,250 small depth maps per window
(cameras at hand joints, a few degrees of field of view, near ≈ 1 mm), and GDP renders bone
cameras with far = bone length. This module does that on CPU cores (numba backend) and in
one batched pass on CUDA (torch backend). It returns depth and alpha only and is not
differentiable; :func:`gshoi.render.reference.rasterize` is the slow, differentiable reference.

Semantics (identical to the reference rasteriser, so the two can be compared):

* Pixel (row j, col i) has its centre at (i + 0.5, j + 0.5); its ray is d = K⁻¹(i+½, j+½, 1)
  in camera space (OpenCV axes, camera z = 1 along d).
* Per surfel: intersect the ray with the surfel plane, (u, v) = offsets of the hit along
  t_u, t_v in units of the scales, ρ3d = u² + v²; ρ2d = 2·|pixel − projected centre|² (px);
  ρ = min(ρ3d, ρ2d); z = hit z if ρ3d ≤ ρ2d else centre z. Rays with |n·d| < 1e-8·|d| use ρ2d.
* α = min(0.99, o·exp(−ρ/2)); skip α < 1/255, z outside [near, far], centres with z ≤ near.
* Front to back by centre z (ties by index); w = α·T; stop once T < 1e-4 (that surfel counts).
* depth_expected = Σwz / Σw (0 if nothing); depth_median = z where T first drops below 0.5
  (0 if never); alpha = 1 − T_final.

Early stop (``depth_tol`` = ε, default :data:`gshoi.render.culling.DEPTH_TOL` = 0.05 mm).
The expected depth is normalised by the accumulated alpha, D = Σwz / Σw with Σw = 1 − T.
If the surfels still to come add weight w' ≤ T at depths z', D moves to
(Σwz + w'z̄')/(Σw + w'), i.e. by w'(z̄' − D)/(Σw + w') ≤ T·max|z' − D| (the factor
w'/(Σw + w') grows with w' and equals T at w' = T, since Σw + T = 1). Every later z' lies in
[zlo, zhi]: zlo = max(near, z_k − r_max) for the next surfel k (centres come in order and a
hit lies within r_max, the largest 3D footprint radius, of its centre), zhi = min(far, far
side of the centres' bounding sphere + r_max). So a pixel stops before surfel k once
T < 1e-4, or T < ½ and T·max(zhi − D, D − zlo) < ε: from there on no surfel could move D by
more than ε (so where alpha > 0.5 the expected depth is within ε of the render without this
rule). T < ½ keeps the median depth exact. alpha is then 1 − T at the stop, up to
T_stop ≤ ε / (zhi − D) below the unstopped alpha. ``depth_tol=0`` gives the T < 1e-4 rule
alone, which is what the reference rasteriser does.

How the numba backend is fast (see :mod:`gshoi.render._depth_numba`): surfels are indexed once
per object (uniform grids per class of footprint radius, cached across calls with the same
values); each camera marches slabs of depth front to back, gathers only the surfels that can
reach one of its pixels (exact bounds, :mod:`gshoi.render.culling`), sorts them, composites
them over 8×8 pixel tiles with a vectorised loop, and stops once every pixel's transmittance
has stopped (rule above). One parallel launch covers all cameras. Geometry and culling are
float64; compositing runs in the inputs' precision (float32 inputs: float32, whose 8-wide
vectors make the pixel loop about twice as fast; its rounding, ~1e-8 m in depth, is far
inside the 0.1 mm budget, see ``tests/core/render/test_fast_depth.py``).
"""

from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gshoi.errors import GshoiError, ShapeError, require
from gshoi.render.culling import DEPTH_TOL

__all__ = ["DepthOutput", "joint_cameras", "render_depth"]

log = logging.getLogger(__name__)

_BACKENDS = ("auto", "numba", "torch")


@dataclass
class DepthOutput:
    """Depth-only render of C cameras."""

    depth_expected: Tensor  # [C, H, W] metres (camera z), 0 where nothing composited
    depth_median: Tensor  # [C, H, W] metres, 0 where transmittance never drops below 0.5
    alpha: Tensor  # [C, H, W] in [0, 1)


def _check_inputs(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, cameras: Any) -> None:
    n = means.shape[0] if means.ndim == 2 else -1
    for name, t, shape in (
        ("means", means, (n, 3)),
        ("quats", quats, (n, 4)),
        ("scales", scales, (n, 2)),
        ("opacities", opacities, (n,)),
    ):
        if n < 0 or tuple(t.shape) != shape:
            raise ShapeError(
                f"render_depth: {name} must have shape {shape if n >= 0 else '[N, 3]'} "
                f"(N = means.shape[0]), got {tuple(t.shape)}"
            )
    for name in ("viewmats", "Ks", "width", "height", "near", "far"):
        if not hasattr(cameras, name):
            raise GshoiError(
                f"render_depth: cameras has no field {name!r}; pass a gshoi.render.camera.Cameras"
            )
    C = cameras.viewmats.shape[0]
    W, H = int(cameras.width), int(cameras.height)
    if W <= 0 or H <= 0:
        raise ShapeError(f"render_depth: camera size must be positive, got width={W}, height={H}")
    if tuple(cameras.viewmats.shape) != (C, 4, 4) or tuple(cameras.Ks.shape) != (C, 3, 3):
        raise ShapeError(
            f"render_depth: cameras.viewmats must be [C, 4, 4] and Ks [C, 3, 3], got "
            f"{tuple(cameras.viewmats.shape)} and {tuple(cameras.Ks.shape)}"
        )
    if tuple(cameras.near.shape) != (C,) or tuple(cameras.far.shape) != (C,):
        raise ShapeError(
            f"render_depth: cameras.near and far must be [C] = [{C}], got "
            f"{tuple(cameras.near.shape)} and {tuple(cameras.far.shape)}"
        )
    if C == 0:
        return
    Ks = cameras.Ks
    if not bool(((Ks[:, 0, 0] > 0) & (Ks[:, 1, 1] > 0)).all()) or bool((Ks[:, 0, 1] != 0).any()):
        raise GshoiError("render_depth: cameras.Ks must be pinhole with fx, fy > 0 and no skew (K[0, 1] = 0)")
    near, far = cameras.near, cameras.far
    if not bool((near >= 0).all()) or not bool((far > near).all()):
        raise GshoiError("render_depth: every camera needs 0 <= near < far (cameras.near, cameras.far)")
    for name, t in (("means", means), ("scales", scales), ("opacities", opacities), ("quats", quats)):
        if t.numel() and not bool(torch.isfinite(t).all()):
            raise GshoiError(f"render_depth: {name} contains NaN or Inf values")
    if scales.numel() and not bool((scales > 0).all()):
        raise GshoiError("render_depth: scales must be positive (activated, metres)")
    if quats.numel() and not bool((quats.norm(dim=-1) > 0).all()):
        raise GshoiError("render_depth: quats must be non-zero (w, x, y, z)")


def _numba_threads() -> int:
    try:
        import numba

        return int(numba.get_num_threads())
    except Exception:  # pragma: no cover - numba missing is reported by require()
        return os.cpu_count() or 1


_GRID_CACHE: dict[str, Any] = {}
_GRID_LOCK = threading.Lock()


def _np64(t: Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().to("cpu", torch.float64).numpy())


def _grid_for(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor):
    """The spatial index of these surfels, reused while the same values come back (J2GS, GDP loops)."""
    from gshoi.render.culling import build_grid

    arrays = tuple(_np64(t) for t in (means, quats, scales, opacities))
    with _GRID_LOCK:
        hit = _GRID_CACHE.get("arrays")
        same = hit is not None and all(
            a.shape == b.shape and np.array_equal(a, b) for a, b in zip(hit, arrays, strict=True)
        )
        if same:
            return _GRID_CACHE["grid"]
    grid = build_grid(*arrays)
    with _GRID_LOCK:  # store copies: the arrays may share memory with the caller's tensors
        _GRID_CACHE["arrays"], _GRID_CACHE["grid"] = tuple(a.copy() for a in arrays), grid
    return grid


def _max_ray_norm(K: np.ndarray, W: int, H: int) -> float:
    """Largest |K⁻¹(x, y, 1)| over the image corners of all cameras (K: [C, 3, 3])."""
    if len(K) == 0:
        return 1.0
    xs = (np.array([0.0, W])[None, :] - K[:, 0, 2:3]) / K[:, 0, 0:1]
    ys = (np.array([0.0, H])[None, :] - K[:, 1, 2:3]) / K[:, 1, 1:2]
    return float(np.sqrt(1.0 + np.abs(xs).max() ** 2 + np.abs(ys).max() ** 2))


def _render_numba(
    means,
    quats,
    scales,
    opacities,
    cameras,
    *,
    cull: bool,
    dtype=np.float64,
    stage: int = 0,
    slab_limits=None,
    depth_tol: float = 0.0,
):
    """numba backend → ([depth, median, alpha] each [C, H, W] numpy of ``dtype``, stats [C, 7] int64).

    ``dtype`` is the compositing float type (float64; float32 compiles a second specialisation).
    ``stage``/``slab_limits`` stop early for profiling (bench/splat.py): 1 = gather only, 2 =
    gather and sort. Stats columns are described in ``_depth_numba._render_camera``.
    """
    require("numba", "numba")
    from gshoi.render import _depth_numba

    grid = _grid_for(means, quats, scales, opacities)
    V, K = _np64(cameras.viewmats), _np64(cameras.Ks)
    near, far = _np64(cameras.near), _np64(cameras.far)
    C, W, H = V.shape[0], int(cameras.width), int(cameras.height)
    out = [np.zeros((C, W * H), dtype=dtype) for _ in range(3)]
    stats = np.zeros((C, 7), dtype=np.int64)
    n_chunks = max(1, min(C, 16 * _numba_threads()))
    max_o = float(grid.data[:, 14].max()) if len(grid.data) else 1.0
    kc = _depth_numba.constants(dtype, _max_ray_norm(K, W, H), max_o, depth_tol)
    limits = (
        np.full(C, -1, dtype=np.int64) if slab_limits is None else np.asarray(slab_limits, dtype=np.int64)
    )
    if C:
        _depth_numba.render_all(
            grid.data, grid.centres, grid.orig, grid.cell_start, grid.cls_f, grid.cls_i,
            grid.r_typ, grid.r_max, grid.m_max, grid.sphere_c, grid.sphere_r,
            V, K, near, far, W, H, cull, n_chunks, kc, out[0], out[1], out[2], stats, stage, limits,
        )  # fmt: skip
    return [o.reshape(C, H, W) for o in out], stats


def render_depth(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4] (w, x, y, z)
    scales: Tensor,  # [N, 2] activated, metres
    opacities: Tensor,  # [N] activated
    cameras: Any,  # gshoi.render.camera.Cameras with C cameras
    *,
    backend: str = "auto",
    cull: bool = True,
    depth_tol: float = DEPTH_TOL,
) -> DepthOutput:
    """Splat surfels into every camera: expected depth, median depth and alpha, each [C, H, W].

    backend: "numba" (CPU, compiled, parallel over cameras; geometry and culling in float64,
    compositing in float32 for float32 inputs and float64 for float64 inputs), "torch"
    (batched tensor ops in the inputs' dtype; the CUDA path, and a second opinion on the CPU),
    or "auto" (torch for CUDA inputs, numba otherwise). ``cull=False`` disables spatial
    culling and per-surfel pixel footprints (every surfel in front of the near plane is tested
    at every pixel): slow, for checking that culling changes nothing. Outputs have the dtype
    and device of ``means``; no gradients flow (use the reference rasteriser for those).
    depth_tol: ε of the early stop (metres, module docstring); 0 keeps only T < 1e-4.
    The first numba call in a fresh environment compiles the kernel (~25 s; cached on disk).
    """
    if backend not in _BACKENDS:
        raise GshoiError(f"render_depth: backend must be one of {_BACKENDS}, got {backend!r}")
    if not depth_tol >= 0.0:
        raise GshoiError(f"render_depth: depth_tol must be ≥ 0 (metres), got {depth_tol}")
    _check_inputs(means, quats, scales, opacities, cameras)
    dev, dt = means.device, means.dtype
    if not dt.is_floating_point:
        dt = torch.float32
    if backend == "auto":
        backend = "torch" if dev.type == "cuda" else "numba"
    C, W, H = cameras.viewmats.shape[0], int(cameras.width), int(cameras.height)
    if backend == "numba":
        ct = np.float64 if dt == torch.float64 else np.float32  # composite in the inputs' precision
        (de, dm, al), _ = _render_numba(
            means, quats, scales, opacities, cameras, cull=cull, depth_tol=float(depth_tol), dtype=ct
        )
        conv = [torch.from_numpy(a).to(device=dev, dtype=dt) for a in (de, dm, al)]
        return DepthOutput(*conv)
    from gshoi.render._depth_torch import render_torch

    def cast(t: Tensor) -> Tensor:
        return t.detach().to(device=dev, dtype=dt)

    de, dm, al, _ = render_torch(
        cast(means), cast(quats), cast(scales), cast(opacities),
        cast(cameras.viewmats), cast(cameras.Ks), cast(cameras.near), cast(cameras.far),
        W, H, cull=cull, depth_tol=float(depth_tol),
    )  # fmt: skip
    assert de.shape == (C, H, W)
    return DepthOutput(de, dm, al)


def joint_cameras(
    eyes: Tensor,  # [C, 3]
    targets: Tensor,  # [C, 3]
    *,
    fov_deg: float,
    size: int,
    near: float | Tensor = 1e-3,
    far: float | Tensor = 10.0,
) -> Any:
    """Square size×size cameras at ``eyes`` looking at ``targets`` (paper Eq. 6), e.g. J2GS joint cameras.

    near/far: scalars or [C] tensors (GDP's bone cameras pass far = bone length).
    Returns a :class:`gshoi.render.camera.Cameras`.
    """
    try:
        from gshoi.render.camera import Cameras
    except ImportError as exc:  # pragma: no cover - depends on the camera module being installed
        raise GshoiError("joint_cameras needs gshoi.render.camera (the Cameras class)") from exc
    if eyes.ndim != 2 or eyes.shape[-1] != 3 or eyes.shape != targets.shape:
        raise ShapeError(f"joint_cameras: eyes and targets must both be [C, 3], got {tuple(eyes.shape)} "
                         f"and {tuple(targets.shape)}")  # fmt: skip
    if not (0.0 < fov_deg < 180.0) or size <= 0:
        raise GshoiError(f"joint_cameras: need 0 < fov_deg < 180 and size > 0, got {fov_deg}, {size}")
    return Cameras.look_at(eyes, targets, fov_deg=fov_deg, width=size, height=size, near=near, far=far)
