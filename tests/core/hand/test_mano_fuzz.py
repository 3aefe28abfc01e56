"""MANO model pickles from elsewhere (ManoHand over the restricted unpickler): fuzzed and crafted
pickles load as valid hands or are refused naming the file (and key), with no code run, no hang
and no allocation beyond the file's size."""

from __future__ import annotations

import pickle
import time
import tracemalloc

import numpy as np
import pytest
import scipy.sparse
from synthetic_mano import make_model, mirror_model, write

from gshoi.errors import FileFormatError, UnsafePickleError
from gshoi.hand.mano import ManoHand
from gshoi.hand.safe_pickle import safe_loads_pickle
from gshoi.testing import fuzz
from gshoi.testing.fuzz_targets import mano_target

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def model() -> dict:
    return make_model(0)


def test_fuzzed_mano_pickles_load_or_are_refused_by_name(model):
    fuzz.assert_clean(mano_target([model, mirror_model(model)]), 100, seed=0)


def _refused(tmp_path, obj_or_bytes, match, name="MANO_RIGHT.pkl"):
    path = tmp_path / name
    path.write_bytes(
        obj_or_bytes if isinstance(obj_or_bytes, bytes) else pickle.dumps(obj_or_bytes, protocol=2)
    )
    tracemalloc.start()
    t = time.perf_counter()
    try:
        with pytest.raises(FileFormatError, match=match) as e:
            ManoHand(path)
        assert tracemalloc.get_traced_memory()[1] < max(64 << 20, 50 * path.stat().st_size)
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - t < 2.0
    return e.value


def test_a_shared_reference_bomb_is_refused_quickly(tmp_path, model):
    x = [0.0]
    for _ in range(45):
        x = [x, x]  # 2^45 leaves in ~50 pickled lists
    _refused(tmp_path, {**model, "bs_style": x}, r"MANO_RIGHT\.pkl: bs_style.*expand it to more than")


def test_cycles_and_deep_nesting_are_refused(tmp_path, model):
    loop: list = []
    loop.append(loop)
    _refused(
        tmp_path, {**model, "J": loop}, r"MANO_RIGHT\.pkl: J\[0\]: the pickle holds a container that contains"
    )
    deep = b"\x80\x02" + b"]" * 5000 + b"a" * 4999 + b"."
    _refused(tmp_path, deep, r"nests containers more than 100 levels deep")


@pytest.mark.parametrize("shape", [(10**6, 10**6), (16, 10**7), (16, 777)])
def test_sparse_matrices_are_densified_only_at_the_expected_shape(tmp_path, model, shape):
    bad = {**model, "J_regressor": scipy.sparse.csc_matrix(shape)}
    _refused(
        tmp_path,
        bad,
        rf"'J_regressor' is a sparse matrix of shape \({shape[0]}, {shape[1]}\), expected \(16, 778\)",
    )


@pytest.mark.parametrize("fmt", ["csc", "csr", "coo"])
def test_sparse_matrices_with_indices_out_of_bounds_are_refused_not_densified(tmp_path, model, fmt):
    """scipy's dense conversion does not bounds-check: such a file used to crash the process."""
    m = getattr(scipy.sparse, f"{fmt}_matrix")(model["J_regressor"], copy=True)
    (m.row if fmt == "coo" else m.indices)[3] = 10**8
    _refused(
        tmp_path, {**model, "J_regressor": m}, r"MANO_RIGHT\.pkl: 'J_regressor' is a broken sparse matrix"
    )


def test_a_corrupt_length_field_is_refused_before_allocating(tmp_path, model):
    data = bytearray(pickle.dumps(model, protocol=2))
    i = data.index(b"X")  # the first BINUNICODE: 4-byte length follows
    data[i + 1 : i + 5] = (2**31).to_bytes(4, "little")
    _refused(tmp_path, bytes(data), r"MANO_RIGHT\.pkl is truncated or not a valid pickle")


def test_forbidden_globals_are_still_refused(tmp_path):
    with pytest.raises(UnsafePickleError, match=r"refused to load os\.system"):
        safe_loads_pickle(b"cos\nsystem\n(S'true'\ntR.", "evil.pkl")
    with pytest.raises(FileFormatError):  # bytes(n) would allocate n bytes
        safe_loads_pickle(b"\x80\x02c__builtin__\nbytes\nJ\x00\x00\x00\x7fK\x01\x86R.", "b.pkl")


def test_empty_arrays_pickled_with_protocol_2_are_read_and_refused_by_key(tmp_path, model):
    assert safe_loads_pickle(pickle.dumps({"a": np.zeros((0, 3))}, protocol=2))["a"].shape == (0, 3)
    err = _refused(tmp_path, {**model, "f": np.zeros((0, 3))}, r"MANO_RIGHT\.pkl: 'f' has shape \(0, 3\)")
    assert not isinstance(err, UnsafePickleError)


def test_a_valid_model_file_still_loads(tmp_path, model):
    hand = ManoHand(write(tmp_path / "MANO_RIGHT.pkl", model))
    assert hand.side == "right" and hand.num_vertices == 778


def test_a_degenerate_rest_skeleton_is_refused_without_warnings(tmp_path, model):
    import warnings

    bad = {**model, "J_regressor": model["J_regressor"].toarray().astype(np.int8)}  # rounds to all zeros
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _refused(tmp_path, bad, r"MANO_RIGHT\.pkl: the rest skeleton given by 'J_regressor' and 'v_template'")
