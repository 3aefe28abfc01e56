"""Dependency-light offline triangle-mesh renderer for PNG previews (numpy + Pillow only).

Why: previews of hands (and hand+object scenes) must be producible on any CPU box, in
tests and CI, without OpenGL or a display. This is a z-buffer rasteriser with flat Lambert
shading, vectorised over chunks of (triangle, pixel) candidates.

Camera convention (OpenCV, as :func:`gshoi.geometry.look_at`): camera +z forward, +x right,
+y down in the image. Pixel ``(row j, column i)`` has its centre at ``(i + 0.5, j + 0.5)``.
``fov_deg`` is the vertical field of view; pixels are square.

Canonical hand frame used by :func:`standard_views`: fingers along +x, palm facing +y,
thumb towards +z, wrist at the origin.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw

from gshoi.io import atomic_path

__all__ = [
    "SKIN",
    "camera",
    "grid",
    "orbit_views",
    "rasterize",
    "render_mesh",
    "save_png",
    "standard_views",
]

log = logging.getLogger(__name__)

SKIN = (0.88, 0.72, 0.62)
NEAR = 1e-3
_CHUNK = 1 << 19  # (triangle, pixel) candidates evaluated per vectorised batch
_BARY_EPS = 1e-9  # tolerance on barycentrics, so shared edges leave no cracks

View = tuple[np.ndarray, np.ndarray, np.ndarray]  # (eye, target, up)


def _np(x: Any, dtype: Any = np.float64) -> np.ndarray:
    """Convert numpy arrays, sequences or torch tensors (any device) to numpy."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def camera(
    eye: Any,
    target: Any,
    up: Any = (0, 0, 1),
    fov_deg: float = 35.0,
    width: int = 512,
    height: int = 512,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-to-camera rotation R [3,3], translation t [3] and intrinsics K [3,3].

    ``x_cam = R @ x_world + t``; ``(u, v) = K[:2] @ (x_cam / z)``. Falls back to another up
    axis when ``up`` is parallel to the viewing direction.
    """
    eye, target, up = _np(eye), _np(target), _np(up)
    fwd = _unit(target - eye)
    if np.linalg.norm(np.cross(fwd, up)) < 1e-6 * max(np.linalg.norm(up), 1e-12):
        up = np.eye(3)[int(np.argmin(np.abs(fwd)))]
    right = _unit(np.cross(fwd, up))
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    f = 0.5 * height / math.tan(math.radians(fov_deg) / 2)
    K = np.array([[f, 0.0, 0.5 * width], [0.0, f, 0.5 * height], [0.0, 0.0, 1.0]])
    return R, -R @ eye, K


def rasterize(
    verts_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer camera-frame triangles. Returns face id [H,W] (-1: none) and depth [H,W] (inf).

    Triangles with any vertex at ``z <= NEAR`` are skipped (no clipping). Depth is
    perspective-correct: 1/z is interpolated linearly in screen space.
    """
    F = len(faces)
    fid = np.full(height * width, -1, dtype=np.int64)
    invz_buf = np.zeros(height * width)
    if F == 0:
        return fid.reshape(height, width), np.full((height, width), np.inf)
    tri = verts_cam[faces]  # [F,3,3]
    z = tri[..., 2]
    keep = np.all(z > NEAR, axis=1)
    zs = np.where(keep[:, None], z, 1.0)
    u = K[0, 0] * tri[..., 0] / zs + K[0, 2]
    v = K[1, 1] * tri[..., 1] / zs + K[1, 2]
    area2 = (u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0]) - (u[:, 2] - u[:, 0]) * (v[:, 1] - v[:, 0])
    x0 = np.maximum(np.ceil(u.min(1) - 0.5), 0)
    x1 = np.minimum(np.floor(u.max(1) - 0.5), width - 1)
    y0 = np.maximum(np.ceil(v.min(1) - 0.5), 0)
    y1 = np.minimum(np.floor(v.max(1) - 0.5), height - 1)
    keep &= (np.abs(area2) > 1e-12) & (x1 >= x0) & (y1 >= y0)
    idx = np.flatnonzero(keep)
    if len(idx) == 0:
        return fid.reshape(height, width), np.full((height, width), np.inf)
    u, v, zs, area2 = u[idx], v[idx], zs[idx], area2[idx]
    x0, y0 = x0[idx].astype(np.int64), y0[idx].astype(np.int64)
    w = x1[idx].astype(np.int64) - x0 + 1
    n = w * (y1[idx].astype(np.int64) - y0 + 1)
    # Edge functions as planes in (px, py): b_k = A px + B py + C for the edge opposite k.
    a, b = [1, 2, 0], [2, 0, 1]
    A = -(v[:, b] - v[:, a]) / area2[:, None]
    B = (u[:, b] - u[:, a]) / area2[:, None]
    C = ((v[:, b] - v[:, a]) * u[:, a] - (u[:, b] - u[:, a]) * v[:, a]) / area2[:, None]
    planes = np.stack([A, B, C], axis=-1)  # [T,3,3]
    planes = np.concatenate([planes, (planes / zs[:, :, None]).sum(1, keepdims=True)], axis=1)

    csum = np.cumsum(n)
    start = 0
    while start < len(n):
        base = csum[start - 1] if start else 0
        stop = max(int(np.searchsorted(csum, base + _CHUNK, side="right")), start + 1)
        nn = n[start:stop]
        t = np.repeat(np.arange(start, stop), nn)
        k = np.arange(int(nn.sum())) - np.repeat(csum[start:stop] - nn - base, nn)
        px = x0[t] + k % w[t]
        py = y0[t] + k // w[t]
        p = planes[t]  # [N,4,3]
        vals = p[..., 0] * (px + 0.5)[:, None] + p[..., 1] * (py + 0.5)[:, None] + p[..., 2]
        inside = np.all(vals[:, :3] >= -_BARY_EPS, axis=1)
        pix = (py * width + px)[inside]
        invz = vals[inside, 3]
        np.maximum.at(invz_buf, pix, invz)
        win = invz >= invz_buf[pix]
        fid[pix[win]] = idx[t[inside][win]]
        start = stop
    depth = np.where(invz_buf > 0, 1.0 / np.maximum(invz_buf, 1e-300), np.inf)
    return fid.reshape(height, width), depth.reshape(height, width)


def _face_rgb(nf: int, nv: int, faces: np.ndarray, colors: Any, face_colors: Any) -> np.ndarray:
    if face_colors is not None:
        return np.broadcast_to(_np(face_colors), (nf, 3))
    if colors is not None:
        c = _np(colors)
        return c[faces].mean(1) if c.ndim == 2 and len(c) == nv else np.broadcast_to(c, (nf, 3))
    return np.broadcast_to(np.asarray(SKIN), (nf, 3))


def render_mesh(
    vertices: Any,
    faces: Any,
    *,
    eye: Any,
    target: Any,
    up: Any = (0, 0, 1),
    fov_deg: float = 35.0,
    width: int = 512,
    height: int = 512,
    colors: Any = None,
    face_colors: Any = None,
    background: Sequence[float] = (1.0, 1.0, 1.0),
    light_dir: Any = None,
    ambient: float = 0.35,
    extra_meshes: Sequence[tuple[Any, Any, Any]] = (),
    outline: bool = True,
) -> np.ndarray:
    """Render triangle meshes to an [H, W, 3] uint8 image with flat two-sided Lambert shading.

    ``colors`` is per-vertex [V,3] (averaged per face), ``face_colors`` per-face [F,3], both
    in 0..1; default skin tone. ``extra_meshes`` holds ``(vertices, faces, rgb)`` with rgb a
    3-vector or [F,3], sharing the z-buffer. ``light_dir`` (world frame; sign is irrelevant,
    shading is two-sided) defaults to a headlight slightly above the camera. ``outline``
    darkens pixels at depth discontinuities and silhouettes.
    """
    vs, fs, cs, off = [], [], [], 0
    meshes = [(vertices, faces, None), *extra_meshes]
    for i, (mv, mf, rgb) in enumerate(meshes):
        mv, mf = _np(mv).reshape(-1, 3), _np(mf, np.int64).reshape(-1, 3)
        c = _face_rgb(len(mf), len(mv), mf, colors, face_colors) if i == 0 else None
        vs.append(mv)
        fs.append(mf + off)
        cs.append(c if c is not None else np.broadcast_to(_np(rgb), (len(mf), 3)))
        off += len(mv)
    V, Fc, rgb = np.concatenate(vs), np.concatenate(fs), np.concatenate(cs)

    R, t, K = camera(eye, target, up, fov_deg, width, height)
    fid, depth = rasterize(V @ R.T + t, Fc, K, width, height)

    tri = V[Fc]
    normals = _unit(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    light = _unit(-R[2] - 0.35 * R[1] if light_dir is None else _np(light_dir))
    shade = ambient + (1.0 - ambient) * np.abs(normals @ light)
    face_col = np.clip(rgb * shade[:, None], 0.0, 1.0)

    img = np.empty((height, width, 3))
    img[:] = np.asarray(background, dtype=np.float64)
    hit = fid >= 0
    img[hit] = face_col[fid[hit]]
    if outline and hit.any():
        # 1/z is affine on planes, so its Laplacian flags creases, depth jumps and silhouettes
        # (on the nearer side only, where it is positive).
        iz = np.pad(np.where(hit, 1.0 / np.where(hit, depth, 1.0), 0.0), 1)
        lap = 4 * iz[1:-1, 1:-1] - iz[:-2, 1:-1] - iz[2:, 1:-1] - iz[1:-1, :-2] - iz[1:-1, 2:]
        edge = hit & (lap > 0.02 * iz[1:-1, 1:-1])
        img[edge] *= 0.3
    log.debug("rendered %d faces, %d covered pixels", len(Fc), int(hit.sum()))
    return np.round(img * 255).astype(np.uint8)


def standard_views(center: Any, distance: float) -> dict[str, View]:
    """Named (eye, target, up) views of a hand in its canonical frame, fingers up in the image.

    palm: from +y; back: from -y; side: from the thumb side (+z); pinky_side: from -z;
    three_quarter: from palm, thumb and slightly fingertip side.
    """
    c = _np(center)
    dirs = {
        "palm": (0.0, 1.0, 0.0),
        "back": (0.0, -1.0, 0.0),
        "side": (0.0, 0.0, 1.0),
        "pinky_side": (0.0, 0.0, -1.0),
        "three_quarter": (0.25, 1.0, 0.8),
    }
    up = np.array([1.0, 0.0, 0.0])
    return {k: (c + distance * _unit(np.array(d)), c.copy(), up.copy()) for k, d in dirs.items()}


def orbit_views(center: Any, radius: float, n: int = 8, elevation_deg: float = 15.0) -> list[View]:
    """``n`` views orbiting the hand's finger axis (+x, kept up in the image), starting at palm.

    ``elevation_deg`` tilts the eyes towards the fingertips.
    """
    c = _np(center)
    el = math.radians(elevation_deg)
    views = []
    for a in np.linspace(0.0, 2 * math.pi, n, endpoint=False):
        d = np.array([math.sin(el), math.cos(el) * math.cos(a), math.cos(el) * math.sin(a)])
        views.append((c + radius * d, c.copy(), np.array([1.0, 0.0, 0.0])))
    return views


def save_png(image: np.ndarray, path: str | Path) -> Path:
    """Write an [H,W,3] (or [H,W]) uint8 image (floats in 0..1 are scaled) as PNG."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.round(np.clip(img, 0.0, 1.0) * 255).astype(np.uint8)
    path = Path(path)
    with atomic_path(path) as tmp:
        Image.fromarray(img).save(tmp)
    log.info("wrote %s", path)
    return path


def grid(images: Sequence[np.ndarray], cols: int, captions: Sequence[str] | None = None) -> np.ndarray:
    """Tile equally sized [H,W,3] uint8 images row-major into one image, white-filled.

    Optional ``captions`` are drawn top-left of each tile with PIL's default font.
    """
    if not images:
        raise ValueError("grid needs at least one image")
    h, w = images[0].shape[:2]
    if any(im.shape[:2] != (h, w) for im in images):
        raise ValueError("grid images must all have the same size")
    cols = max(1, min(cols, len(images)))
    rows = -(-len(images) // cols)
    out = np.full((rows * h, cols * w, 3), 255, dtype=np.uint8)
    for i, im in enumerate(images):
        r, c = divmod(i, cols)
        out[r * h : (r + 1) * h, c * w : (c + 1) * w] = np.asarray(im, dtype=np.uint8)[..., :3]
    if captions:
        canvas = Image.fromarray(out)
        draw = ImageDraw.Draw(canvas)
        for i, text in enumerate(captions[: len(images)]):
            r, c = divmod(i, cols)
            xy = (c * w + 4, r * h + 2)
            draw.rectangle(draw.textbbox(xy, text), fill=(255, 255, 255))
            draw.text(xy, text, fill=(0, 0, 0))
        out = np.asarray(canvas).copy()
    return out
