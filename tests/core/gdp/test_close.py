"""Contact closing: an opened finger that should touch closes back onto the object, the rest stays."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError
from gshoi.eval.dataset import hand_gaussians_for
from gshoi.eval.metrics import hand_points
from gshoi.gaussians.ply import read_ply
from gshoi.gdp.cameras import FINGER_JOINT_IDS
from gshoi.gdp.close import CloseConfig, close_contacts

pytestmark = pytest.mark.usefixtures("one_torch_thread")
DEMO = "gshoi/assets/demo"


@pytest.fixture(scope="module")
def scene():
    gt = PoseTrack.load(f"{DEMO}/gt.npz").frames(slice(20, 26))  # the grasp, 6 frames
    return gt, read_ply(f"{DEMO}/gaussians.ply"), hand_gaussians_for(gt.side)


def finger_gaps(track, g, hg) -> np.ndarray:
    """[F, 5] skin-to-object gap (m) per finger, from the evaluation's own posed hand points."""
    pts = hand_points(track, hg)  # [F, N, 3]
    d = cKDTree(g.means.double().numpy()).query(pts.reshape(-1, 3))[0].reshape(pts.shape[:2])
    owner = hg.weights.argmax(1).numpy()
    return np.stack([d[:, np.isin(owner, FINGER_JOINT_IDS[l])].min(1) for l in range(5)], 1)


def with_pose(track, pose):
    return PoseTrack.from_pose(
        hand_gaussians_for(track.side).hand, pose, torch.as_tensor(track.trans).float(),
        torch.as_tensor(track.shape).float(), object_id=track.object_id, fps=track.fps,
        hand_model=track.hand_model,
    )  # fmt: skip


def test_an_opened_finger_that_should_touch_closes_back_onto_the_object(scene):
    gt, g, hg = scene
    cfg = CloseConfig()
    gaps = finger_gaps(gt, g, hg)
    f, l = np.unravel_index(np.argmin(np.where(gaps <= 1e-3 * cfg.contact_mm, gaps, np.inf)), gaps.shape)
    assert gaps[f, l] <= 1e-3 * cfg.contact_mm, "the demo grasp has a touching finger"
    hand = hg.hand
    euler = hand.pose_to_euler(gt.pose.double())
    j = FINGER_JOINT_IDS[l]
    opened = gt.pose.double().clone()
    for step in (0.04, 0.06, 0.08):  # open it until its skin is 2–5 mm off
        eul = euler.clone()
        eul[f, j - 1, 2] -= step
        opened[f, j] = hand.euler_to_pose(eul[f][None], gt.pose.double()[f, :1])[0, j]
        gap = finger_gaps(with_pose(gt, opened.float()), g, hg)[f, l]
        if 2e-3 < gap < 1e-3 * cfg.reach_mm:
            break
    assert 1e-3 * cfg.contact_mm < gap < 1e-3 * cfg.reach_mm
    trans, shape = torch.as_tensor(gt.trans).float(), torch.as_tensor(gt.shape).float()
    out, stats = close_contacts(hg, opened.float(), trans, shape, g, gt.pose.float(), trans)
    assert stats["closed"] >= 1
    after = finger_gaps(with_pose(gt, out), g, hg)
    assert after[f, l] <= 1e-3 * cfg.contact_mm + 1e-4  # in contact again (within one step's travel)
    z_back = hand.pose_to_euler(out.double())[f, j - 1, 2]
    assert torch.all(z_back <= euler[f, j - 1, 2] + 0.03)  # not curled far past where it was
    moved = (out != opened.float()).any(-1)
    closed_fingers = {(int(a), int(b)) for a, b in zip(*np.nonzero(moved.numpy()), strict=True)}
    assert all(b in FINGER_JOINT_IDS.ravel() for _, b in closed_fingers)  # only finger joints move
    assert torch.equal(out[:, 0], opened.float()[:, 0])  # the global orientation, bit for bit


def test_nothing_moves_when_the_estimate_says_no_contact(scene):
    gt, g, hg = scene
    trans, shape = torch.as_tensor(gt.trans).float(), torch.as_tensor(gt.shape).float()
    far = trans + torch.tensor([0.0, 0.0, 0.3])  # the estimate's hand 30 cm away: it touches nothing
    out, stats = close_contacts(hg, gt.pose.float(), trans, shape, g, gt.pose.float(), far)
    assert stats["want"] == 0 and stats["closed"] == 0 and torch.equal(out, gt.pose.float())


def test_bad_settings_and_shapes_are_refused(scene):
    gt, g, hg = scene
    with pytest.raises(GshoiError, match="contact_mm"):
        CloseConfig(contact_mm=6.0)
    with pytest.raises(GshoiError, match="delta_z"):
        CloseConfig(delta_z=-0.01)
    t = torch.as_tensor(gt.trans).float()
    with pytest.raises(GshoiError, match="estimate_pose"):
        close_contacts(hg, gt.pose.float(), t, torch.as_tensor(gt.shape).float(), g, gt.pose.float()[:2], t)


def test_the_denoiser_closes_after_gdp_when_asked(scene):
    from gshoi.denoiser import Denoiser
    from gshoi.denoiser_config import DenoiseConfig

    _, g, _ = scene
    noisy = PoseTrack.load(f"{DEMO}/noisy.npz").frames(slice(15, 25))
    den = Denoiser("shipped:anchor", config=DenoiseConfig(fit_iterations=5))
    plain = den(noisy, g)
    closed = den.with_config(close=True)(noisy, g)
    st = closed.gdp["close"]
    assert "close" not in plain.gdp and st["candidates"] >= st["closed"] >= 0
    diff = (closed.track.pose != plain.track.pose).any(-1)  # [F, 16]
    assert not diff[:, 0].any() and np.array_equal(closed.track.trans, plain.track.trans)
    assert int(diff.sum()) <= 3 * st["closed"]  # three finger joints per closed finger at most


def test_a_finger_already_inside_is_not_closed_further_by_the_signed_distance(scene):
    """A flat object whose surface lies 2.5 mm above the index finger's highest skin point: the
    whole finger is inside. The unsigned distance to the surfel centres reads a 2.5 mm gap and
    takes it for a finger to close; the signed distance reads −2.5 mm and leaves it alone."""
    from gshoi.gaussians.core import Gaussians

    gt, _, hg = scene
    gt = gt.frames(slice(0, 1))
    pts = hand_points(gt, hg)[0]
    owner = hg.weights.argmax(1).numpy()
    index = pts[np.isin(owner, FINGER_JOINT_IDS[1])]
    top = float(index[:, 2].max()) + 2.5e-3
    u = np.arange(-0.2, 0.2 + 1e-9, 1e-3)
    x, y = (a.ravel() for a in np.meshgrid(index[:, 0].mean() + u, index[:, 1].mean() + u))
    means = np.stack([x, y, np.full_like(x, top)], 1)
    normals = np.zeros_like(means)
    normals[:, 2] = 1.0  # solid below
    g = Gaussians.from_points(torch.as_tensor(means).float(), torch.as_tensor(normals).float())
    pose, trans, shape = gt.pose.float(), torch.as_tensor(gt.trans).float(), torch.as_tensor(gt.shape).float()
    gap_centre = finger_gaps(gt, g, hg)[0, 1]
    assert 1.5e-3 < gap_centre < 5e-3  # what the unsigned distance sees: a finger to close
    _, centre = close_contacts(hg, pose, trans, shape, g, pose, trans, config=CloseConfig(distance="centre"))
    out, signed = close_contacts(hg, pose, trans, shape, g, pose, trans)
    assert centre["candidates"] >= 1
    assert torch.equal(out[:, FINGER_JOINT_IDS[1]], pose[:, FINGER_JOINT_IDS[1]])
    assert signed["candidates"] < centre["candidates"]
    with pytest.raises(GshoiError, match="distance"):
        CloseConfig(distance="mesh")
