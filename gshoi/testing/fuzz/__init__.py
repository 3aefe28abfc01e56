"""Fuzzing gshoi's file loaders: mutators, a per-input runner and its outcome checks.

A loader is a :class:`Target`: a name, a function that loads a path, the valid files it
starts from (its *seeds*, :class:`Sample`) and a validator of what a successful load
returned. :func:`generate` derives inputs from the seeds with the mutators below (a
seeded ``numpy`` generator: the same seed gives the same inputs) and :func:`run_target`
loads each one and classifies it (:func:`run_one`):

* ``ok``: the loader returned and the validator accepted the result (finite, well-formed);
* ``refused``: the loader raised a :class:`~gshoi.errors.GshoiError` whose message names
  the file (and the field the mutation touched, when the mutator knows it) and never
  advises unsafe loading (:data:`BANNED_PHRASES`);
* ``failure``: anything else: another exception type, a bad message, a rejected result,
  a timeout (each input has a time budget, enforced with ``SIGALRM`` where possible and
  measured always), a numpy ``RuntimeWarning`` (overflow, invalid value) or an allocation
  beyond what the file's size justifies: the peak of ``tracemalloc`` (numpy and Python
  objects) and of the resident set (``VmHWM``, torch's allocations too) above
  ``max(alloc_floor, alloc_factor × file bytes)``.

Mutators work on bytes (truncation, bit flips, spliced and interesting integers, an empty
file) and, by file suffix, on structure: ``.npz``/``.npy`` members (dtypes, shapes, NaN/Inf/
1e30, object arrays, headers that lie, zip bombs), PLY headers and values, JSON and YAML
trees (wrong types, absurd numbers, deep nesting, alias bombs), pickles (MANO dicts, shared
references, forbidden globals) and safetensors headers. Structured mutations record the
field they touched; a refusal of such an input must name that field.

The package is ``base`` (samples, targets, outcomes, checks), ``mutators`` (bytes, JSON/YAML
trees), ``formats`` (npz/npy, PLY, pickles, safetensors) and ``runner`` (generation, the guarded
per-input run). It is part of the core: it imports neither ``sim`` nor ``hardware`` (their loaders
are wired as targets by their tests and by ``bench/reliability_loaders.py``) and no test
framework. The core's own targets are in :mod:`gshoi.testing.fuzz_targets`.
"""

from gshoi.testing.fuzz.base import (
    BANNED_PHRASES,
    MAX_MESSAGE,
    Outcome,
    Sample,
    Target,
    check_message,
    finite_tree,
)
from gshoi.testing.fuzz.formats import FORMAT_MUTATORS, bomb_archive, lying_header, npy_bytes, npz_bytes
from gshoi.testing.fuzz.mutators import BYTE_MUTATORS, mutate_tree
from gshoi.testing.fuzz.runner import (
    FuzzTimeout,
    assert_clean,
    environ_int,
    file_seeds,
    generate,
    run_one,
    run_target,
    summarize,
)

__all__ = [
    "BANNED_PHRASES",
    "BYTE_MUTATORS",
    "FORMAT_MUTATORS",
    "MAX_MESSAGE",
    "FuzzTimeout",
    "Outcome",
    "Sample",
    "Target",
    "assert_clean",
    "bomb_archive",
    "check_message",
    "environ_int",
    "file_seeds",
    "finite_tree",
    "generate",
    "lying_header",
    "mutate_tree",
    "npy_bytes",
    "npz_bytes",
    "run_one",
    "run_target",
    "summarize",
]
