"""The core's file loaders as fuzz targets (:class:`gshoi.testing.fuzz.Target`): seeds and validators.

Each factory returns a target whose seeds are built here from the package's own files
(``gshoi/assets/demo``, the shipped checkpoints' configs) or from what the caller passes
(MANO models, which are never shipped; extra seed files such as a real 3DGS trainer PLY).
The loaders of ``sim`` and ``hardware`` are wired by their tests and by
``bench/reliability_loaders.py`` with :func:`gshoi.testing.fuzz.file_seeds`.
"""

from __future__ import annotations

import io
import json
import pickle
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.testing.fuzz import Sample, Target, file_seeds, finite_tree, npy_bytes, npz_bytes

__all__ = [
    "DEMO",
    "checkpoint_target",
    "dataset_target",
    "mano_sequence_target",
    "mano_target",
    "ply_target",
    "pose_track_target",
    "preset_target",
    "recording_samples",
    "recording_target",
]

DEMO = Path(__file__).resolve().parents[1] / "assets" / "demo"
SHIPPED = Path(__file__).resolve().parents[1] / "assets" / "denoiser"


# ============================================================================ validators
def check_track(t: Any) -> None:
    """A loaded PoseTrack is consistent, float32, finite and within the documented bounds."""
    from gshoi.data.track import MAX_ABS, MAX_FPS, PHASES, PoseTrack

    assert isinstance(t, PoseTrack), type(t)
    F = len(t)
    assert F >= 1
    for k, tail in (
        ("global_orient", (3,)),
        ("finger_pose", (15, 3)),
        ("trans", (3,)),
        ("keypoints", (21, 3)),
    ):
        a = getattr(t, k)
        assert a.dtype == np.float32 and a.shape == (F, *tail), (k, a.dtype, a.shape)
        assert np.isfinite(a).all() and np.abs(a).max() <= MAX_ABS, k
    assert t.shape.dtype == np.float32 and t.shape.ndim == 1 and np.isfinite(t.shape).all()
    assert isinstance(t.fps, float) and 0 < t.fps <= MAX_FPS
    assert isinstance(t.hand_model, str) and isinstance(t.object_id, str) and t.side in ("right", "left")
    for k, v in t.extras.items():
        assert isinstance(v, np.ndarray) and v.dtype.kind in "biufUS", (k, v.dtype)
    for k in ("object_rot", "object_trans"):  # format version 2: zeros when the file has none
        a = getattr(t, k)
        assert (
            a.dtype == np.float32
            and a.shape == (F, 3)
            and np.isfinite(a).all()
            and np.abs(a).max() <= MAX_ABS
        )
    if t.phase is not None:
        assert (
            t.phase.dtype == np.int8
            and t.phase.shape == (F,)
            and ((t.phase >= -1) & (t.phase < len(PHASES))).all()
        )
    assert np.isfinite(t.world_keypoints()).all()
    t.frames("last")  # sub-tracks work on every loaded track (extras included)


def check_replay(tracker: Any) -> None:
    """A replay tracker built from a recording (``hardware.trackers.replay.ReplayTracker``, duck-typed:
    the core does not import hardware): keypoints [F, 21, 3] (NaN marks lost frames), confidence
    [F, 21] in [0, 1], a positive finite frame rate."""
    kp, conf = np.asarray(tracker.keypoints), np.asarray(tracker.confidence)
    F = len(tracker.track)
    assert kp.shape == (F, 21, 3) and kp.dtype.kind == "f", (kp.shape, kp.dtype)
    assert conf.shape == (F, 21) and conf.dtype.kind == "f" and np.isfinite(conf).all()
    assert ((conf >= 0) & (conf <= 1)).all()
    assert np.isfinite(tracker.fps) and tracker.fps > 0
    with np.errstate(invalid="ignore"):
        assert (np.abs(kp[np.isfinite(kp)]) <= 1e6).all()


def check_gaussians(g: Any) -> None:
    import torch

    from gshoi.gaussians.core import Gaussians

    assert isinstance(g, Gaussians) and g.num >= 1
    g.validate()
    for v in (g.means, g.quats, g.scales, g.opacities, g.sh):
        assert bool(torch.isfinite(v).all())


# ============================================================================ PLY
def _ply(names: Sequence[str], table: np.ndarray, fmt: str, comment: str = "") -> bytes:
    """A vertex-only PLY of the float columns ``names`` of ``table`` (independent of gshoi's writer)."""
    order = {"ascii": "ascii", "<": "binary_little_endian", ">": "binary_big_endian"}[fmt]
    head = ["ply", f"format {order} 1.0"] + ([f"comment {comment}"] if comment else [])
    head += [f"element vertex {len(table)}"] + [f"property float {n}" for n in names] + ["end_header"]
    text = ("\n".join(head) + "\n").encode("ascii")
    cols = np.stack([table[n].astype(np.float64) for n in names], 1)
    if fmt == "ascii":
        return text + "\n".join(" ".join(f"{v:.9g}" for v in row) for row in cols).encode() + b"\n"
    return text + cols.astype(fmt + "f4").tobytes()


def ply_samples(extra: Sequence[str | Path] = ()) -> list[Sample]:
    """The demo's 2DGS file, 200-splat subsets of it (ASCII, big endian, a 3DGS layout with SH
    degree 1 and shuffled properties) and ``extra`` files (e.g. a real trainer's output)."""
    from gshoi.gaussians.ply import read_ply_header

    raw = (DEMO / "gaussians.ply").read_bytes()
    hdr = read_ply_header(DEMO / "gaussians.ply", raw)
    vert = hdr.elements[0]
    dtype = np.dtype([(n, hdr.fmt + t) for n, t in vert.properties])
    table = np.frombuffer(raw, dtype=dtype, count=vert.count, offset=hdr.data_offset)[:200]
    names = [n for n, _ in vert.properties]
    rng = np.random.default_rng(0)
    three = {n: table[n] for n in names}
    three["scale_2"] = np.minimum(table["scale_0"], table["scale_1"]) - 1.0
    for i in range(9):
        three[f"f_rest_{i}"] = rng.normal(0, 0.1, len(table)).astype(np.float32)
    three_names = list(rng.permutation(list(three)))
    three_table = np.zeros(len(table), dtype=[(n, "f4") for n in three_names])
    for n in three_names:
        three_table[n] = three[n]
    out = [
        Sample({"demo.ply": raw}, "demo.ply", "seed demo (2000 splats, 2DGS layout)"),
        Sample({"ascii.ply": _ply(names, table, "ascii")}, "ascii.ply", "seed ascii"),
        Sample({"be.ply": _ply(names, table, ">")}, "be.ply", "seed big endian"),
        Sample({"3dgs.ply": _ply(three_names, three_table, "<")}, "3dgs.ply", "seed 3DGS layout"),
    ]
    return out + list(file_seeds(extra)())


def ply_target(extra: Sequence[str | Path] = ()) -> Target:
    """``gshoi.gaussians.ply.read_ply`` (PLYs from other trainers: any layout, encoding, SH degree)."""
    from gshoi.gaussians.ply import read_ply

    return Target("gaussian_ply", read_ply, lambda: ply_samples(extra), check_gaussians)


# ============================================================================ pose tracks, recordings
def _npz_file(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def pose_track_samples() -> list[Sample]:
    """The demo's tracks (as written by gshoi), a compressed copy and one frame of one."""
    gt = _npz_file(DEMO / "gt.npz")
    one = {k: (v[:1] if v.ndim and len(v) == len(gt["trans"]) else v) for k, v in gt.items()}
    return [
        Sample({"noisy.npz": (DEMO / "noisy.npz").read_bytes()}, "noisy.npz", "seed demo noisy"),
        Sample({"gt.npz": (DEMO / "gt.npz").read_bytes()}, "gt.npz", "seed demo gt"),
        Sample({"z.npz": npz_bytes(gt, compress=True)}, "z.npz", "seed compressed"),
        Sample({"one.npz": npz_bytes(one)}, "one.npz", "seed one frame"),
        Sample({"v2.npz": npz_bytes(_moving(gt))}, "v2.npz", "seed format 2, moving object"),
    ]


def _moving(gt: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The demo's GT track as format version 2: the object turns and slides, all five phases."""
    F = len(gt["trans"])
    t = np.linspace(0.0, 1.0, F, dtype=np.float32)[:, None]
    rot, shift = t * np.array([0.0, 0.0, 1.5], np.float32), t * np.array([0.2, 0.0, 0.1], np.float32)
    phase = np.minimum(np.arange(F) * 5 // F, 4).astype(np.int8)
    return {**gt, "format_version": np.array(2), "object_rot": rot, "object_trans": shift, "phase": phase}


def pose_track_target() -> Target:
    """``gshoi.data.track.PoseTrack.load`` (format versions 1 and 2)."""
    from gshoi.data.track import PoseTrack

    return Target("pose_track", PoseTrack.load, pose_track_samples, check_track)


def recording_samples() -> list[Sample]:
    """Tracker recordings as ``gshoi tracker probe`` writes them: a PoseTrack with ``extra_*``
    tracker keypoints (a lost frame is NaN), confidence, timestamps and the pose source."""
    gt = _npz_file(DEMO / "gt.npz")
    F = len(gt["trans"])
    rng = np.random.default_rng(1)
    kp = gt["keypoints"] + rng.normal(0, 0.002, gt["keypoints"].shape).astype(np.float32)
    kp[3] = np.nan  # tracking lost
    base = {
        **gt,
        "hand_model": np.array("openhand"),
        "object_id": np.array(""),
        "extra_timestamps": np.arange(F) / 60.0,
        "extra_confidence": np.clip(rng.uniform(0.5, 1.0, (F, 21)), 0, 1).astype(np.float32),
        "extra_tracker_keypoints": kp,
    }
    rigid = {**base, "extra_pose_source": np.array("palm_rigid"), "fps": np.array(60.0)}
    fit = {
        **base,
        "extra_pose_source": np.array("fit_pose"),
        "extra_fitted_keypoints": gt["keypoints"],
        "extra_fit_error_m": rng.uniform(0, 0.01, F).astype(np.float32),
    }
    return [
        Sample({"probe.npz": npz_bytes(rigid)}, "probe.npz", "seed probe recording (palm_rigid)"),
        Sample({"probe_fit.npz": npz_bytes(fit)}, "probe_fit.npz", "seed probe recording (fit_pose)"),
    ]


def recording_target() -> Target:
    """Tracker recordings read back with ``PoseTrack.load`` (extras checked)."""
    from gshoi.data.track import PoseTrack

    return Target("tracker_recording", PoseTrack.load, recording_samples, check_track)


# ============================================================================ dataset manifest
def _open_dataset(path: Path):
    """What the readers of a dataset do with its manifest: ids per split, objects of sequences, summary."""
    from gshoi.data.dataset import SPLITS, Dataset, manifest_summary

    ds = Dataset.open(path)
    for split in (None, *SPLITS):
        ds.objects(split)
        ds.sequences(split)
    for sid in ds.sequences():
        ds.sequence_dir(sid)
        ds.object_dir(ds.object_of(sid))
    manifest_summary(ds.manifest)
    return ds


def _check_dataset(ds: Any) -> None:
    from gshoi.data.dataset import SPLITS, check_name

    objects = set(ds.objects())
    for sid in ds.sequences():
        check_name(sid)
        assert ds.object_of(sid) in objects
    assert sorted(ds.objects()) == sorted(o for s in SPLITS for o in ds.objects(s))


def dataset_samples() -> list[Sample]:
    """A manifest written by :class:`~gshoi.data.dataset.DatasetWriter` (3 objects, 4 sequences)."""
    import trimesh

    from gshoi.data.dataset import DatasetWriter
    from gshoi.data.track import PoseTrack

    gt = PoseTrack.load(DEMO / "gt.npz")
    with tempfile.TemporaryDirectory() as tmp:
        w = DatasetWriter(
            tmp, preset="small", seed=0, noise={"paper": {"pose_std": 0.4}}, timings={"fit": 1.5}
        )
        box = trimesh.creation.box((0.05, 0.05, 0.05))
        for oid, split, fam in (("box-0", "train", "box"), ("box-1", "val", "box"), ("mug-0", "test", "mug")):
            w.add_object(oid, box, split=split, meta={"family": fam})
        for sid, oid in (("s0", "box-0"), ("s1", "box-0"), ("s2", "box-1"), ("s3", "mug-0")):
            w.add_sequence(sid, oid, gt, grasp="power")
        manifest = w.write_manifest().read_bytes()
    return [Sample({"manifest.json": manifest}, "", "seed manifest")]


def dataset_target() -> Target:
    """``gshoi.data.dataset.Dataset.open`` and the manifest's accessors."""
    return Target("dataset_manifest", _open_dataset, dataset_samples, _check_dataset)


# ============================================================================ checkpoints
def _tiny_checkpoint(rep: str, out: Path) -> dict[str, bytes]:
    import torch

    from gshoi.diffusion.checkpoint import save_checkpoint
    from gshoi.diffusion.model import DenoiserNet, ModelConfig

    cfg = json.loads((SHIPPED / rep / "config.json").read_text())
    for k in ("format", "version", "step", "saved_at"):
        cfg.pop(k, None)
    model_cfg = {**cfg["model"], "width": 16, "layers": 1, "heads": 2, "ff": 16, "anchor_width": 8}
    cfg["model"] = model_cfg
    torch.manual_seed(0)
    net = DenoiserNet(ModelConfig(**model_cfg))
    save_checkpoint(out, net, config=cfg, step=1)
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.is_file()}


def checkpoint_samples(shipped: bool = True) -> list[Sample]:
    """Tiny checkpoints (the shipped configs with a small network: conditional j2gs and anchor, the
    j2gs prior) and, with ``shipped``, the j2gs one."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for rep in ("j2gs", "anchor", "j2gs_prior"):
            out.append(Sample(_tiny_checkpoint(rep, Path(tmp) / rep), "", f"seed tiny {rep} checkpoint"))
    if shipped:
        files = {p.name: p.read_bytes() for p in sorted((SHIPPED / "j2gs").iterdir()) if p.is_file()}
        out.append(Sample(files, "", "seed shipped j2gs checkpoint"))
    return out


def _load_denoiser(path: Path):
    from gshoi.denoiser import Denoiser

    return Denoiser(path)


def _check_denoiser(den: Any) -> None:
    import torch

    assert not den.model.training
    for name, p in den.model.state_dict().items():
        assert bool(torch.isfinite(p).all()), name
    assert den.diffusion.T >= 2 and bool(torch.isfinite(den.diffusion.posterior_variance).all())
    cfg = den.ckpt_config
    finite_tree([cfg["model"], cfg.get("diffusion"), cfg.get("representation", {}).get("config")])


def checkpoint_target(shipped: bool = True) -> Target:
    """A denoiser checkpoint directory as ``gshoi denoise --checkpoint DIR`` loads it (``Denoiser(DIR)``:
    config.json, model.safetensors, the diffusion schedule and the representation)."""
    return Target("checkpoint", _load_denoiser, lambda: checkpoint_samples(shipped), _check_denoiser)


# ============================================================================ dataset presets (YAML)
def preset_samples(extra: Sequence[str | Path] = ()) -> list[Sample]:
    import yaml

    from gshoi.data.build import PRESETS

    docs = [
        {"base": "small", **PRESETS["small"]},  # every field, as configs/benchmark.yaml spells them
        {"base": "small", "frames": 20, "fit": {"iters": 10, "views": 8}, "noise": {"pose_std": 0.4}},
        {"base": "full", "name": "mine", "families": ["mug", "bottle"], "grasp_kinds": ["power", "pinch"]},
        {"splits": {"held_out_families": ["torus"], "user_test_fraction": 0.5}, "noise": {"tracker": False}},
    ]
    out = [
        Sample({f"p{i}.yaml": yaml.safe_dump(d).encode()}, f"p{i}.yaml", f"seed preset {i}")
        for i, d in enumerate(docs)
    ]
    return out + list(file_seeds(extra)())


def _check_preset(p: Any) -> None:
    from gshoi.data.build import PRESETS

    assert isinstance(p, dict) and isinstance(p["name"], str)
    finite_tree(p)
    base = PRESETS["small"]
    assert set(p) - {"name"} <= set(base), sorted(set(p) - set(base))


def preset_target(extra: Sequence[str | Path] = ()) -> Target:
    """``gshoi.data.build.load_preset`` on YAML files (``base:`` + overrides)."""
    from gshoi.data.build import load_preset

    return Target("dataset_preset", load_preset, lambda: preset_samples(extra), _check_preset)


# ============================================================================ MANO
def _check_hand(hand: Any) -> None:
    import torch

    out = hand(torch.zeros(1, 16, 3, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))
    assert bool(torch.isfinite(out.keypoints).all())
    assert out.vertices is None or bool(torch.isfinite(out.vertices).all())
    assert hand.side in ("right", "left")


def mano_target(models: Sequence[Mapping[str, Any]]) -> Target:
    """``gshoi.hand.mano.ManoHand`` on MANO pickles (``models``: dicts in MANO's layout, e.g.
    ``tests/synthetic_mano.make_model()``; pickled with protocol 2 like the original files)."""
    from gshoi.hand.mano import ManoHand

    def seeds() -> list[Sample]:
        names = ("MANO_RIGHT.pkl", "MANO_LEFT.pkl", "MANO_OTHER.pkl")
        return [
            Sample({names[i % 3]: pickle.dumps(dict(m), protocol=2)}, names[i % 3], f"seed MANO model {i}")
            for i, m in enumerate(models)
        ]

    return Target("mano_model", ManoHand, seeds, _check_hand)


def mano_sequence_samples(frames: int = 8, seed: int = 0) -> list[Sample]:
    """GeneOH/TOCH/GRAB-style sequences in every accepted container (.npz flat and GRAB-nested,
    .pkl, .json, .npy), axis-angle and 24 PCA coefficients."""
    rng = np.random.default_rng(seed)
    F = frames
    pose = rng.normal(0, 0.2, (F, 45))
    go = rng.normal(0, 0.3, (F, 3))
    trans = rng.normal(0, 0.05, (F, 3))
    betas = rng.normal(0, 0.5, 10)
    flat = {"hand_pose": pose, "global_orient": go, "transl": trans, "betas": betas, "fps": np.array(30.0)}
    grab = {"rhand": {"params": {"fullpose": pose, "global_orient": go, "transl": trans}}, "fps": 120}
    full = {"poses": np.concatenate([go, pose], 1), "trans": trans, "betas": np.tile(betas, (F, 1))}
    pca = {
        "hand_pose": rng.normal(0, 0.5, (F, 24)),
        "root_orient": go,
        "trans": trans,
        "flat_hand_mean": False,
    }
    as_json = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in flat.items()}
    obj = np.empty((), dtype=object)
    obj[()] = grab["rhand"]
    grab_npz = npz_bytes({"rhand": obj, "fps": np.array(120.0)})
    npy_obj = np.empty((), dtype=object)
    npy_obj[()] = full
    buf = io.BytesIO()
    np.save(buf, npy_obj, allow_pickle=True)
    return [
        Sample({"seq.npz": npz_bytes(flat)}, "seq.npz", "seed flat npz"),
        Sample({"grab.npz": grab_npz}, "grab.npz", "seed GRAB-style npz (object member)"),
        Sample({"seq.pkl": pickle.dumps(full, protocol=2)}, "seq.pkl", "seed pkl (48-D poses)"),
        Sample({"seq.json": json.dumps(as_json).encode()}, "seq.json", "seed json"),
        Sample({"seq.npy": buf.getvalue()}, "seq.npy", "seed npy (object)"),
        Sample({"pca.npz": npz_bytes(pca)}, "pca.npz", "seed PCA coefficients"),
        Sample(
            {"one.npz": npz_bytes({k: v[:1] if np.ndim(v) == 2 else v for k, v in flat.items()})},
            "one.npz",
            "seed one frame",
        ),
    ]


def mano_sequence_target(hand: Any) -> Target:
    """``gshoi.data.formats.load_mano_sequence`` with a loaded ManoHand ``hand``."""
    from gshoi.data.formats import load_mano_sequence

    return Target(
        "mano_sequence", lambda p: load_mano_sequence(p, hand), lambda: mano_sequence_samples(), check_track
    )


__all__ += ["check_gaussians", "check_replay", "check_track", "npy_bytes"]
