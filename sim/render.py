"""A picture of a simulation scene: MuJoCo's offscreen renderer when a GL backend works, else
the project's own numpy renderer drawing the same geoms (capsules, palm hull, object pieces).

MuJoCo picks its GL backend from ``MUJOCO_GL`` when it is imported, and a broken driver can
crash the process, so the GL attempt runs in a subprocess (EGL first, then OSMesa). Any
failure falls back to :func:`gshoi.render.preview.render_mesh`: a picture never fails for
lack of a display.
"""

from __future__ import annotations

import logging
import math
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from gshoi.errors import require

log = logging.getLogger(__name__)

GL_BACKENDS = ("egl", "osmesa")
HAND_RGB = (0.88, 0.72, 0.62)
OBJECT_RGB = (0.35, 0.55, 0.85)


def _view(model, data, scene) -> tuple[np.ndarray, float]:
    """Look-at point and distance that frame the hand and the object."""
    pts = [data.xipos[scene.object_body]]
    pts += [data.geom_xpos[g] for g in scene.hand_geoms]
    pts = np.asarray(pts)
    centre = 0.5 * (pts.min(0) + pts.max(0))
    radius = 0.5 * float(np.linalg.norm(pts.max(0) - pts.min(0))) + 0.05
    return centre, radius


def _eye(centre: np.ndarray, distance: float, azimuth: float, elevation: float) -> np.ndarray:
    az, el = math.radians(azimuth), math.radians(elevation)
    return centre - distance * np.array(
        [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
    )


def geom_meshes(scene, data) -> list[tuple[np.ndarray, np.ndarray, tuple[float, float, float]]]:
    """World-space triangle meshes (vertices, faces, rgb) of every hand and object geom."""
    mujoco = require("mujoco", "sim")
    import trimesh

    m = scene.model
    out = []
    obj = set(scene.object_geoms.tolist())
    for g in [*scene.hand_geoms.tolist(), *scene.object_geoms.tolist()]:
        R, t = data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g]
        gtype = m.geom_type[g]
        if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
            r, half = m.geom_size[g, 0], m.geom_size[g, 1]
            tm = trimesh.creation.capsule(height=2 * half, radius=r, count=[12, 12])
            v, f = np.asarray(tm.vertices), np.asarray(tm.faces)
        elif gtype == mujoco.mjtGeom.mjGEOM_MESH:
            mid = m.geom_dataid[g]
            va, vn = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            v = m.mesh_vert[va : va + vn].astype(np.float64)
            tm = trimesh.Trimesh(v, process=False).convex_hull  # MuJoCo collides the hull
            v, f = np.asarray(tm.vertices), np.asarray(tm.faces)
        else:
            continue
        out.append((v @ R.T + t, f, OBJECT_RGB if g in obj else HAND_RGB))
    return out


def render_fallback(
    scene, data, *, size: int = 400, azimuth: float = 150.0, elevation: float = -25.0
) -> np.ndarray:
    """[size, size, 3] uint8 picture of the geoms with the numpy renderer."""
    from gshoi.render.preview import render_mesh

    meshes = geom_meshes(scene, data)
    centre, radius = _view(scene.model, data, scene)
    fov = 35.0
    dist = 0.85 * radius / math.sin(math.radians(fov / 2))
    (v0, f0, c0), *rest = meshes
    return render_mesh(
        v0,
        f0,
        face_colors=np.broadcast_to(np.asarray(c0), (len(f0), 3)),
        eye=_eye(centre, dist, azimuth, elevation),
        target=centre,
        up=(0.0, 0.0, 1.0),
        fov_deg=fov,
        width=size,
        height=size,
        extra_meshes=rest,
    )


def _render_gl(payload_path: str, out_path: str) -> None:
    """Subprocess body: load the pickled model and state, render with MuJoCo, write a PNG."""
    import mujoco
    import numpy as np
    from PIL import Image

    with open(payload_path, "rb") as fh:
        p = pickle.load(fh)  # written by render_scene just before, in a private temp folder
    m = p["model"]
    d = mujoco.MjData(m)
    d.qpos[:] = p["qpos"]
    d.mocap_pos[:] = p["mocap_pos"]
    d.mocap_quat[:] = p["mocap_quat"]
    mujoco.mj_forward(m, d)
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, p["size"])
    m.vis.global_.offheight = max(m.vis.global_.offheight, p["size"])
    tiles = []
    with mujoco.Renderer(m, p["size"], p["size"]) as r:
        for azimuth, elevation in p["views"]:
            cam = mujoco.MjvCamera()
            cam.lookat[:] = p["lookat"]
            cam.distance = p["distance"]
            cam.azimuth = azimuth
            cam.elevation = elevation
            r.update_scene(d, camera=cam)
            tiles.append(r.render().copy())
    Image.fromarray(np.concatenate(tiles, axis=1)).save(out_path)


#: Default views (azimuth, elevation) in degrees: the back of the hand, the fingertips' side, from above.
DEFAULT_VIEWS = ((150.0, -25.0), (-30.0, -20.0), (200.0, -70.0))


def render_scene(
    scene,
    data,
    path: str | Path,
    *,
    size: int = 400,
    views: tuple[tuple[float, float], ...] = DEFAULT_VIEWS,
    backends: tuple[str, ...] = GL_BACKENDS,
    timeout: float = 60.0,
) -> tuple[Path, str]:
    """Write a PNG of the scene in ``data``, one ``size``² tile per (azimuth, elevation) view.

    Returns (path, backend used: 'egl', 'osmesa' or 'numpy').
    """
    from gshoi.render.preview import save_png

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    centre, radius = _view(scene.model, data, scene)
    payload = {
        "model": scene.model,
        "qpos": np.array(data.qpos),
        "mocap_pos": np.array(data.mocap_pos),
        "mocap_quat": np.array(data.mocap_quat),
        "size": size,
        "lookat": centre,
        "distance": 2.0 * radius,
        "views": [tuple(map(float, v)) for v in views],
    }
    with tempfile.TemporaryDirectory(prefix="gshoi-render-") as tmp:
        pfile = os.path.join(tmp, "scene.pkl")
        with open(pfile, "wb") as fh:
            pickle.dump(payload, fh)
        out = os.path.join(tmp, "out.png")
        code = f"from sim.render import _render_gl; _render_gl({pfile!r}, {out!r})"
        root = str(Path(__file__).resolve().parents[1])
        for backend in backends:
            env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
            env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
            try:
                proc = subprocess.run(
                    [sys.executable, "-c", code], env=env, capture_output=True, timeout=timeout, check=False
                )
            except (OSError, subprocess.TimeoutExpired) as exc:
                log.info("MuJoCo %s rendering failed: %s", backend, exc)
                continue
            if proc.returncode == 0 and os.path.exists(out):
                from gshoi.io import atomic_path

                with atomic_path(path) as dst:
                    shutil.copyfile(out, dst)
                return path, backend
            tail = proc.stderr.decode(errors="replace").strip().splitlines()[-1:] or ["?"]
            log.info("MuJoCo %s rendering unavailable: %s", backend, tail[0])
    tiles = [render_fallback(scene, data, size=size, azimuth=a, elevation=e) for a, e in views]
    save_png(np.concatenate(tiles, axis=1), path)
    return path, "numpy"


def render_track_frame(track, obj, frame: int, hand, cfg, path) -> tuple[Path, str]:
    """PNG of one frame of a pose track in its MuJoCo scene, at the frame's initial pose → (path, backend)."""
    import mujoco

    from sim.scene import apply_frame, build_scene, frame_states

    scene = build_scene(hand, obj, track.shape, cfg)
    state = frame_states(hand, track.pose.numpy()[[frame]], track.trans[[frame]], track.shape)[0]
    data = mujoco.MjData(scene.model)
    apply_frame(scene, data, state)
    return render_scene(scene, data, path)
