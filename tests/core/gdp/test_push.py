"""The hand push: analytic planes (where the surfel distance is exact), the no-harm guarantee,
smoothness over time, and the denoiser step on the demo against the evaluation's own PD."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError, ShapeError
from gshoi.eval.dataset import hand_gaussians_for
from gshoi.eval.metrics import hand_points
from gshoi.gaussians.core import Gaussians
from gshoi.gdp.push import PushConfig, push_out

pytestmark = pytest.mark.usefixtures("one_torch_thread")
DEMO = "gshoi/assets/demo"


def plane(
    level: float, centre: np.ndarray, up: bool = True, axis: int = 2, half: float = 0.15, pitch: float = 2e-3
) -> Gaussians:
    """Surfels on the plane x_axis = level around ``centre`` [3], normals +axis (solid below)
    or −axis (solid above)."""
    u = np.arange(-half, half + 1e-9, pitch)
    a, b = (i for i in range(3) if i != axis)
    x, y = np.meshgrid(centre[a] + u, centre[b] + u)
    means = np.zeros((x.size, 3))
    means[:, a], means[:, b], means[:, axis] = x.ravel(), y.ravel(), level
    normals = np.zeros_like(means)
    normals[:, axis] = 1.0 if up else -1.0
    return Gaussians.from_points(torch.as_tensor(means).float(), torch.as_tensor(normals).float())


def union(*gs: Gaussians) -> Gaussians:
    return Gaussians.from_points(
        torch.cat([g.means for g in gs]), torch.cat([g.normals for g in gs])
    )  # fmt: skip


@pytest.fixture(scope="module")
def scene():
    """The demo's grasp (12 frames, held still so the push has one answer), its hand Gaussians."""
    gt = PoseTrack.load(f"{DEMO}/gt.npz")
    hg = hand_gaussians_for(gt.side)
    pose = gt.pose.float()[20:21].expand(12, -1, -1).clone()
    trans = torch.as_tensor(gt.trans).float()[20:21].expand(12, -1).clone()
    return hg, pose, trans, torch.as_tensor(gt.shape).float()


def skin(hg, pose, trans, shape) -> np.ndarray:
    """[F, N, 3] the evaluation's posed hand points."""
    t = PoseTrack.from_pose(hg.hand, pose, trans, shape, object_id="x", fps=30.0)
    return hand_points(t, hg)


def test_a_palm_pressed_into_a_plane_comes_out_along_its_normal_only(scene):
    hg, pose, trans, shape = scene
    pts = skin(hg, pose, trans, shape)
    low = float(pts[0, :, 2].min())
    depth = 3e-3
    g = plane(low + depth, pts[0].mean(0))  # the solid below z = low + 3 mm: the lowest skin 3 mm in
    cfg = PushConfig(margin_mm=0.0)
    out, stats = push_out(hg, pose, trans, shape, g, config=cfg)
    d = (out.double() - trans.double()).numpy()
    # a plane's surfel distance is exact; its normal is +z, so nothing moves sideways
    assert np.abs(d[:, :2]).max() < 1e-6
    after = skin(hg, pose, out, shape)
    deepest = (low + depth) - after[..., 2].min(1)  # [F] how far the deepest point is still in
    assert (d[:, 2] > 0.5 * depth).all()
    assert (deepest < 0.25 * depth).all(), deepest  # most of the 3 mm is gone (tether bias ~5 %)
    assert (d[:, 2] <= 1e-3 * cfg.cap_mm + 1e-9).all()
    assert stats["depth_mm_after"] < 0.2 * stats["depth_mm_before"]


def test_the_pose_is_kept_bit_for_bit_and_a_hand_off_the_object_does_not_move(scene):
    hg, pose, trans, shape = scene
    pts = skin(hg, pose, trans, shape)
    far = plane(float(pts[0, :, 2].min()) - 0.02, pts[0].mean(0))  # 20 mm below the hand
    out, stats = push_out(hg, pose, trans, shape, far)
    assert torch.equal(out, trans)
    assert stats["frames_pushed"] == 0 and stats["depth_mm_before"] == 0.0


def cube(centre: np.ndarray, h: float) -> Gaussians:
    """Surfels on the six faces of the cube of half-size h around centre [3], normals outward."""
    faces = []
    for axis in range(3):
        for side in (-1, 1):
            c = centre.copy()
            c[axis] += side * h
            faces.append(plane(c[axis], c, up=side > 0, axis=axis, half=h))
    return union(*faces)


def test_inward_normals_skip_the_push_with_a_warning(scene, caplog):
    hg, pose, trans, shape = scene
    pts = skin(hg, pose, trans, shape)
    low = pts[0, np.argmin(pts[0, :, 2])]
    h = 0.03
    box = cube(np.array([low[0], low[1], low[2] + 3e-3 - h]), h)  # the lowest skin 3 mm into its top
    inward = Gaussians.from_points(box.means, -box.normals)
    with caplog.at_level("WARNING", logger="gshoi.gdp.push"):
        out, stats = push_out(hg, pose, trans, shape, inward)
    assert torch.equal(out, trans) and stats["skipped"] == "normals point inward"
    assert stats["outward_share"] < 0.35 and "outward normals" in caplog.text
    out, stats = push_out(hg, pose, trans, shape, box)  # the same box, outward: it pushes
    assert "skipped" not in stats and stats["outward_share"] > 0.9
    assert stats["frames_pushed"] == len(pose) and stats["depth_mm_after"] < stats["depth_mm_before"]


def test_the_cap_bounds_a_deep_push(scene):
    hg, pose, trans, shape = scene
    pts = skin(hg, pose, trans, shape)
    g = plane(float(pts[0, :, 2].min()) + 8e-3, pts[0].mean(0))  # 8 mm in
    cfg = PushConfig(cap_mm=2.0, margin_mm=0.0)
    out, stats = push_out(hg, pose, trans, shape, g, config=cfg)
    mag = (out.double() - trans.double()).norm(dim=1)
    assert float(mag.max()) <= 2e-3 + 1e-7
    assert float(mag.min()) > 1.9e-3  # every frame needed more, so every frame is at the cap
    assert stats["depth_mm_after"] < stats["depth_mm_before"]


def test_a_hand_pinched_between_two_walls_is_never_made_deeper(scene):
    """Two slabs on both sides of the hand (along y), one pressed 8 mm in, the other 4 mm: the
    least-squares push leaves the deep one and presses into the other, which has more points
    inside (measured: 564 → 584 mm of summed depth without the hold). Whatever the solve does,
    no frame may end with more summed depth than it began."""
    hg, pose, trans, shape = scene
    pts = skin(hg, pose, trans, shape)
    lo, hi, c = float(pts[0, :, 1].min()), float(pts[0, :, 1].max()), pts[0].mean(0)
    g = union(
        plane(lo + 8e-3, c, up=True, axis=1), plane(lo - 0.05, c, up=False, axis=1),  # slab below
        plane(hi - 4e-3, c, up=False, axis=1), plane(hi + 0.05, c, up=True, axis=1),  # slab above
    )  # fmt: skip

    def depth(t: torch.Tensor) -> np.ndarray:  # [F] analytic summed depth in both slabs
        p = skin(hg, pose, t, shape)[..., 1]
        return np.clip(lo + 8e-3 - p, 0, None).sum(1) + np.clip(p - (hi - 4e-3), 0, None).sum(1)

    cfg = PushConfig(margin_mm=0.0, near_mm=40.0)  # every point near a wall is tested
    out, stats = push_out(hg, pose, trans, shape, g, config=cfg)
    assert (depth(out) <= depth(trans) + 1e-9).all()
    assert stats["frames_held"] > 0


def test_a_push_in_a_few_frames_is_smooth_and_dies_away(scene):
    hg, pose, trans, shape = scene
    F = 40
    pose = pose[:1].expand(F, -1, -1).clone()
    trans = trans[:1].expand(F, -1).clone()
    pts = skin(hg, pose[:1], trans[:1], shape)
    lift = torch.zeros(F, 3)
    lift[:, 2] = 0.01  # the hand 10 mm above the plane ...
    lift[18:22, 2] = -2e-3  # ... except four frames that dip 2 mm into it
    g = plane(float(pts[0, :, 2].min()), pts[0].mean(0))
    moved = trans + lift
    cfg = PushConfig(margin_mm=0.0)
    out, _ = push_out(hg, pose, moved, shape, g, config=cfg)
    dz = (out.double() - moved.double())[:, 2].numpy()
    assert dz[18:22].min() > 1e-3  # the dip is pushed up
    far = np.r_[dz[:7], dz[-7:]]  # 12+ frames from the dip: the push has died away
    assert np.abs(far).max() < 0.1 * dz[18:22].max(), dz
    assert (np.diff(dz[:19]) > 0).all() and (np.diff(dz[21:]) < 0).all()  # falling away from it
    assert dz.min() > -1e-9  # no ringing: no frame is pulled the other way, toward the object
    # smooth: the push's second difference is well below what a per-frame push (a 2 mm step
    # in and out) would have
    assert np.abs(np.diff(dz, 2)).max() < 1e-3


def test_bad_settings_and_inputs_are_named(scene):
    hg, pose, trans, shape = scene
    for kw in ({"parts": ("palm",)}, {"parts": ()}, {"cap_mm": 0}, {"margin_mm": -1}, {"smooth_vel": -1},
               {"iterations": 0}, {"tether": float("nan")}):  # fmt: skip
        with pytest.raises(GshoiError):
            PushConfig(**kw)
    g = plane(0.0, np.zeros(3))
    with pytest.raises(ShapeError, match="trans"):
        push_out(hg, pose, trans[:3], shape, g)
    bad = trans.clone()
    bad[2, 0] = float("nan")
    with pytest.raises(GshoiError, match="NaN"):
        push_out(hg, pose, bad, shape, g)


def test_the_denoiser_step_cuts_the_evaluations_pd_on_the_demo():
    """GDP alone on the demo's noisy track, with and without the push: the evaluation's PD
    (hand points against the object mesh) falls and the pose is the same."""
    import trimesh

    from gshoi.denoiser import DenoiseConfig, Denoiser
    from gshoi.eval.metrics import penetration_depth
    from gshoi.gaussians.ply import read_ply
    from gshoi.mesh import signed_distance

    noisy = PoseTrack.load(f"{DEMO}/noisy.npz").frames(slice(14, 34))
    lift = np.linspace(0, 0.1, len(noisy))[:, None] * [0.0, 0.0, 1.0]  # the object carried up
    noisy = PoseTrack.from_pose(
        hand_gaussians_for(noisy.side).hand, noisy.pose.float(), torch.as_tensor(noisy.trans).float(),
        torch.as_tensor(noisy.shape).float(), object_id=noisy.object_id, fps=noisy.fps,
        object_trans=lift, phase=[2] * len(noisy),
    )  # fmt: skip
    g = read_ply(f"{DEMO}/gaussians.ply")
    mesh = trimesh.load(f"{DEMO}/mesh.obj", force="mesh", process=False)
    hg = hand_gaussians_for(noisy.side)
    den = Denoiser(config=DenoiseConfig(diffusion=False, push=False))
    plain = den(noisy, g)
    pushed = den.with_config(push=True)(noisy, g)
    assert torch.equal(plain.track.pose, pushed.track.pose)
    assert "push" in pushed.gdp and "push_s" in pushed.timings
    # the object's motion and phases survive the step, called on its own too
    alone = den.push_out(plain.track, g)[0]
    for t in (pushed.track, alone):
        np.testing.assert_array_equal(t.object_trans, noisy.object_trans)
        np.testing.assert_array_equal(t.phase, noisy.phase)
    np.testing.assert_array_equal(alone.trans, pushed.track.trans)

    def pd(track) -> float:
        p = hand_points(track, hg)
        sdf = signed_distance(p.reshape(-1, 3), np.asarray(mesh.vertices), np.asarray(mesh.faces))
        return penetration_depth(sdf.reshape(p.shape[:2]))["pd_all_mm"]

    assert pd(pushed.track) < 0.8 * pd(plain.track)


def test_the_surfel_distance_matches_a_sphere_and_refuses_a_thin_walls_midline():
    from scipy.spatial import cKDTree

    from gshoi.gdp.push import surfel_sdf

    n, R = 20000, 0.05
    k = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * k / n), np.pi * (1 + 5**0.5) * k  # a Fibonacci sphere
    normals = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    centres = R * normals
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = R + rng.uniform(-4e-3, 4e-3, 500)
    s, nbar, ok = surfel_sdf(r[:, None] * d, cKDTree(centres), centres, normals, neighbours=4, near=1e-2)
    assert ok.all()
    assert np.abs(s - (r - R)).max() < 2e-4  # within 0.2 mm of the true signed distance
    assert (np.einsum("pc,pc->p", nbar, d) > 0.999).all()  # the normal is radial
    # a wall 1 mm thick (faces at z = ±0.5 mm, normals out): a point on its midline has
    # neighbours on both faces, facing away from each other, so it cannot be tested
    u = np.arange(-0.02, 0.02 + 1e-9, 1e-3)
    x, y = (a.ravel() for a in np.meshgrid(u, u))
    top = np.stack([x, y, np.full_like(x, 5e-4)], 1)
    wall = np.r_[top, top * [1, 1, -1]]
    wn = np.zeros_like(wall)
    wn[: len(top), 2], wn[len(top) :, 2] = 1.0, -1.0
    probe = np.array([[2e-4, 3e-4, 0.0], [2e-4, 3e-4, 3e-3]])  # the midline; 2.5 mm above the top
    s, _, ok = surfel_sdf(probe, cKDTree(wall), wall, wn, neighbours=4, near=1e-2)
    assert not ok[0] and ok[1]
    assert abs(s[1] - 2.5e-3) < 1e-9


def test_cli_no_push_gives_the_gdp_track_and_the_default_pushes(tmp_path):
    from gshoi.cli import main

    noisy = PoseTrack.load(f"{DEMO}/noisy.npz").frames(slice(14, 34)).save(tmp_path / "in.npz")
    base = ["denoise", "--input", str(noisy), "--object", f"{DEMO}/gaussians.ply", "--no-diffusion"]
    assert main([*base, "--output", str(tmp_path / "push.npz")]) == 0
    assert main([*base, "--output", str(tmp_path / "gdp.npz"), "--no-push"]) == 0
    pushed, gdp = PoseTrack.load(tmp_path / "push.npz"), PoseTrack.load(tmp_path / "gdp.npz")
    assert torch.equal(pushed.pose, gdp.pose)
    assert np.abs(pushed.trans - gdp.trans).max() > 1e-4  # the demo's palm is inside: it moved
