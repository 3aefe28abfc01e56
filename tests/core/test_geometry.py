"""gshoi.geometry against independent references: scipy, hand-built matrices, geometry.

Every expectation is computed outside the function under test (scipy's Rotation, explicit
elementary rotations, closed-form derivatives, or plain homogeneous algebra).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from gshoi.geometry import (
    axis_angle_to_matrix,
    axis_angle_to_quaternion,
    euler_to_matrix,
    look_at,
    matrix_to_axis_angle,
    matrix_to_euler,
    matrix_to_quaternion,
    quaternion_multiply,
    quaternion_to_axis_angle,
    quaternion_to_matrix,
    rigid,
    rigid_inverse,
    transform_points,
)

F64 = torch.float64
CONVENTIONS = ["".join(p) for p in itertools.permutations("XYZ")]


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=F64)


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rotvecs(rng: np.random.Generator) -> np.ndarray:
    """Random rotation vectors with angles spread over [0, π] plus edge cases."""
    n = 64
    axes = _unit(rng, n + 9)
    angles = np.concatenate(
        [
            rng.uniform(0.0, math.pi, size=n),
            [0.0, 1e-12, 1e-8, 1e-6, 0.99e-4, 1.01e-4, 1e-3, math.pi - 1e-6, math.pi],
        ]
    )
    return axes * angles[:, None]


def _wxyz_from_scipy(r: Rotation) -> np.ndarray:
    xyzw = r.as_quat()
    return np.concatenate([xyzw[..., 3:], xyzw[..., :3]], axis=-1)


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    return np.concatenate([q_wxyz[..., 1:], q_wxyz[..., :1]], axis=-1)


def _assert_rotation(R: torch.Tensor, atol: float = 1e-10) -> None:
    assert torch.isfinite(R).all()
    eye = torch.eye(3, dtype=R.dtype).expand_as(R)
    torch.testing.assert_close(R @ R.transpose(-1, -2), eye, atol=atol, rtol=0)
    torch.testing.assert_close(
        torch.linalg.det(R), torch.ones(R.shape[:-2], dtype=R.dtype), atol=atol, rtol=0
    )


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


_ELEMENTARY = {"X": _rot_x, "Y": _rot_y, "Z": _rot_z}


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]], dtype=np.float64)


# --------------------------------------------------------------------------------------
# axis-angle ⇄ matrix
# --------------------------------------------------------------------------------------


def test_axis_angle_to_matrix_matches_scipy():
    rng = np.random.default_rng(0)
    rv = _rotvecs(rng)
    R = axis_angle_to_matrix(_t(rv))
    assert R.shape == (rv.shape[0], 3, 3)
    assert R.dtype == F64
    torch.testing.assert_close(R, _t(Rotation.from_rotvec(rv).as_matrix()), atol=1e-12, rtol=0)
    _assert_rotation(R)


def test_axis_angle_to_matrix_zero_is_identity_and_batches():
    R = axis_angle_to_matrix(torch.zeros(2, 5, 3, dtype=F64))
    assert R.shape == (2, 5, 3, 3)
    torch.testing.assert_close(R, torch.eye(3, dtype=F64).expand(2, 5, 3, 3), atol=0, rtol=0)
    rng = np.random.default_rng(1)
    rv = rng.normal(size=(2, 4, 3))
    R = axis_angle_to_matrix(_t(rv))
    expected = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(2, 4, 3, 3)
    torch.testing.assert_close(R, _t(expected), atol=1e-12, rtol=0)


def test_axis_angle_to_matrix_float32():
    rng = np.random.default_rng(2)
    rv = _rotvecs(rng)
    R = axis_angle_to_matrix(torch.as_tensor(rv, dtype=torch.float32))
    assert R.dtype == torch.float32
    expected = torch.as_tensor(Rotation.from_rotvec(rv).as_matrix(), dtype=torch.float32)
    torch.testing.assert_close(R, expected, atol=1e-5, rtol=0)


def test_matrix_to_axis_angle_round_trip():
    rng = np.random.default_rng(3)
    n = 200
    axes = _unit(rng, n + 6)
    angles = np.concatenate(
        [rng.uniform(0.0, math.pi - 1e-3, size=n), [0.0, 1e-9, 1e-6, 1e-4, 1e-2, math.pi - 1e-3]]
    )
    aa = _t(axes * angles[:, None])
    back = matrix_to_axis_angle(axis_angle_to_matrix(aa))
    torch.testing.assert_close(back, aa, atol=1e-9, rtol=0)
    # Angle stays in [0, π].
    assert (back.norm(dim=-1) <= math.pi + 1e-12).all()


def test_matrix_to_axis_angle_near_pi_same_rotation():
    rng = np.random.default_rng(4)
    axes = _unit(rng, 50)
    angles = np.concatenate([np.full(25, math.pi), rng.uniform(math.pi - 1e-3, math.pi, 25)])
    # Also the coordinate axes at exactly π (each Shepperd branch).
    axes = np.concatenate([axes, np.eye(3), -np.eye(3)])
    angles = np.concatenate([angles, np.full(6, math.pi)])
    rv = axes * angles[:, None]
    R_ref = Rotation.from_rotvec(rv).as_matrix()
    aa = matrix_to_axis_angle(_t(R_ref))
    assert torch.isfinite(aa).all()
    assert (aa.norm(dim=-1) <= math.pi + 1e-9).all()
    torch.testing.assert_close(_t(Rotation.from_rotvec(aa.numpy()).as_matrix()), _t(R_ref), atol=1e-9, rtol=0)
    torch.testing.assert_close(axis_angle_to_matrix(aa), _t(R_ref), atol=1e-9, rtol=0)


def test_matrix_to_axis_angle_matches_scipy_on_random_matrices():
    r = Rotation.random(100, random_state=5)
    aa = matrix_to_axis_angle(_t(r.as_matrix()))
    # scipy's as_rotvec also returns angles in [0, π]; away from π the vectors agree.
    ref = r.as_rotvec()
    keep = np.linalg.norm(ref, axis=-1) < math.pi - 1e-3
    torch.testing.assert_close(aa[keep], _t(ref[keep]), atol=1e-10, rtol=0)


# --------------------------------------------------------------------------------------
# quaternions
# --------------------------------------------------------------------------------------


def test_quaternion_to_matrix_matches_scipy():
    r = Rotation.random(100, random_state=6)
    q = _wxyz_from_scipy(r)
    R = quaternion_to_matrix(_t(q))
    torch.testing.assert_close(R, _t(r.as_matrix()), atol=1e-12, rtol=0)
    # q and −q are the same rotation; scale does not matter (normalised inside).
    torch.testing.assert_close(quaternion_to_matrix(_t(-q)), R, atol=1e-12, rtol=0)
    torch.testing.assert_close(quaternion_to_matrix(_t(3.7 * q)), R, atol=1e-12, rtol=0)
    _assert_rotation(R)


def test_matrix_to_quaternion_matches_scipy_up_to_sign():
    r = Rotation.random(200, random_state=7)
    # Add rotations by π about coordinate axes and random axes (w = 0: all branches).
    special = Rotation.from_rotvec(np.concatenate([np.eye(3), _unit(np.random.default_rng(8), 5)]) * math.pi)
    r = Rotation.concatenate([r, special, Rotation.identity()])
    q = matrix_to_quaternion(_t(r.as_matrix()))
    ref = _t(_wxyz_from_scipy(r))
    # Unit norm, w ≥ 0.
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(len(r), dtype=F64), atol=1e-12, rtol=0)
    assert (q[:, 0] >= 0).all()
    # Equal to scipy's up to sign: |<q, ref>| = 1.
    dots = (q * ref).sum(-1).abs()
    torch.testing.assert_close(dots, torch.ones_like(dots), atol=1e-10, rtol=0)
    # Where w is clearly positive the sign is fixed.
    ref_pos = torch.where(ref[:, :1] < 0, -ref, ref)
    keep = ref_pos[:, 0] > 1e-6
    torch.testing.assert_close(q[keep], ref_pos[keep], atol=1e-10, rtol=0)


def test_quaternion_matrix_round_trip():
    rng = np.random.default_rng(9)
    q = rng.normal(size=(100, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    back = matrix_to_quaternion(quaternion_to_matrix(_t(q)))
    q_pos = np.where(q[:, :1] < 0, -q, q)
    torch.testing.assert_close(back, _t(q_pos), atol=1e-10, rtol=0)


def test_quaternion_to_axis_angle_matches_scipy():
    r = Rotation.random(100, random_state=10)
    q = _wxyz_from_scipy(r)
    ref = r.as_rotvec()
    for sign in (1.0, -1.0):
        aa = quaternion_to_axis_angle(_t(sign * q))
        torch.testing.assert_close(aa, _t(ref), atol=1e-10, rtol=0)
    # Non-unit quaternions are normalised.
    torch.testing.assert_close(quaternion_to_axis_angle(_t(0.3 * q)), _t(ref), atol=1e-10, rtol=0)


def test_quaternion_to_axis_angle_small_and_identity():
    rng = np.random.default_rng(11)
    axes = _unit(rng, 6)
    angles = np.array([0.0, 1e-12, 1e-8, 1e-5, 1e-4, 2e-4])
    rv = axes * angles[:, None]
    q = _wxyz_from_scipy(Rotation.from_rotvec(rv))
    aa = quaternion_to_axis_angle(_t(q))
    torch.testing.assert_close(aa, _t(rv), atol=1e-14, rtol=1e-9)
    ident = quaternion_to_axis_angle(torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64))
    torch.testing.assert_close(ident, torch.zeros(3, dtype=F64), atol=0, rtol=0)


def test_quaternion_to_axis_angle_at_pi_same_rotation():
    rng = np.random.default_rng(12)
    axes = _unit(rng, 10)
    q = np.concatenate([np.zeros((10, 1)), axes], axis=-1)  # w = 0: angle π
    aa = quaternion_to_axis_angle(_t(q))
    torch.testing.assert_close(aa.norm(dim=-1), torch.full((10,), math.pi, dtype=F64))
    torch.testing.assert_close(
        _t(Rotation.from_rotvec(aa.numpy()).as_matrix()),
        _t(Rotation.from_quat(_xyzw(q)).as_matrix()),
        atol=1e-12,
        rtol=0,
    )


def test_axis_angle_to_quaternion_matches_scipy():
    rng = np.random.default_rng(13)
    rv = _rotvecs(rng)
    q = axis_angle_to_quaternion(_t(rv))
    ref = _wxyz_from_scipy(Rotation.from_rotvec(rv))
    # For angles in [0, π] the natural quaternion has w = cos(θ/2) ≥ 0: compare up to sign.
    dots = (q * _t(ref)).sum(-1).abs()
    torch.testing.assert_close(dots, torch.ones_like(dots), atol=1e-12, rtol=0)
    # Exact form: (cos θ/2, sin θ/2 · axis).
    theta = np.linalg.norm(rv, axis=-1)
    torch.testing.assert_close(q[:, 0], _t(np.cos(theta / 2)), atol=1e-14, rtol=0)
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(len(rv), dtype=F64), atol=1e-12, rtol=0)
    torch.testing.assert_close(quaternion_to_matrix(q), axis_angle_to_matrix(_t(rv)), atol=1e-12, rtol=0)


def test_axis_angle_to_quaternion_beyond_pi():
    # Angles > π are valid rotation vectors too (w becomes negative).
    rng = np.random.default_rng(14)
    rv = _unit(rng, 20) * rng.uniform(math.pi, 3 * math.pi, size=(20, 1))
    q = axis_angle_to_quaternion(_t(rv))
    torch.testing.assert_close(
        quaternion_to_matrix(q), _t(Rotation.from_rotvec(rv).as_matrix()), atol=1e-12, rtol=0
    )


def test_quaternion_multiply_matches_scipy_composition():
    a = Rotation.random(50, random_state=15)
    b = Rotation.random(50, random_state=16)
    qa, qb = _t(_wxyz_from_scipy(a)), _t(_wxyz_from_scipy(b))
    ab = quaternion_multiply(qa, qb)
    ref = _t(_wxyz_from_scipy(a * b))
    dots = (ab * ref).sum(-1).abs()
    torch.testing.assert_close(dots, torch.ones_like(dots), atol=1e-12, rtol=0)
    # Composition of matrices: R(a ⊗ b) = R(a) @ R(b).
    torch.testing.assert_close(
        quaternion_to_matrix(ab), _t(a.as_matrix() @ b.as_matrix()), atol=1e-12, rtol=0
    )
    # Identity and inverse (conjugate).
    one = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64)
    torch.testing.assert_close(quaternion_multiply(one.expand_as(qa), qa), qa, atol=0, rtol=0)
    conj = qa * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=F64)
    torch.testing.assert_close(quaternion_multiply(qa, conj), one.expand_as(qa), atol=1e-12, rtol=0)


def test_quaternion_multiply_broadcasts():
    a = Rotation.random(3, random_state=17)
    b = Rotation.random(4, random_state=18)
    qa = _t(_wxyz_from_scipy(a))[:, None, :]  # [3, 1, 4]
    qb = _t(_wxyz_from_scipy(b))[None, :, :]  # [1, 4, 4]
    ab = quaternion_multiply(qa, qb)
    assert ab.shape == (3, 4, 4)
    ref = np.einsum("aij,bjk->abik", a.as_matrix(), b.as_matrix())
    torch.testing.assert_close(quaternion_to_matrix(ab), _t(ref), atol=1e-12, rtol=0)


# --------------------------------------------------------------------------------------
# Euler angles
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_euler_to_matrix_is_product_of_elementary_rotations(convention):
    rng = np.random.default_rng(19)
    angles = rng.uniform(-math.pi, math.pi, size=(20, 3))
    R = euler_to_matrix(_t(angles), convention)
    expected = np.stack(
        [
            _ELEMENTARY[convention[0]](a) @ _ELEMENTARY[convention[1]](b) @ _ELEMENTARY[convention[2]](c)
            for a, b, c in angles
        ]
    )
    torch.testing.assert_close(R, _t(expected), atol=1e-12, rtol=0)
    # scipy: uppercase sequence = intrinsic.
    scipy_R = Rotation.from_euler(convention, angles).as_matrix()
    torch.testing.assert_close(R, _t(scipy_R), atol=1e-12, rtol=0)
    _assert_rotation(R)


def test_euler_default_is_xyz_and_batches():
    rng = np.random.default_rng(20)
    angles = rng.uniform(-1, 1, size=(2, 3, 3))
    R = euler_to_matrix(_t(angles))
    assert R.shape == (2, 3, 3, 3)
    ref = Rotation.from_euler("XYZ", angles.reshape(-1, 3)).as_matrix().reshape(2, 3, 3, 3)
    torch.testing.assert_close(R, _t(ref), atol=1e-12, rtol=0)
    # Intrinsic, not extrinsic: differs from scipy's lowercase (extrinsic) for generic angles.
    ext = Rotation.from_euler("xyz", angles.reshape(-1, 3)).as_matrix().reshape(2, 3, 3, 3)
    assert not np.allclose(R.numpy(), ext)


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_matrix_to_euler_round_trip(convention):
    rng = np.random.default_rng(21)
    n = 100
    lim = math.pi / 2 - 0.05
    angles = np.stack(
        [
            rng.uniform(-math.pi + 1e-3, math.pi - 1e-3, n),
            rng.uniform(-lim, lim, n),
            rng.uniform(-math.pi + 1e-3, math.pi - 1e-3, n),
        ],
        -1,
    )
    R_ref = Rotation.from_euler(convention, angles).as_matrix()
    back = matrix_to_euler(_t(R_ref), convention)
    torch.testing.assert_close(back, _t(angles), atol=1e-9, rtol=0)
    # And matches scipy's own decomposition (same ranges away from lock).
    torch.testing.assert_close(back, _t(Rotation.from_matrix(R_ref).as_euler(convention)), atol=1e-9, rtol=0)


@pytest.mark.parametrize("convention", CONVENTIONS)
@pytest.mark.parametrize("middle", [math.pi / 2, -math.pi / 2])
def test_matrix_to_euler_gimbal_lock_reproduces_matrix(convention, middle):
    rng = np.random.default_rng(22)
    n = 20
    angles = np.stack(
        [rng.uniform(-math.pi, math.pi, n), np.full(n, middle), rng.uniform(-math.pi, math.pi, n)],
        -1,
    )
    R_ref = _t(Rotation.from_euler(convention, angles).as_matrix())
    back = matrix_to_euler(R_ref, convention)
    assert torch.isfinite(back).all()
    torch.testing.assert_close(back[:, 1], torch.full((n,), middle, dtype=F64), atol=1e-6, rtol=0)
    R_back = _t(Rotation.from_euler(convention, back.numpy()).as_matrix())
    torch.testing.assert_close(R_back, R_ref, atol=1e-9, rtol=0)
    torch.testing.assert_close(euler_to_matrix(back, convention), R_ref, atol=1e-9, rtol=0)


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_matrix_to_euler_precise_near_lock(convention):
    # Close to ±π/2 the middle angle keeps full float64 precision (asin would lose half).
    rng = np.random.default_rng(35)
    n = 20
    for delta in (1e-3, 1e-4, 1e-5):
        for sign in (1.0, -1.0):
            middle = sign * (math.pi / 2 - delta)
            angles = np.stack([rng.uniform(-3, 3, n), np.full(n, middle), rng.uniform(-3, 3, n)], -1)
            R_ref = _t(Rotation.from_euler(convention, angles).as_matrix())
            back = matrix_to_euler(R_ref, convention)
            torch.testing.assert_close(back, _t(angles), atol=1e-9, rtol=0)
            torch.testing.assert_close(back[:, 1], torch.full((n,), middle, dtype=F64), atol=1e-13, rtol=0)
            torch.testing.assert_close(euler_to_matrix(back, convention), R_ref, atol=1e-10, rtol=0)


@pytest.mark.parametrize("bad", ["XYX", "ZXZ", "xyz", "XY", "XYZW", "ABC", ""])
def test_invalid_convention_raises(bad):
    angles = torch.zeros(3, dtype=F64)
    with pytest.raises(ValueError):
        euler_to_matrix(angles, bad)
    with pytest.raises(ValueError):
        matrix_to_euler(torch.eye(3, dtype=F64), bad)


# --------------------------------------------------------------------------------------
# Gradients
# --------------------------------------------------------------------------------------


def test_axis_angle_to_matrix_gradcheck_random():
    gen = torch.Generator().manual_seed(23)
    aa = torch.randn(6, 3, dtype=F64, generator=gen).requires_grad_(True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (aa,))


@pytest.mark.parametrize("scale", [0.0, 1e-7])
def test_axis_angle_to_matrix_gradcheck_at_zero_and_tiny(scale):
    direction = torch.tensor([[0.3, -0.5, 0.8]], dtype=F64)
    aa = (scale * direction / direction.norm()).requires_grad_(True)
    assert torch.autograd.gradcheck(axis_angle_to_matrix, (aa,))
    jac = torch.autograd.functional.jacobian(axis_angle_to_matrix, aa.detach())  # [1,3,3,1,3]
    assert torch.isfinite(jac).all()
    # dR/daa_i at 0 is the skew generator [e_i]_× (and to O(|aa|) next to it).
    for i in range(3):
        expected = _t(_skew(np.eye(3)[i]))
        torch.testing.assert_close(jac[0, :, :, 0, i], expected, atol=1e-6, rtol=0)


def test_axis_angle_to_matrix_grad_just_above_taylor_switch():
    for angle in (0.99e-4, 1.01e-4, 1e-3):
        aa = torch.tensor([[angle, 0.0, 0.0]], dtype=F64, requires_grad=True)
        assert torch.autograd.gradcheck(axis_angle_to_matrix, (aa,))


def test_matrix_to_axis_angle_gradient_at_identity():
    R = torch.eye(3, dtype=F64).requires_grad_(True)
    aa = matrix_to_axis_angle(R)
    for i in range(3):
        (g,) = torch.autograd.grad(aa[i], R, retain_graph=True)
        assert torch.isfinite(g).all()
    # Chain through the exponential map: d log(exp(v)) / dv at v = 0 is the identity.
    jac = torch.autograd.functional.jacobian(
        lambda v: matrix_to_axis_angle(axis_angle_to_matrix(v)), torch.zeros(3, dtype=F64)
    )
    assert torch.isfinite(jac).all()
    torch.testing.assert_close(jac, torch.eye(3, dtype=F64), atol=1e-9, rtol=0)


def test_matrix_to_axis_angle_gradcheck_random():
    gen = torch.Generator().manual_seed(24)
    v = (torch.randn(5, 3, dtype=F64, generator=gen) * 0.8).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: matrix_to_axis_angle(axis_angle_to_matrix(x)), (v,))


@pytest.mark.parametrize("convention", ["XYZ", "ZYX", "YXZ"])
def test_euler_gradcheck_away_from_lock(convention):
    gen = torch.Generator().manual_seed(25)
    angles = (torch.rand(4, 3, dtype=F64, generator=gen) - 0.5) * 2.0  # |middle| < 1
    angles = angles.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a: euler_to_matrix(a, convention), (angles,))
    R = euler_to_matrix(angles.detach(), convention).requires_grad_(True)
    # Perturbing R off SO(3) is fine for gradcheck: the formulas are smooth there too.
    assert torch.autograd.gradcheck(lambda m: matrix_to_euler(m, convention), (R,))
    # Composition is the identity map in angle space.
    jac = torch.autograd.functional.jacobian(
        lambda a: matrix_to_euler(euler_to_matrix(a, convention), convention), angles.detach()[0]
    )
    torch.testing.assert_close(jac, torch.eye(3, dtype=F64), atol=1e-9, rtol=0)


def test_quaternion_to_axis_angle_gradient_at_identity():
    q = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64, requires_grad=True)
    jac = torch.autograd.functional.jacobian(quaternion_to_axis_angle, q.detach())
    assert torch.isfinite(jac).all()
    # aa ≈ 2·xyz / |q| for small rotations: d aa / d(x, y, z) = 2·I, d aa / dw = 0.
    torch.testing.assert_close(jac[:, 1:], 2.0 * torch.eye(3, dtype=F64), atol=1e-9, rtol=0)
    torch.testing.assert_close(jac[:, 0], torch.zeros(3, dtype=F64), atol=1e-9, rtol=0)
    assert torch.autograd.gradcheck(quaternion_to_axis_angle, (q.unsqueeze(0),))


def test_axis_angle_to_quaternion_gradcheck():
    gen = torch.Generator().manual_seed(26)
    aa = torch.cat([torch.randn(4, 3, dtype=F64, generator=gen), torch.zeros(1, 3, dtype=F64)])
    assert torch.autograd.gradcheck(axis_angle_to_quaternion, (aa.requires_grad_(True),))


# --------------------------------------------------------------------------------------
# look_at
# --------------------------------------------------------------------------------------


def _check_rigid(E: torch.Tensor) -> None:
    assert torch.isfinite(E).all()
    _assert_rotation(E[..., :3, :3], atol=1e-10)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=E.dtype).expand(E.shape[:-2] + (4,))
    torch.testing.assert_close(E[..., 3, :], bottom, atol=0, rtol=0)


def test_look_at_maps_eye_and_target():
    rng = np.random.default_rng(27)
    eye = _t(rng.normal(size=(30, 3)) * 2)
    target = _t(rng.normal(size=(30, 3)))
    E = look_at(eye, target)
    assert E.shape == (30, 4, 4)
    _check_rigid(E)
    cam_eye = transform_points(E, eye[:, None, :])[:, 0]
    torch.testing.assert_close(cam_eye, torch.zeros_like(cam_eye), atol=1e-12, rtol=0)
    cam_target = transform_points(E, target[:, None, :])[:, 0]
    d = (target - eye).norm(dim=-1)
    expected = torch.stack([torch.zeros_like(d), torch.zeros_like(d), d], -1)
    torch.testing.assert_close(cam_target, expected, atol=1e-12, rtol=0)


def test_look_at_world_up_is_image_up_and_right_handed():
    rng = np.random.default_rng(28)
    eye = _t(rng.normal(size=(30, 3)) * 3)
    target = _t(rng.normal(size=(30, 3)) * 0.1)
    for up in (None, _t([0.0, 0.0, 1.0]), _t([0.0, 1.0, 0.0])):
        E = look_at(eye, target, up)
        _check_rigid(E)
        up_world = _t([0.0, 0.0, 1.0]) if up is None else up
        # Rotate the direction (no translation): camera-frame up vector.
        up_cam = E[:, :3, :3] @ up_world
        assert (up_cam[:, 1] < 0).all()  # +y is down in the image
        assert up_cam[:, 0].abs().max() < 1e-12  # no roll: up has no image-x component
    # A concrete case: camera on −y looking at origin with z up.
    E = look_at(_t([0.0, -5.0, 0.0]), _t([0.0, 0.0, 0.0]))
    R = E[:3, :3]
    torch.testing.assert_close(R @ _t([0.0, 1.0, 0.0]), _t([0.0, 0.0, 1.0]))  # forward = +z
    torch.testing.assert_close(R @ _t([0.0, 0.0, 1.0]), _t([0.0, -1.0, 0.0]))  # up = −y
    torch.testing.assert_close(R @ _t([1.0, 0.0, 0.0]), _t([1.0, 0.0, 0.0]))  # right = +x


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_look_at_parallel_to_default_up(direction):
    eye = _t([0.5, -0.2, 3.0 * direction])
    target = _t([0.5, -0.2, 0.0])
    E = look_at(eye, target)
    _check_rigid(E)
    cam_target = transform_points(E, target[None])[0]
    torch.testing.assert_close(cam_target, _t([0.0, 0.0, 3.0]), atol=1e-12, rtol=0)
    cam_eye = transform_points(E, eye[None])[0]
    torch.testing.assert_close(cam_eye, torch.zeros(3, dtype=F64), atol=1e-12, rtol=0)


def test_look_at_batched_shapes_and_broadcast_target():
    rng = np.random.default_rng(29)
    eye = _t(rng.normal(size=(2, 3, 3)) + np.array([0.0, 0.0, 4.0]))
    target = torch.zeros(3, dtype=F64).expand(2, 3, 3)
    E = look_at(eye, target)
    assert E.shape == (2, 3, 4, 4)
    _check_rigid(E)
    flat = look_at(eye.reshape(-1, 3), target.reshape(-1, 3))
    torch.testing.assert_close(E.reshape(-1, 4, 4), flat, atol=0, rtol=0)
    # Each element equals the single-camera call.
    single = look_at(eye[1, 2], target[1, 2])
    assert single.shape == (4, 4)
    torch.testing.assert_close(E[1, 2], single, atol=1e-14, rtol=0)


# --------------------------------------------------------------------------------------
# rigid transforms
# --------------------------------------------------------------------------------------


def _random_rigid(rng: np.random.Generator, shape: tuple[int, ...]) -> torch.Tensor:
    n = int(np.prod(shape)) if shape else 1
    R = Rotation.random(n, random_state=int(rng.integers(1 << 30))).as_matrix()
    t = rng.normal(size=(n, 3))
    return rigid(_t(R.reshape(shape + (3, 3))), _t(t.reshape(shape + (3,))))


def test_rigid_layout():
    rng = np.random.default_rng(30)
    R = _t(Rotation.random(4, random_state=31).as_matrix())
    t = _t(rng.normal(size=(4, 3)))
    T = rigid(R, t)
    assert T.shape == (4, 4, 4)
    expected = np.zeros((4, 4, 4))
    expected[:, :3, :3] = R.numpy()
    expected[:, :3, 3] = t.numpy()
    expected[:, 3, 3] = 1.0
    torch.testing.assert_close(T, _t(expected), atol=0, rtol=0)


def test_rigid_inverse():
    rng = np.random.default_rng(32)
    T = _random_rigid(rng, (3, 5))
    inv = rigid_inverse(T)
    assert inv.shape == (3, 5, 4, 4)
    eye = torch.eye(4, dtype=F64).expand(3, 5, 4, 4)
    torch.testing.assert_close(T @ inv, eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(inv @ T, eye, atol=1e-12, rtol=0)
    torch.testing.assert_close(inv, torch.linalg.inv(T), atol=1e-12, rtol=0)


def test_transform_points_matches_homogeneous():
    rng = np.random.default_rng(33)
    T = _random_rigid(rng, (4,))
    pts = _t(rng.normal(size=(4, 7, 3)))
    out = transform_points(T, pts)
    assert out.shape == (4, 7, 3)
    homo = torch.cat([pts, torch.ones(4, 7, 1, dtype=F64)], -1)
    ref = (T[:, None] @ homo[..., None])[..., 0]
    torch.testing.assert_close(out, ref[..., :3], atol=1e-12, rtol=0)
    # Inverse maps back.
    torch.testing.assert_close(transform_points(rigid_inverse(T), out), pts, atol=1e-12, rtol=0)


def test_transform_points_broadcasting():
    rng = np.random.default_rng(34)
    T = _random_rigid(rng, (2, 3))  # [2, 3, 4, 4]
    # One point set shared by every transform.
    pts = _t(rng.normal(size=(5, 3)))
    out = transform_points(T, pts)
    assert out.shape == (2, 3, 5, 3)
    for a in range(2):
        for b in range(3):
            Tab = T[a, b].numpy()
            ref = pts.numpy() @ Tab[:3, :3].T + Tab[:3, 3]
            torch.testing.assert_close(out[a, b], _t(ref), atol=1e-12, rtol=0)
    # One transform for a batch of point sets.
    pts_b = _t(rng.normal(size=(2, 3, 5, 3)))
    out_b = transform_points(T[0, 0], pts_b)
    assert out_b.shape == (2, 3, 5, 3)
    Tn = T[0, 0].numpy()
    torch.testing.assert_close(out_b, _t(pts_b.numpy() @ Tn[:3, :3].T + Tn[:3, 3]), atol=1e-12, rtol=0)
    # Leading-dim broadcast: T [2, 1, 4, 4] against points [1, 3, 5, 3].
    out_c = transform_points(T[:, :1], pts_b[:1])
    assert out_c.shape == (2, 3, 5, 3)
    torch.testing.assert_close(out_c[1, 2], transform_points(T[1, 0], pts_b[0, 2]), atol=1e-14, rtol=0)
