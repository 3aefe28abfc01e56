"""The benchmark dataset directory (docs/formats.md, "Dataset"): reading and writing.

Layout::

    DIR/manifest.json                 format, version, seeds, noise protocol, hand model, splits
    DIR/objects/<oid>/mesh.obj        ground-truth mesh (metres, watertight)
    DIR/objects/<oid>/gaussians.ply   fitted object Gaussians (2DGS PLY)
    DIR/objects/<oid>/meta.json       family, seed, size, fit statistics, ...
    DIR/sequences/<sid>/gt.npz        ground-truth pose track (40 frames)
    DIR/sequences/<sid>/noisy.npz     the same with the benchmark's noise
    DIR/sequences/<sid>/<name>.npz    a method's output ("j2gs", "anchor", "j2gs_gdp", ...)

Splits are by object: every sequence of an object is in that object's split, so test
objects are unseen in training. The builder lives in :mod:`gshoi.data.build`; this module
is what every reader (training, evaluation, denoising) uses.

Every file is written atomically (:func:`gshoi.io.atomic_path`): a killed writer leaves the old
file or none, plus at most a hidden ``.*.gshoi-tmp-*`` file that readers never open.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gshoi.config import short_repr
from gshoi.data.track import PoseTrack
from gshoi.errors import FileFormatError, GshoiError, MissingFileError
from gshoi.io import atomic_path, atomic_write, read_json

FORMAT = "gshoi-dataset"
VERSION = 1
SPLITS = ("train", "val", "test")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")

_log = logging.getLogger(__name__)

__all__ = ["FORMAT", "SPLITS", "VERSION", "Dataset", "DatasetWriter", "check_name"]


def check_name(name: str, what: str = "name") -> str:
    """A safe file/directory name (letters, digits, ``_ . -``); raises GshoiError otherwise."""
    if not isinstance(name, str) or not _NAME.match(name) or name in (".", ".."):
        raise GshoiError(f"invalid {what} {name!r}: use letters, digits, '_', '.', '-' only")
    return name


@dataclass
class Dataset:
    """A read-only view of a dataset directory."""

    root: Path
    manifest: dict[str, Any] = field(repr=False)

    @classmethod
    def open(cls, root: str | Path) -> Dataset:
        root = Path(root)
        path = root / "manifest.json"
        if not path.is_file():
            raise MissingFileError(f"{root} is not a gshoi dataset: {path} is missing (make one with "
                                   f"`gshoi dataset make --out {root}`)")  # fmt: skip
        manifest = read_json(path)
        _check_manifest(manifest, path)
        status = manifest.get("status")
        if status is not None and status != "complete":
            # A build that was stopped, failed on some objects or is running right now: usable, but
            # a result computed on it is not the preset's result.
            _log.warning(
                "%s: the dataset build is %s (%d sequences so far); finish it with the same "
                "`gshoi dataset make --out %s ...` command",
                root, short_repr(status), len(manifest["sequences"]), root,
            )  # fmt: skip
        return cls(root, manifest)

    # --- ids -------------------------------------------------------------------------------
    def _check_split(self, split: str | None) -> None:
        if split is not None and split not in SPLITS:
            raise GshoiError(f"unknown split {split!r}; choose one of {SPLITS}")

    def objects(self, split: str | None = None) -> list[str]:
        """Object ids (sorted), optionally of one split."""
        self._check_split(split)
        objs = self.manifest["objects"]
        return sorted(o for o, e in objs.items() if split is None or e.get("split") == split)

    def sequences(self, split: str | None = None, *, every: int = 1) -> list[str]:
        """Sequence ids (sorted), optionally of one split; ``every``: every K-th of them (ids are
        grouped by object, so the subset spreads over the objects, as the benches take it)."""
        self._check_split(split)
        if not isinstance(every, int) or every < 1:
            raise GshoiError(f"every must be an integer >= 1, got {every!r}")
        seqs = self.manifest["sequences"]
        return sorted(s for s, e in seqs.items() if split is None or e.get("split") == split)[::every]

    def object_of(self, sid: str) -> str:
        try:
            return str(self.manifest["sequences"][sid]["object"])
        except KeyError:
            raise GshoiError(f"{self.root}: no sequence {sid!r} in the manifest") from None

    # --- files -----------------------------------------------------------------------------
    def object_dir(self, oid: str) -> Path:
        return self.root / "objects" / check_name(oid, "object id")

    def sequence_dir(self, sid: str) -> Path:
        return self.root / "sequences" / check_name(sid, "sequence id")

    def object_mesh(self, oid: str):
        """The ground-truth mesh (trimesh.Trimesh, metres)."""
        import trimesh

        path = self.object_dir(oid) / "mesh.obj"
        if not path.is_file():
            raise MissingFileError(f"{path} is missing")
        return trimesh.load(path, force="mesh", process=False)

    def object_gaussians(self, oid: str, **kw):
        """The fitted object Gaussians (:class:`gshoi.gaussians.Gaussians`)."""
        from gshoi.gaussians.ply import read_ply

        path = self.object_dir(oid) / "gaussians.ply"
        if not path.is_file():
            raise MissingFileError(f"{path} is missing")
        return read_ply(path, **kw)

    def object_meta(self, oid: str) -> dict[str, Any]:
        path = self.object_dir(oid) / "meta.json"
        return json.loads(path.read_text()) if path.is_file() else {}

    def track_path(self, sid: str, name: str = "gt") -> Path:
        return self.sequence_dir(sid) / f"{check_name(name, 'track name')}.npz"

    def has_track(self, sid: str, name: str) -> bool:
        return self.track_path(sid, name).is_file()

    def load_track(self, sid: str, name: str = "gt") -> PoseTrack:
        """A sequence's track: ``gt``, ``noisy`` or a method's output."""
        path = self.track_path(sid, name)
        if not path.is_file():
            raise MissingFileError(f"{path} is missing (track {name!r} of sequence {sid!r})")
        return PoseTrack.load(path)

    def save_track(self, sid: str, name: str, track: PoseTrack) -> Path:
        """Write a method's output beside the sequence's gt/noisy tracks."""
        if name in ("gt", "noisy"):
            raise GshoiError(f"refusing to overwrite the dataset's own {name!r} track of {sid!r}")
        return track.save(self.track_path(sid, name))

    def pose_pca(self):
        """The pose PCA the noise was drawn on (``pca.npz``), or None."""
        from gshoi.data.noise import PosePCA

        path = self.root / "pca.npz"
        return PosePCA.load(path) if path.is_file() else None


def _check_manifest(manifest: Any, path: Path) -> None:
    """Refuse a manifest that the readers could not use; errors name the file and the field."""
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise FileFormatError(f"{path}: 'format' must be {FORMAT!r}")
    version = manifest.get("version", 0)
    if isinstance(version, bool) or not isinstance(version, int):
        raise FileFormatError(f"{path}: 'version' must be an integer, got {short_repr(version)}")
    if version > VERSION:
        raise FileFormatError(f"{path}: dataset version {version} is newer than this gshoi ({VERSION})")
    for key in ("objects", "sequences"):
        if not isinstance(manifest.get(key), dict):
            raise FileFormatError(f"{path}: {key!r} must be an object mapping ids to entries")
    for key in ("noise", "timings", "splits"):  # optional sections the readers look into
        if manifest.get(key) is not None and not isinstance(manifest[key], dict):
            raise FileFormatError(f"{path}: {key!r} must be an object, got {type(manifest[key]).__name__}")
    held = manifest.get("held_out_families")
    if held is not None and not (isinstance(held, list) and all(isinstance(f, str) for f in held)):
        raise FileFormatError(
            f"{path}: 'held_out_families' must be a list of family names, got {short_repr(held)}"
        )
    objects = manifest["objects"]
    for section in ("objects", "sequences"):
        for eid, entry in manifest[section].items():
            where = f"{section}.{eid}"
            if not _NAME.match(eid) or eid in (".", ".."):
                raise FileFormatError(
                    f"{path}: {section} id {short_repr(eid)} is not a valid name "
                    "(letters, digits, '_', '.', '-')"
                )
            if not isinstance(entry, dict):
                raise FileFormatError(f"{path}: {where} must be an object, got {type(entry).__name__}")
            split = entry.get("split")
            if not isinstance(split, str) or split not in SPLITS:
                raise FileFormatError(f"{path}: {where}.split = {short_repr(split)} must be one of {SPLITS}")
            if section == "sequences":
                obj = entry.get("object")
                if not isinstance(obj, str) or obj not in objects:
                    raise FileFormatError(
                        f"{path}: {where}.object = {short_repr(obj)} is not an object id of the manifest"
                    )
                frames = entry.get("frames")
                if frames is not None and (
                    isinstance(frames, bool) or not isinstance(frames, int) or frames < 1
                ):
                    raise FileFormatError(
                        f"{path}: {where}.frames = {short_repr(frames)} must be a positive integer"
                    )


class DatasetWriter:
    """Builds a dataset directory entry by entry; :meth:`write_manifest` makes it readable.

    ``info`` holds the manifest's top-level fields (preset, seeds, noise protocol, hand
    model, held-out families, command line, ...). Entries written earlier (a resumed build)
    are kept when the directory already has a manifest.
    """

    def __init__(self, root: str | Path, **info: Any) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        old = self.root / "manifest.json"
        prev = read_json(old) if old.is_file() else {}
        self.objects: dict[str, dict] = dict(prev.get("objects", {}))
        self.sequences: dict[str, dict] = dict(prev.get("sequences", {}))
        self.info: dict[str, Any] = {k: v for k, v in prev.items() if k not in ("objects", "sequences")}
        self.info.update(info)

    def add_object(self, oid: str, mesh, gaussians=None, *, split: str, meta: dict | None = None) -> Path:
        """Write ``objects/<oid>/`` (mesh.obj, gaussians.ply if given, meta.json)."""
        from gshoi.gaussians.ply import write_ply

        if split not in SPLITS:
            raise GshoiError(f"unknown split {split!r}; choose one of {SPLITS}")
        d = self.root / "objects" / check_name(oid, "object id")
        d.mkdir(parents=True, exist_ok=True)
        with atomic_path(d / "mesh.obj") as tmp:
            mesh.export(tmp)
        if gaussians is not None:
            write_ply(gaussians, d / "gaussians.ply")
        entry = {"split": split, **(meta or {})}
        atomic_write(d / "meta.json", json.dumps(entry, indent=2, default=float))
        self.objects[oid] = {k: entry[k] for k in ("split", "family", "source") if k in entry}
        return d

    def add_sequence(
        self, sid: str, oid: str, gt: PoseTrack, noisy: PoseTrack | None = None, **meta: Any
    ) -> Path:
        """Write ``sequences/<sid>/gt.npz`` (and noisy.npz); the split is the object's."""
        if oid not in self.objects:
            raise GshoiError(f"add object {oid!r} before its sequence {sid!r}")
        d = self.root / "sequences" / check_name(sid, "sequence id")
        gt.save(d / "gt.npz")
        if noisy is not None:
            noisy.save(d / "noisy.npz")
        self.sequences[sid] = {"object": oid, "split": self.objects[oid]["split"], "frames": len(gt), **meta}
        return d

    def write_manifest(self) -> Path:
        """(Re)write manifest.json atomically, with per-split id lists."""
        splits = {s: sorted(k for k, e in self.sequences.items() if e["split"] == s) for s in SPLITS}
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            **self.info,
            "splits": splits,
            "objects": dict(sorted(self.objects.items())),
            "sequences": dict(sorted(self.sequences.items())),
        }
        return atomic_write(self.root / "manifest.json", json.dumps(manifest, indent=2, default=float))


def manifest_summary(manifest: dict) -> dict:
    """Counts per split, grasp kind and family, the objects' motion, the noise calibration and the
    timings of a dataset manifest (what ``gshoi dataset make`` and ``gshoi dataset summary`` print)."""
    objs, seqs = manifest["objects"], manifest["sequences"]
    noise = _section(manifest, "noise")
    cal = _section(noise, "calibration")
    paper = _section(noise, "paper")
    count = lambda d, s: sum(e.get("split") == s for e in d.values())  # noqa: E731
    return {
        "command": manifest.get("command"),
        "preset": manifest.get("preset"),
        "objects": {s: count(objs, s) for s in ("train", "val", "test")},
        "sequences": {s: count(seqs, s) for s in ("train", "val", "test")},
        "sequences_per_kind": _tally(seqs.values(), lambda e: e.get("kind")),
        "sequences_per_family": _per_family(objs, seqs),
        "object_motion": _motion(seqs.values()),
        "held_out_families": manifest.get("held_out_families"),
        "pose_std": paper.get("pose_std"),
        "pose_unit": paper.get("pose_unit"),
        "calibration_mpjpe_mm": cal.get("mpjpe_mm"),
        "achieved_mpjpe_mm": noise.get("achieved_mpjpe_mm"),
        "nominal_pose_std_0.4_mpjpe_mm": noise.get("nominal_pose_std_0.4_mpjpe_mm"),
        "timings_s": {k: v for k, v in _section(manifest, "timings").items() if isinstance(v, float)},
    }


def _tally(entries, key) -> dict[str, int]:
    """Entries per key (``None`` keys as ``"unknown"``), most frequent first."""
    from collections import Counter

    c = Counter(str(k) if (k := key(e)) is not None else "unknown" for e in entries)
    return dict(c.most_common())


def _per_family(objs: dict, seqs: dict) -> dict[str, int]:
    """Sequences per object family, families whose objects yielded none included (as 0)."""
    fam = {oid: str(_section(objs, oid).get("family") or "unknown") for oid in objs}
    out = dict.fromkeys(sorted(set(fam.values())), 0)
    for e in seqs.values():
        f = fam.get(e.get("object"), "unknown")
        out[f] = out.get(f, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: (-kv[1], kv[0])))


def _motion(entries) -> dict:
    """The objects' largest displacements (``object_moved_mm``): median, and the share ≥ 5 cm."""
    moved = [
        float(e["object_moved_mm"]) for e in entries if isinstance(e.get("object_moved_mm"), int | float)
    ]
    if not moved:
        return {"sequences": 0}
    from statistics import median

    return {
        "sequences": len(moved),
        "median_mm": median(moved),
        "moved_5cm_fraction": sum(m >= 50.0 for m in moved) / len(moved),
    }


def _section(d: dict, key: str) -> dict:
    """``d[key]`` when it is a mapping, else empty (optional, informational manifest sections)."""
    v = d.get(key)
    return v if isinstance(v, dict) else {}
