"""A contact sheet of a benchmark dataset: objects × sample grasps, GT beside noisy, one PNG.

Why: a person should see at a glance whether the grasps are plausible (fingers on the
surface, varied objects and grasp kinds) and what the noise does to them. Each cell is the
last frame of a track rendered with the offline mesh renderer
(:func:`gshoi.render.preview.render_mesh`): the object mesh in its vertex colours and the
posed hand skin (``OpenHand.forward(..., with_vertices=True)``), in the object's frame. GT
and noisy cells of one grasp share a camera, looking perpendicular to the object→hand
direction from 30° above. :func:`render_kind_sheets` draws one sheet per grasp kind;
:func:`render_sequence_video` animates one sequence in the world frame, the object moved by
the track's pose (format 2) and the hand with it (GIF or MP4, :func:`gshoi.video.write_video`).
"""

from __future__ import annotations

import logging
import math
import re
from pathlib import Path

import numpy as np
import torch

from gshoi.data.dataset import Dataset
from gshoi.errors import GshoiError

log = logging.getLogger(__name__)

__all__ = [
    "grasp_kinds",
    "pick_objects",
    "render_contact_sheet",
    "render_grasp",
    "render_kind_sheets",
    "render_sequence_video",
]

_HAND_RGB = {"gt": (0.88, 0.72, 0.62), "noisy": (0.95, 0.55, 0.5), "tracker": (0.6, 0.7, 0.95)}
_FOV = 35.0


def _spread(items: list, k: int) -> list:
    """``k`` evenly spaced items of a list (all of them when k ≥ its length)."""
    if k >= len(items):
        return list(items)
    return [items[i] for i in sorted(set(np.linspace(0, len(items) - 1, k).round().astype(int).tolist()))]


def _sequences(ds: Dataset, split: str | None, kind: str | None) -> list[str]:
    """Sequence ids of a split (all: None) and a grasp kind (all: None), sorted."""
    seqs = ds.sequences(split)
    return seqs if kind is None else [s for s in seqs if ds.manifest["sequences"][s].get("kind") == kind]


def grasp_kinds(ds: Dataset, split: str | None = None) -> list[str]:
    """The grasp kinds of a dataset's sequences (manifest ``kind``): the synthesiser's kinds in
    their order (:data:`gshoi.data.grasps.GRASP_KINDS`), then any others sorted."""
    from gshoi.data.grasps import GRASP_KINDS

    present = {str(ds.manifest["sequences"][s].get("kind") or "") for s in ds.sequences(split)} - {""}
    return [k for k in GRASP_KINDS if k in present] + sorted(present - set(GRASP_KINDS))


def pick_objects(ds: Dataset, n: int, split: str | None = None, kind: str | None = None) -> list[str]:
    """Up to ``n`` object ids with sequences (of ``kind``, if given), spread over the splits and families.

    Each split gets a share of the rows proportional to its families (at least one), the
    families within it evenly spaced; beyond one object per family, further instances
    follow round-robin.
    """
    with_seqs = {ds.object_of(s) for s in _sequences(ds, split, kind)}
    by_fam: dict[str, list[str]] = {}
    for oid in ds.objects(split):
        if oid in with_seqs:
            by_fam.setdefault(str(ds.manifest["objects"][oid].get("family", "?")), []).append(oid)
    if not by_fam or n < 1:
        return []
    fams = sorted(by_fam)
    if n > len(fams):
        depth = max(map(len, by_fam.values()))
        return [by_fam[f][k] for k in range(depth) for f in fams if k < len(by_fam[f])][:n]
    groups: dict[str, list[str]] = {}
    for f in fams:
        groups.setdefault(str(ds.manifest["objects"][by_fam[f][0]].get("split")), []).append(f)
    quota = {g: max(1, round(n * len(v) / len(fams))) for g, v in groups.items()}
    while sum(quota.values()) > n:
        quota[max(quota, key=lambda g: (quota[g], g))] -= 1
    while sum(quota.values()) < n:
        quota[max(groups, key=lambda g: (len(groups[g]) - quota[g], g))] += 1
    chosen = {f for g, v in groups.items() for f in _spread(v, quota[g])}
    return [by_fam[f][0] for f in fams if f in chosen]


def _view(obj_v: np.ndarray, hand_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eye, target) framing object and hand, looking across the object→hand direction."""
    pts = np.concatenate([obj_v, hand_v])
    centre = 0.5 * (pts.min(0) + pts.max(0))
    radius = float(np.linalg.norm(pts - centre, axis=1).max())
    d = hand_v.mean(0) - 0.5 * (obj_v.min(0) + obj_v.max(0))
    d[2] = 0.0
    d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-9 else np.array([1.0, 0.0, 0.0])
    side = np.cross([0.0, 0.0, 1.0], d)
    el = math.radians(30.0)
    direction = math.cos(el) * side + np.array([0.0, 0.0, math.sin(el)])
    dist = radius / math.sin(math.radians(_FOV) / 2) * 1.12
    return centre + dist * direction, centre


def _skin(hand, track) -> np.ndarray:
    """[V, 3] posed hand skin of a track's last frame."""
    last = track.frames("last")
    with torch.no_grad():
        out = hand.forward(last.pose, torch.from_numpy(last.trans), torch.from_numpy(last.shape),
                           with_vertices=True)  # fmt: skip
    return out.vertices[0].double().numpy()


def render_grasp(mesh, hand, track, *, size: int = 224, eye=None, target=None, hand_rgb=None) -> np.ndarray:
    """[size, size, 3] uint8: the last frame of ``track`` (PoseTrack) on ``mesh`` (trimesh)."""
    from gshoi.render.preview import render_mesh

    hv = _skin(hand, track)
    ov = np.asarray(mesh.vertices, dtype=np.float64)
    if eye is None or target is None:
        eye, target = _view(ov, hv)
    colors = None
    if getattr(mesh.visual, "kind", None) == "vertex":
        colors = np.asarray(mesh.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
    return render_mesh(
        ov, mesh.faces, eye=eye, target=target, fov_deg=_FOV, width=size, height=size, colors=colors,
        background=(0.93, 0.94, 0.96), extra_meshes=[(hv, hand.faces, hand_rgb or _HAND_RGB["gt"])],
    )  # fmt: skip


def render_contact_sheet(
    data_dir: str | Path,
    out: str | Path,
    *,
    objects: int = 8,
    per_object: int = 2,
    size: int = 224,
    split: str | None = None,
    tracks: tuple[str, ...] = ("gt", "noisy"),
    kind: str | None = None,
) -> dict:
    """Write the contact sheet PNG: a row per object, ``per_object`` grasps × ``tracks`` cells each.

    ``kind``: only sequences of this grasp kind. Returns {"path", "objects", "sequences",
    "shape"}. Missing tracks render as blank cells.
    """
    from gshoi.hand import OpenHand
    from gshoi.render.preview import grid, save_png

    if objects < 1 or per_object < 1 or size < 32:
        raise GshoiError(f"contact sheet needs objects ≥ 1, per-object ≥ 1, size ≥ 32 (got {objects}, "
                         f"{per_object}, {size})")  # fmt: skip
    ds = Dataset.open(data_dir)
    oids = pick_objects(ds, objects, split, kind)
    if not oids:
        where = "".join([f" in split {split!r}" if split else "", f" of kind {kind!r}" if kind else ""])
        raise GshoiError(f"{data_dir}: no objects with sequences{where}")
    hands = {side: OpenHand(side=side) for side in ("right", "left")}
    cells, captions, sids_used = [], [], []
    blank = np.full((size, size, 3), 255, np.uint8)
    for oid in oids:
        mesh = ds.object_mesh(oid)
        seqs = [s for s in _sequences(ds, split, kind) if ds.object_of(s) == oid]
        row = _spread(seqs, per_object)
        for k in range(per_object):
            if k >= len(row):
                cells += [blank] * len(tracks)
                captions += [""] * len(tracks)
                continue
            sid = row[k]
            sids_used.append(sid)
            entry = ds.manifest["sequences"][sid]
            gt = ds.load_track(sid, "gt")
            eye, target = _view(np.asarray(mesh.vertices, dtype=np.float64), _skin(hands[gt.side], gt))
            for name in tracks:
                label = f"{sid} [{entry.get('split', '?')}] {entry.get('kind', '')}"
                label = label if name == tracks[0] else ""
                if not ds.has_track(sid, name):
                    cells.append(blank)
                    captions.append(f"{name}: missing")
                    continue
                tr = gt if name == "gt" else ds.load_track(sid, name)
                cells.append(render_grasp(mesh, hands[tr.side], tr, size=size, eye=eye, target=target,
                                          hand_rgb=_HAND_RGB.get(name, (0.7, 0.7, 0.7))))  # fmt: skip
                mm = np.linalg.norm(tr.keypoints - gt.keypoints, axis=-1).mean() * 1e3
                err = "" if name == "gt" else f" {mm:.0f}mm"
                captions.append(f"{label} {name.upper() if name == 'gt' else name}{err}".strip())
    image = grid(cells, per_object * len(tracks), captions)
    path = save_png(image, out)
    log.info("contact sheet: %d objects × %d grasps → %s", len(oids), per_object, path)
    return {"path": str(path), "objects": oids, "sequences": sids_used, "shape": list(image.shape)}


def render_kind_sheets(data_dir: str | Path, out: str | Path, *, split: str | None = None, **kw) -> dict:
    """One contact sheet per grasp kind present (:func:`grasp_kinds`), ``<out stem>_<kind>.png``.

    ``kw`` go to :func:`render_contact_sheet`. Returns {kind: its result}.
    """
    ds = Dataset.open(data_dir)
    kinds = grasp_kinds(ds, split)
    if not kinds:
        raise GshoiError(
            f"{data_dir}: no sequence has a grasp kind (manifest 'kind'){f' in {split}' if split else ''}"
        )
    out = Path(out)
    results = {}
    for k in kinds:
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", k)
        results[k] = render_contact_sheet(
            data_dir, out.with_name(f"{out.stem}_{name}.png"), split=split, kind=k, **kw
        )
    return results


def render_sequence_video(
    data_dir: str | Path,
    sid: str,
    out: str | Path,
    *,
    track: str = "gt",
    size: int = 256,
    fps: float | None = None,
    progress: bool = True,
) -> dict:
    """Animate sequence ``sid``: a frame per track frame, GIF or MP4 (by ``out``'s suffix).

    The object is posed per frame in the world by the track's ``object_rot``/``object_trans``
    (format 2; a version-1 track's object stays put) and the hand skin, which the track holds
    in the object's frame, is mapped to the world by the same pose (:meth:`PoseTrack.to_world`).
    One camera for the whole clip frames everything the clip shows. ``fps``: the track's by
    default. Returns {"path", "frames", "fps", "static", "size"}.
    """
    from tqdm import tqdm

    from gshoi.data.track import PHASES
    from gshoi.hand import OpenHand
    from gshoi.render.preview import grid, render_mesh
    from gshoi.video import check_video_path, write_video

    out = check_video_path(out, flag="--out")
    if size < 32 or (out.suffix.lower() == ".mp4" and size % 2):
        raise GshoiError(f"--size {size}: a video needs at least 32 pixels (an even number for MP4)")
    ds = Dataset.open(data_dir)
    oid = ds.object_of(sid)
    tr = ds.load_track(sid, track)
    mesh = ds.object_mesh(oid)
    hand = OpenHand(side=tr.side)
    n = len(tr)
    with torch.no_grad():
        shape = torch.from_numpy(tr.shape)[None].expand(n, -1)
        skin = (
            hand.forward(tr.pose, torch.from_numpy(tr.trans), shape, with_vertices=True)
            .vertices.double()
            .numpy()
        )
    skin = tr.to_world(skin).astype(np.float64)  # [F, V, 3]
    ov = np.asarray(mesh.vertices, dtype=np.float64)
    corners = np.stack(np.meshgrid(*mesh.bounds.T, indexing="ij"), -1).reshape(-1, 3)
    swept = tr.to_world(np.broadcast_to(corners, (n, 8, 3))).reshape(-1, 3).astype(np.float64)
    eye, target = _view(swept, skin.reshape(-1, 3))
    colors = None
    if getattr(mesh.visual, "kind", None) == "vertex":
        colors = np.asarray(mesh.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
    rgb = _HAND_RGB.get(track, (0.7, 0.7, 0.7))
    frames = []
    for f in tqdm(range(n), desc=f"{sid} {track}", unit="frame", disable=not progress, leave=False):
        posed = tr.frames(f).to_world(ov[None])[0].astype(np.float64)
        img = render_mesh(posed, mesh.faces, eye=eye, target=target, fov_deg=_FOV, width=size, height=size,
                          colors=colors, background=(0.93, 0.94, 0.96),
                          extra_meshes=[(skin[f], hand.faces, rgb)])  # fmt: skip
        phase = "" if tr.phase is None or tr.phase[f] < 0 else f" {PHASES[tr.phase[f]]}"
        frames.append(grid([img], 1, [f"{sid} {track} {f + 1}/{n}{phase}"]))
    rate = float(fps if fps is not None else tr.fps)
    path = write_video(out, frames, rate)
    log.info("video of %s (%s, %d frames) → %s", sid, track, n, path)
    return {"path": str(path), "frames": n, "fps": rate, "static": tr.static, "size": [size, size]}
