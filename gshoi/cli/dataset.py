"""``gshoi dataset make`` (build the benchmark), ``gshoi dataset show`` (contact sheets, a video),
``gshoi dataset summary`` (what a built dataset holds)."""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from collections.abc import Callable

from gshoi.errors import GshoiError

__all__ = ["SIM_SYNTHESIZER", "register", "sim_accept_factory", "sim_synthesizer"]

log = logging.getLogger(__name__)


def _families(values: list[str] | None) -> list[str] | None:
    if values is None:
        return None
    out = [f for v in values for f in (s.strip() for s in v.split(",")) if f]
    if not out:
        raise GshoiError("--families needs at least one family name (e.g. --families mug,box)")
    return out


def _rescale(text: str | None):
    if text is None or text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise GshoiError(f"--rescale must be 'auto' or a positive number, got {text!r}") from None
    if not value > 0:
        raise GshoiError(f"--rescale must be positive, got {text}")
    return value


def sim_accept_factory(no_sim_filter: bool = False) -> Callable | None:
    """The grasp filter factory: MuJoCo's six-direction test when mujoco is installed, else None.

    gshoi's core never imports ``sim/``; this composition-root helper does, lazily.
    """
    if no_sim_filter:
        return None
    try:
        import mujoco  # noqa: F401
    except ImportError:
        log.warning("mujoco is not installed: grasps are NOT filtered by the six-direction stability test "
                    "(pip install 'gshoi[sim]', or pass --no-sim-filter to silence this)")  # fmt: skip
        return None
    try:
        from sim.grasp_filter import six_direction_filter
    except ImportError as exc:
        raise GshoiError(
            f"the MuJoCo grasp filter (sim.grasp_filter) could not be imported ({exc}); "
            "pass --no-sim-filter to build without it"
        ) from exc
    return six_direction_filter


#: The ``synth: sim`` grasp synthesiser, imported by name in each builder worker.
SIM_SYNTHESIZER = "sim.synth.synthesize:synthesize_sim_grasps"


def sim_synthesizer() -> str:
    """The MuJoCo grasp synthesiser's import string, after checking that it can be imported here.

    Raises GshoiError naming the ``sim`` extra when mujoco is missing (``synth: sim`` cannot
    fall back silently: its grasps are the benchmark's ground truth).
    """
    try:
        import mujoco  # noqa: F401
    except ImportError:
        raise GshoiError(
            "synth: sim closes the hand in MuJoCo, but mujoco is not installed: pip install 'gshoi[sim]' "
            "(the sim extra), or build with the old synthesiser: --synth v1"
        ) from None
    try:
        import sim.synth.synthesize  # noqa: F401
    except ImportError as exc:
        raise GshoiError(
            f"the MuJoCo grasp synthesiser (sim.synth.synthesize) could not be imported ({exc}); "
            "install the sim extra (pip install 'gshoi[sim]') or pass --synth v1"
        ) from exc
    return SIM_SYNTHESIZER


def _cmd_make(args: argparse.Namespace) -> int:
    from gshoi.data.build import build_dataset, load_preset
    from gshoi.data.dataset import manifest_summary
    from gshoi.deadline import Deadline, stop_on_signals

    mesh_options = {"rescale": _rescale(args.rescale), "repair": args.repair}
    synth = args.synth or load_preset(args.preset)["synth"]
    if synth == "sim" and args.no_sim_filter:
        raise GshoiError(
            "--no-sim-filter applies to --synth v1 only: synth: sim grasps are closed and tested in "
            "MuJoCo (pass --synth v1 --no-sim-filter for the old unfiltered grasps)"
        )
    with stop_on_signals(Deadline(args.max_seconds)) as deadline:
        manifest = build_dataset(
            args.out, args.preset, meshes=args.meshes, families=_families(args.families),
            objects=args.objects, sequences_per_object=args.sequences_per_object, seed=args.seed,
            workers=args.workers, progress=not args.quiet,
            synth=synth, synthesizer=sim_synthesizer() if synth == "sim" else None,
            accept_factory=sim_accept_factory(args.no_sim_filter) if synth == "v1" else None,
            resume=not args.no_resume,
            mesh_options=mesh_options if args.meshes else None,
            command=shlex.join(["gshoi", *sys.argv[1:]]) if sys.argv else None, deadline=deadline,
        )  # fmt: skip
    print(json.dumps(manifest_summary(manifest), indent=None if args.quiet else 2))
    return 0


def _cmd_summary(args: argparse.Namespace) -> int:
    from gshoi.data.dataset import Dataset, manifest_summary

    print(json.dumps(manifest_summary(Dataset.open(args.dir).manifest), indent=2))
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from gshoi.data import contact_sheet as cs

    if args.video is not None and args.by_kind:
        raise GshoiError("gshoi dataset show: use --by-kind (contact sheets) or --video SEQ_ID, not both")
    if args.video is not None:
        res = cs.render_sequence_video(args.dir, args.video, args.out, track=args.track, size=args.size,
                                       fps=args.fps, progress=not args.quiet)  # fmt: skip
        print(res["path"])
        return 0
    if args.by_kind:
        sheets = cs.render_kind_sheets(args.dir, args.out, objects=args.objects, per_object=args.per_object,
                                       size=args.size, split=args.split)  # fmt: skip
        for res in sheets.values():
            print(res["path"])
        return 0
    res = cs.render_contact_sheet(
        args.dir, args.out, objects=args.objects, per_object=args.per_object, size=args.size, split=args.split
    )
    print(res["path"])
    return 0


def register(subparsers) -> None:
    """Add ``gshoi dataset make``, ``show`` and ``summary`` to the main CLI."""
    ds = subparsers.add_parser("dataset", help="the synthetic hand-object benchmark dataset")
    sub = ds.add_subparsers(dest="dataset_cmd", required=True)
    p = sub.add_parser("make", help="build (or resume) a benchmark dataset directory")
    p.add_argument("--out", required=True, help="dataset directory (new, empty, or a dataset to resume)")
    p.add_argument("--preset", default="small", help="small | full | a YAML file (docs/dataset.md)")
    p.add_argument("--meshes", default=None, help="directory of user meshes (obj/ply/stl/glb/off)")
    p.add_argument("--families", nargs="+", default=None, help="procedural families (space/comma separated)")
    p.add_argument("--objects", type=int, default=None, help="instances per procedural family")
    p.add_argument("--sequences-per-object", type=int, default=None, help="grasp sequences per object")
    p.add_argument("--seed", type=int, default=0, help="dataset seed (objects, fits, grasps, noise)")
    p.add_argument("--workers", type=int, default=1, help="parallel object builds (processes)")
    p.add_argument(
        "--synth",
        choices=("sim", "v1"),
        default=None,
        help="grasp synthesiser: sim (closed in MuJoCo, needs the sim extra) or v1 (the old one "
        "with the six-direction filter); default: the preset's (built-in presets: sim)",
    )
    p.add_argument("--no-sim-filter", action="store_true",
                   help="--synth v1: skip MuJoCo's six-direction grasp test")  # fmt: skip
    p.add_argument("--no-resume", action="store_true", help="rebuild objects that are already finished")
    p.add_argument("--rescale", default=None, help="user meshes: 'auto' or a factor (default: metres)")
    p.add_argument("--repair", default="fix", choices=("none", "fix", "remesh"), help="user mesh repair")
    p.add_argument("--quiet", action="store_true", help="no progress bars; one-line JSON summary")
    p.add_argument("--max-seconds", type=float, default=None,
                   help="stop cleanly at the first object boundary after this many seconds (also on "
                        "SIGTERM): exit 3, resumable by rerunning the same command")  # fmt: skip
    p.set_defaults(func=_cmd_make)
    s = sub.add_parser(
        "show", help="contact sheet PNG (objects × sample grasps, GT and noisy) or a sequence's video"
    )
    s.add_argument("dir", help="dataset directory")
    s.add_argument("--out", required=True, help="output PNG (--by-kind: <stem>_<kind>.png each), "
                   "or .gif/.mp4 with --video")  # fmt: skip
    s.add_argument("--objects", type=int, default=8, help="objects (rows), spread over the families")
    s.add_argument("--per-object", type=int, default=2, help="grasps per object")
    s.add_argument("--size", type=int, default=224, help="cell (or video frame) size in pixels")
    s.add_argument("--split", default=None, choices=("train", "val", "test"), help="only this split")
    s.add_argument("--by-kind", action="store_true", help="one contact sheet per grasp kind")
    s.add_argument("--video", metavar="SEQ_ID", default=None, help="animate this sequence (the object "
                   "moved by its track's pose) to --out .gif/.mp4")  # fmt: skip
    s.add_argument("--track", default="gt", help="--video: which track (gt, noisy, a method's output)")
    s.add_argument("--fps", type=float, default=None, help="--video: frame rate (default: the track's)")
    s.add_argument("--quiet", action="store_true", help="--video: no progress bar")
    s.set_defaults(func=_cmd_show)
    m = sub.add_parser(
        "summary", help="JSON: sequences per split, kind and family, object motion, noise, timings"
    )
    m.add_argument("dir", help="dataset directory")
    m.set_defaults(func=_cmd_summary)
