"""Object specs: the one text syntax every command and library entry uses to name an object.

An object spec is one of

* ``shape:NAME``: a basic shape of :mod:`gshoi.data.shapes` (``shape:cylinder``),
* ``FAMILY-NNNN``: a procedural family instance, the dataset object id (``mug-0003`` is
  ``make_object("mug", 3)``),
* a path to a mesh file (obj, ply, stl, glb/gltf, off), read by
  :func:`gshoi.data.user_mesh.load_user_mesh` with its repair policy.

:func:`parse_object_spec` turns text into an :class:`ObjectSpec` (syntax only, nothing is
read); :func:`load_object_mesh` builds or reads the mesh. A bare shape name (``cylinder``)
is still accepted for one release, with a logged deprecation warning naming the new spelling.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from gshoi.errors import GshoiError

if TYPE_CHECKING:
    import trimesh

# Only the standard library at import time: CLI registration uses SPEC_HELP and add_repair_option.
log = logging.getLogger(__name__)

ObjectKind = Literal["shape", "family", "file"]
SHAPE_PREFIX = "shape:"
#: One line for ``--help`` texts of arguments that take an object spec.
SPEC_HELP = "shape:NAME (e.g. shape:cylinder), a procedural instance FAMILY-NNNN (mug-0003) or a mesh file"


class ObjectSpecError(GshoiError):
    """Text that is not an object spec; the message lists the accepted forms and names."""


def spec_forms() -> str:
    """The accepted forms with the known names, for error messages."""
    from gshoi.data.families import FAMILIES
    from gshoi.data.shapes import BASIC_SHAPES
    from gshoi.data.user_mesh import MESH_SUFFIXES

    return (
        "an object is one of:\n"
        f"  shape:NAME    a basic shape; NAME in {', '.join(BASIC_SHAPES)}\n"
        f"  FAMILY-NNNN   a procedural instance, e.g. mug-0003; FAMILY in {', '.join(sorted(FAMILIES))}\n"
        f"  PATH          a mesh file ({' '.join(MESH_SUFFIXES)})"
    )


@dataclass(frozen=True)
class ObjectSpec:
    """A parsed object spec.

    ``name`` is the shape name, the family name or (files) a short name of the file: its
    stem, or its folder's name for a dataset's ``objects/<id>/mesh.obj``. ``seed`` is set
    for family instances only, ``path`` for files only.
    """

    kind: ObjectKind
    name: str
    seed: int | None = None
    path: Path | None = None

    @property
    def label(self) -> str:
        """Short name for logs, caches and pose tracks: ``cylinder``, ``mug-0003`` or the file's name."""
        from gshoi.data.families import object_id

        return object_id(self.name, self.seed or 0) if self.kind == "family" else self.name

    def __str__(self) -> str:
        """The canonical spelling, which parses back to this spec."""
        if self.kind == "shape":
            return SHAPE_PREFIX + self.name
        if self.kind == "family":
            return self.label
        return str(self.path)


def _file_spec(path: Path) -> ObjectSpec:
    name = path.stem
    if name == "mesh":  # a dataset's objects/<id>/mesh.obj is named after its folder
        name = path.absolute().parent.name or name
    return ObjectSpec("file", name, path=path)


def _looks_like_path(text: str) -> bool:
    """A separator or a file suffix (``cup.obj``, ``./cup``): meant as a file, whether or not it exists."""
    return "/" in text or "\\" in text or Path(text).suffix != "" or text in (".", "..")


def parse_object_spec(text: str | Path) -> ObjectSpec:
    """Parse an object spec (see the module docstring); raises :class:`ObjectSpecError` if it is none.

    Only the syntax is checked (and that named shapes and families exist); a file is not
    opened here, so a missing file is reported by :func:`load_object_mesh`. A
    :class:`~pathlib.Path` is always a file; so is text with a ``/`` or a file suffix.
    """
    from gshoi.data.families import FAMILIES, OBJECT_ID_PATTERN, object_id, parse_object_id
    from gshoi.data.shapes import BASIC_SHAPES

    if isinstance(text, Path):
        return _file_spec(text)
    if not isinstance(text, str) or not text:
        raise ObjectSpecError(f"empty or non-text object spec {text!r}; {spec_forms()}")
    if text.startswith(SHAPE_PREFIX):
        name = text[len(SHAPE_PREFIX) :]
        if name not in BASIC_SHAPES:
            raise ObjectSpecError(f"unknown shape {name!r} in {text!r}; {spec_forms()}")
        return ObjectSpec("shape", name)
    if _looks_like_path(text):
        return _file_spec(Path(text))
    m = OBJECT_ID_PATTERN.fullmatch(text)
    if m is not None:
        try:
            family, seed = parse_object_id(text)
        except GshoiError:
            msg = f"unknown object family {m.group(1)!r} in {text!r}; {spec_forms()}"
            raise ObjectSpecError(msg) from None
        return ObjectSpec("family", family, seed=seed)
    if text in BASIC_SHAPES:
        log.warning(
            "object spec %r is deprecated and will stop working in the next release; write %r",
            text,
            SHAPE_PREFIX + text,
        )
        return ObjectSpec("shape", text)
    if Path(text).is_file():  # a mesh file without a suffix: load_user_mesh names the accepted types
        return _file_spec(Path(text))
    hint = f" (did you mean {object_id(text, 0)!r}?)" if text in FAMILIES else ""
    raise ObjectSpecError(f"unknown object {text!r}{hint}; {spec_forms()}")


def load_object_mesh(
    spec: str | Path | ObjectSpec,
    *,
    repair: str = "fix",
    rescale: str | float | None = None,
    place: bool = False,
) -> trimesh.Trimesh:
    """The mesh an object spec names: a basic shape, a procedural instance or a user mesh file.

    Shapes come from :func:`~gshoi.data.shapes.make_shape`, instances from
    :func:`~gshoi.data.families.make_object` (bit for bit the same mesh). Files go through
    :func:`~gshoi.data.user_mesh.load_user_mesh` with ``repair`` and ``rescale``; they keep
    their own frame unless ``place`` (pose tracks and Gaussians made for a file stay valid).
    """
    from gshoi.data.families import make_object
    from gshoi.data.shapes import make_shape
    from gshoi.data.user_mesh import REPAIR_MODES, load_user_mesh

    if repair not in REPAIR_MODES:
        raise GshoiError(f"repair must be one of {REPAIR_MODES}, got {repair!r}")
    s = spec if isinstance(spec, ObjectSpec) else parse_object_spec(spec)
    if s.kind == "shape":
        return make_shape(s.name)
    if s.kind == "family":
        return make_object(s.name, s.seed or 0)
    return load_user_mesh(s.path, repair=repair, rescale=rescale, place=place)


def add_repair_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--repair`` (how a mesh file that is not a clean solid is treated) to a command."""
    parser.add_argument(
        "--repair",
        default="fix",
        help="mesh files that are not closed solids: none (refuse), fix (cap holes, fix normals; "
        "default) or remesh (voxel-remesh when fixing is not enough)",
    )


__all__ = [
    "SPEC_HELP",
    "ObjectKind",
    "ObjectSpec",
    "ObjectSpecError",
    "add_repair_option",
    "load_object_mesh",
    "parse_object_spec",
    "spec_forms",
]
