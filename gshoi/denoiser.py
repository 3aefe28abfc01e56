"""The denoiser (paper Eq. 1): noisy hand poses near object Gaussians → clean, penetration-free poses.

Steps, per window of the input track (the checkpoint's training window: 10 frames for the shipped
ones; windows overlap by half, joints are averaged where they do):

1. representation (:mod:`gshoi.reprs`): anchors near the noisy joints, then J2GS (or the
   anchor-offset baseline) features of the noisy joints;
2. diffusion (:mod:`gshoi.diffusion`): q-sample the features to step t0 and run the
   reverse chain back to 0 (DDIM few-step by default, or the full DDPM chain);
3. decode into joints: a conditional network (the default since issue 15) returns the joint
   correction Δ, so the window's joints are the noisy ones + Δ; the unconditional prior's
   denoised features are decoded as surface points plus predicted offsets, averaged over anchors;
4. fit the hand pose to the denoised joints (:func:`gshoi.hand.fit.fit_pose`), warm-started
   from the input pose, with per-group temporal smoothness (``DenoiseConfig.fit_smoothness``);
5. geometry-aware de-penetration (:mod:`gshoi.gdp`), ``gdp="fast"`` by default, then the
   hand push (:mod:`gshoi.gdp.push`, ``push=True``: the whole hand translated out of the object,
   for the palm GDP cannot re-bend) and, when asked, contact closing (``close=True``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gshoi.data.track import PoseTrack
from gshoi.denoiser_config import GDP_METHODS, SAMPLERS, DenoiseConfig
from gshoi.errors import FileFormatError, GshoiError, MissingFileError, ShapeError
from gshoi.reprs.base import window_starts
from gshoi.versions import installed_versions

log = logging.getLogger(__name__)

#: A track whose nearest keypoint is farther than this from every object Gaussian is refused.
MAX_OBJECT_DISTANCE = 0.10

__all__ = [
    "GDP_METHODS",
    "SAMPLERS",
    "SHIPPED",
    "DenoiseConfig",
    "DenoiseResult",
    "Denoiser",
    "denoise_split",
    "resolve_checkpoint",
    "shipped_checkpoint",
]


@dataclass
class DenoiseResult:
    track: PoseTrack  # the final output (after GDP, the push and closing, those that are on)
    diffused: PoseTrack  # the pose fitted to the denoised joints, before GDP
    joints: np.ndarray  # [F, 21, 3] denoised joints (before the pose fit)
    timings: dict[str, float] = field(default_factory=dict)
    gdp: dict[str, Any] = field(default_factory=dict)


#: The checkpoints shipped in the package (gshoi/assets/denoiser/<name>/, docs/denoise.md):
#: "j2gs" and "anchor" the conditional denoisers (the window defaults), "anchor_causal" the
#: causally trained live model (measured behind the bidirectional ones, gshoi.online),
#: "j2gs_prior" and "anchor_prior" the first, unconditional priors (the ablation), "anchor_v2"
#: the conditional anchor denoiser trained on benchmark v2's full build and fine-tuned with clean
#: copies (the online default, gshoi.online.ONLINE_DEFAULT; not yet the window default anchor,
#: which the demo and the v1 tables use; README "Benchmark v2, full build").
SHIPPED = ("j2gs", "anchor", "anchor_causal", "j2gs_prior", "anchor_prior", "anchor_v2")


def shipped_checkpoint(name: str = "j2gs") -> Path:
    """The checkpoint directory shipped in the package under ``name`` (:data:`SHIPPED`)."""
    root = resources.files("gshoi.assets") / "denoiser" / name
    path = Path(str(root))
    if not (path / "model.safetensors").is_file():
        raise MissingFileError(
            f"no shipped {name!r} denoiser checkpoint in {path} (shipped: {', '.join(SHIPPED)}); pass "
            "--checkpoint DIR (train one with `gshoi train`)"
        )
    return path


def resolve_checkpoint(checkpoint: str | Path | None, default: str = "j2gs") -> Path:
    """A checkpoint directory from a path, ``"shipped:NAME"`` or None (the shipped ``default``)."""
    if checkpoint is None:
        return shipped_checkpoint(default)
    text = str(checkpoint)
    return shipped_checkpoint(text[len("shipped:") :]) if text.startswith("shipped:") else Path(text)


class Denoiser:
    """Representation + diffusion model + pose fit + GDP, loaded from a checkpoint directory.

    >>> den = Denoiser()                       # the shipped J2GS checkpoint
    >>> out = den(track, object_gaussians)     # PoseTrack in → DenoiseResult out
    """

    def __init__(
        self,
        checkpoint: str | Path | None = None,
        *,
        repr_name: str | None = None,
        config: DenoiseConfig | None = None,
        device: str | torch.device | None = None,
        hand=None,
    ) -> None:
        from gshoi.diffusion import load_diffusion
        from gshoi.reprs import get_representation

        path = resolve_checkpoint(checkpoint, repr_name or "j2gs")
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.model, self.diffusion, self.ckpt_config = load_diffusion(path, device=self.device)
        self.model.eval()
        self.conditional = bool(getattr(self.model, "conditional", False))
        rcfg = dict(self.ckpt_config.get("representation", {}))
        name = rcfg.get("name")
        if repr_name is not None and name != repr_name:
            raise GshoiError(
                f"checkpoint {path} was trained on the {name!r} representation, not {repr_name!r}"
            )
        try:  # the settings were type-checked by read_config; their values are checked here
            self.repr = get_representation(**rcfg.get("config", {"name": name}))
        except (GshoiError, TypeError, ValueError) as exc:
            raise FileFormatError(f"{path / 'config.json'}: representation.config: {exc}") from exc
        self.config = config or DenoiseConfig()
        self.checkpoint = path
        from gshoi.denoiser_config import DEFAULT_SMOOTH, DEFAULT_STEPS, DEFAULT_T0

        #: a checkpoint trained on pose-fitted inputs (gshoi.reprs.pairs ``prefit``) gets the same fit first
        self.prefit = (rcfg.get("pairs") or {}).get("prefit")
        inf = self.ckpt_config.get("inference") or {}
        fit = {k: float((inf.get("fit") or {}).get(k, v)) for k, v in DEFAULT_SMOOTH.items()}
        self.inference = {"t0": int(inf.get("t0", DEFAULT_T0)), "steps": int(inf.get("steps", DEFAULT_STEPS)),
                          "fit": fit, "gain": float(inf.get("gain", 1.0))}  # fmt: skip
        self._hand = hand
        self._hand_gaussians: dict[tuple[int, str], Any] = {}  # the skin pushing/closing test

    @property
    def gain(self) -> float:
        """The correction's scale in effect (``DenoiseConfig.gain``, else the checkpoint's, else 1)."""
        g = self.config.gain
        return float(g if g is not None else self.inference.get("gain", 1.0))

    @property
    def window(self) -> int:
        """Frames per window: the config's, else the checkpoint's training window (its model's frames)."""
        if self.config.window is not None:
            return int(self.config.window)
        trained = (self.ckpt_config.get("representation", {}).get("pairs") or {}).get("window")
        return int(trained or self.model.cfg.frames)

    @property
    def stride(self) -> int:
        """Frames between window starts: the config's, else half the window."""
        if self.config.stride is not None:
            return min(int(self.config.stride), self.window)
        return max(1, self.window // 2)

    @property
    def t0(self) -> int:
        """The diffusion start step in use: the config's, else the checkpoint's inference setting."""
        return self.config.t0 if self.config.t0 is not None else self.inference["t0"]

    @property
    def steps(self) -> int:
        return self.config.steps if self.config.steps is not None else self.inference["steps"]

    @property
    def hand(self):
        if self._hand is None:
            from gshoi.hand import OpenHand

            self._hand = OpenHand()
        return self._hand

    def _hand_for(self, track: PoseTrack):
        hand = self.hand
        if track.hand_model not in ("openhand", "builtin", "") and self._hand is None:
            raise GshoiError(
                f"the track was made with hand model {track.hand_model!r}; "
                "pass that model as Denoiser(hand=...)"
            )
        if getattr(hand, "side", track.side) != track.side:
            from gshoi.hand import OpenHand

            hand = OpenHand(side=track.side)
        return hand

    # -------------------------------------------------------------------------------------
    def check_inputs(self, track: PoseTrack, gaussians) -> None:
        """Clear errors for inputs the denoiser cannot work with."""
        kp = np.asarray(track.keypoints)
        if kp.ndim != 3 or kp.shape[1:] != (21, 3):
            raise ShapeError(f"track keypoints must be [F, 21, 3], got {kp.shape}")
        if len(track) < 1:
            raise GshoiError("the track has no frames")
        for name in ("global_orient", "finger_pose", "trans", "keypoints"):
            if not np.isfinite(getattr(track, name)).all():
                raise GshoiError(f"the track's {name!r} contains NaN or Inf; drop or fill those frames first")
        if len(gaussians) == 0:
            raise GshoiError("the object has no Gaussians")
        from scipy.spatial import cKDTree

        tree = cKDTree(gaussians.means.detach().cpu().double().numpy())
        d, _ = tree.query(kp.reshape(-1, 3).astype(np.float64))
        if float(d.min()) > MAX_OBJECT_DISTANCE:
            raise GshoiError(
                f"the hand is {1e3 * float(d.min()):.0f} mm from the object at its closest (limit "
                f"{1e3 * MAX_OBJECT_DISTANCE:.0f} mm): is the track in the object's canonical frame, "
                "in metres?"
            )

    def denoise_joints(
        self, joints: Tensor, gaussians, *, generator: torch.Generator | None = None
    ) -> tuple[Tensor, dict[str, float]]:
        """Denoised joints [F, 21, 3] for noisy joints [F, 21, 3] (steps 1–3), plus timings (s).

        All windows go through the diffusion chain as one batch (one network call per step).
        """
        cfg = self.config
        gen = generator or torch.Generator().manual_seed(cfg.seed)
        F = joints.shape[0]
        W = self.window
        if W > self.model.cfg.frames:
            raise GshoiError(
                f"window {W} is longer than the {self.model.cfg.frames} frames this network takes"
            )
        times = {"repr_s": 0.0, "diffusion_s": 0.0, "decode_s": 0.0}
        t = time.perf_counter()
        windows, ctxs, xs = [], [], []
        for s in window_starts(F, W, self.stride, partial=True):
            idx = torch.arange(s, s + W).clamp_max(F - 1)  # short tracks: repeat the last frame
            jw = joints[idx].float()
            ctx = self.repr.context(jw, gaussians, generator=gen)
            windows.append(idx)
            ctxs.append(ctx)
            xs.append(self.repr.encode(jw, ctx))
        times["repr_s"] = time.perf_counter() - t
        t = time.perf_counter()
        with torch.no_grad():
            xd = self.diffusion.denoise(
                self.model, torch.stack(xs).to(self.device), t0=self.t0, sampler=cfg.sampler,
                steps=self.steps, seeds=cfg.seeds, generator=gen,
            ).to(xs[0])  # fmt: skip
        times["diffusion_s"] = time.perf_counter() - t
        t = time.perf_counter()
        acc = torch.zeros(F, 21, 3, dtype=torch.float64)
        cnt = torch.zeros(F, 1, 1, dtype=torch.float64)
        for idx, ctx, x in zip(windows, ctxs, xd, strict=True):
            if self.conditional:  # the network returns the joint correction Δ: exact decode
                jd = (ctx.joints + self.gain * x.to(ctx.joints)).double()
            elif cfg.refine and hasattr(self.repr, "decode_refined"):
                jd = self.repr.decode_refined(x, ctx, gaussians, iterations=cfg.refine).double()
            else:
                jd = self.repr.decode(x, ctx).double()
            for f in torch.unique(idx).tolist():
                acc[f] += jd[idx == f].mean(0)
                cnt[f] += 1
        times["decode_s"] = time.perf_counter() - t
        return (acc / cnt).float(), times

    def fit(self, joints: Tensor, track: PoseTrack, smooth=None) -> PoseTrack:
        """Fit the track's hand to joints [F, 21, 3], warm-started from the track (step 4).

        ``smooth``: a :class:`~gshoi.hand.fit.Smoothness` instead of the config's (for searches).
        """
        from gshoi.hand.fit import calibrate_shape, fit_track

        smooth = self.smoothness() if smooth is None else smooth
        hand = self._hand_for(track)
        shape = None
        if self.config.fit_shape == "joints":
            shape = calibrate_shape(hand, torch.as_tensor(joints).float())
        return fit_track(hand, joints, track, smooth, self.config.fit_iterations, shape=shape)

    def smoothness(self):
        """The pose fit's :class:`~gshoi.hand.fit.Smoothness` from the config (metric or legacy)."""
        from gshoi.hand.fit import Smoothness

        c = self.config
        if c.fit_smoothness == "legacy":
            return Smoothness.legacy(c.smooth_weight)
        w = self.inference["fit"]
        given = {"trans": c.smooth_trans, "rot": c.smooth_rot, "fingers": c.smooth_fingers}
        pick = [v if v is not None else w[k] for k, v in given.items()]
        return Smoothness(*pick, order=c.smooth_order)

    def depenetrate(self, track: PoseTrack, gaussians) -> tuple[PoseTrack, dict]:
        """Step 5 (GDP) with the configured method; returns the track unchanged for ``gdp="off"``."""
        if self.config.gdp == "off":
            return track, {}
        from gshoi.gdp import depenetrate

        hand = self._hand_for(track)
        shape = torch.as_tensor(track.shape).float()
        res = depenetrate(
            hand, track.pose.float(), torch.as_tensor(track.trans).float(), gaussians,
            shape=shape, method=self.config.gdp,
        )  # fmt: skip
        return self._rebuilt(track, res.pose.detach(), res.trans.detach()), dict(res.stats)

    def _rebuilt(self, track: PoseTrack, pose: Tensor, trans: Tensor) -> PoseTrack:
        """``track``'s hand (shape, object, fps, model, object motion) at a new pose [F, 16, 3] and
        translation [F, 3]: what the steps after the fit return."""
        out = PoseTrack.from_pose(
            self._hand_for(track), pose, trans, torch.as_tensor(track.shape).float(),
            object_id=track.object_id, fps=track.fps, hand_model=track.hand_model,
        )  # fmt: skip
        return out.with_object_motion(track)

    def _skin_for(self, track: PoseTrack):
        """The hand Gaussians whose centres are the skin that pushing and closing test (built once
        per hand, as the evaluation builds them: gshoi.eval.dataset)."""
        from gshoi.gaussians.hand import HandGaussians

        hand = self._hand_for(track)
        key = (id(hand), hand.side)
        if key not in self._hand_gaussians:
            self._hand_gaussians[key] = HandGaussians(hand, num=4000, seed=0)
        return self._hand_gaussians[key]

    def push_out(self, track: PoseTrack, gaussians) -> tuple[PoseTrack, dict]:
        """Step 5b (the hand push, :mod:`gshoi.gdp.push`): translate the hand so its skin leaves
        the object where GDP's finger bending cannot reach (the palm, the thumb base)."""
        from gshoi.gdp.push import push_out

        shape = torch.as_tensor(track.shape).float()
        trans, stats = push_out(
            self._skin_for(track), track.pose.float(), torch.as_tensor(track.trans).float(), shape, gaussians
        )
        return self._rebuilt(track, track.pose.float(), trans), stats

    def close_contacts(self, track: PoseTrack, estimate: PoseTrack, gaussians) -> tuple[PoseTrack, dict]:
        """Step 6 (contact closing, :mod:`gshoi.gdp.close`): ``track`` after GDP, ``estimate`` the
        fitted track before it (which fingers should touch)."""
        from gshoi.gdp.close import close_contacts

        shape = torch.as_tensor(track.shape).float()
        trans = torch.as_tensor(track.trans).float()
        pose, stats = close_contacts(
            self._skin_for(track), track.pose.float(), trans, shape, gaussians, estimate.pose.float(),
            torch.as_tensor(estimate.trans).float(),
        )  # fmt: skip
        return self._rebuilt(track, pose, trans), stats

    def __call__(self, track: PoseTrack, gaussians, *, seed: int | None = None) -> DenoiseResult:
        """Denoise a pose track near object Gaussians (expressed in the object's frame)."""
        self.check_inputs(track, gaussians)
        old = torch.get_num_threads()
        if self.config.threads is not None and self.device.type == "cpu":
            torch.set_num_threads(self.config.threads)
        try:
            return self._run(track, gaussians, seed)
        finally:
            torch.set_num_threads(old)

    def _run(self, track: PoseTrack, gaussians, seed: int | None) -> DenoiseResult:
        gen = torch.Generator().manual_seed(self.config.seed if seed is None else seed)
        t_all = time.perf_counter()
        source = track
        if self.config.diffusion:
            times: dict[str, float] = {}
            if self.prefit is not None:  # the network was trained on pose-fitted inputs: fit first
                from gshoi.reprs.pairs import prefit_track

                t = time.perf_counter()
                track = prefit_track(track, self.prefit, self._hand_for(track))
                times["prefit_s"] = time.perf_counter() - t
            joints, more = self.denoise_joints(torch.as_tensor(track.keypoints), gaussians, generator=gen)
            times.update(more)
            t = time.perf_counter()
            fitted = self.fit(joints, track)
            times["fit_s"] = time.perf_counter() - t
        else:  # GDP alone (the ablation's "+GDP" row): the input pose goes straight to GDP
            joints, times, fitted = torch.as_tensor(track.keypoints), {}, track
        t = time.perf_counter()
        out, gstats = self.depenetrate(fitted, gaussians)
        times["gdp_s"] = time.perf_counter() - t
        if self.config.push:
            t = time.perf_counter()
            out, gstats["push"] = self.push_out(out, gaussians)
            times["push_s"] = time.perf_counter() - t
        if self.config.close:
            t = time.perf_counter()
            out, gstats["close"] = self.close_contacts(out, fitted, gaussians)
            times["close_s"] = time.perf_counter() - t
        times["total_s"] = time.perf_counter() - t_all
        # The hand was rebuilt in the object frame; the object's motion and phases (format 2) stay.
        out, fitted = out.with_object_motion(source), fitted.with_object_motion(source)
        return DenoiseResult(out, fitted, joints.numpy(), times, gstats)

    def with_config(self, **changes: Any) -> Denoiser:
        """A shallow copy with some inference settings changed (same model in memory)."""
        other = object.__new__(Denoiser)
        other.__dict__.update(self.__dict__)
        other.config = replace(self.config, **changes)
        return other

    def describe(self) -> dict[str, Any]:
        return {
            "checkpoint": str(self.checkpoint),
            "representation": self.repr.config,
            "conditional": self.conditional,
            "config": {
                **asdict(self.config),
                "t0": self.t0,
                "steps": self.steps,
                "window": self.window,
                "stride": self.stride,
            },
            "fit": self.inference["fit"],
        }


def denoise_split(
    den,
    data: str,
    split: str,
    name: str,
    *,
    source: str = "noisy",
    limit: int | None = None,
    diffused_name: str | None = None,
) -> dict:
    """Denoise every sequence of a split, writing ``sequences/<sid>/<name>.npz``; failures are counted.

    ``den``: a :class:`Denoiser` or anything with its call shape (``den(track, gaussians)`` ->
    :class:`DenoiseResult`, ``den.describe()``), e.g. a :class:`gshoi.baselines.Baseline`; one
    whose ``uses_object`` is False is given ``None`` instead of the object's Gaussians.
    ``diffused_name`` also writes the pose before GDP (one run gives both ablation rows).
    Returns a summary (counts, failures by sequence, mean time, denoiser settings, versions).
    """
    from tqdm import tqdm

    from gshoi.data.dataset import Dataset, check_name

    ds = Dataset.open(data)
    check_name(name, "--name")
    if diffused_name is not None:
        check_name(diffused_name, "--diffused-name")
    sids = ds.sequences(split)[: limit or None]
    if not sids:
        raise GshoiError(f"{data}: split {split!r} has no sequences")
    cache: dict[str, object] = {}
    failed: dict[str, str] = {}
    times = []
    uses_object = getattr(den, "uses_object", True)
    for sid in tqdm(sids, desc=f"denoise {split} → {name}", unit="seq"):
        try:
            oid = ds.object_of(sid)
            if oid not in cache:
                cache.clear()
                cache[oid] = ds.object_gaussians(oid) if uses_object else None
            t = time.perf_counter()
            res = den(ds.load_track(sid, source), cache[oid])
            times.append(time.perf_counter() - t)
            ds.save_track(sid, name, res.track)
            if diffused_name is not None:
                ds.save_track(sid, diffused_name, res.diffused)
        except GshoiError as exc:
            failed[sid] = str(exc)
            log.warning("sequence %s: %s", sid, exc)
    summary = {
        "split": split, "name": name, "sequences": len(sids), "failed": failed,
        "mean_s_per_sequence": sum(times) / max(len(times), 1), "denoiser": den.describe(),
        "versions": installed_versions(),
    }  # fmt: skip
    return summary
