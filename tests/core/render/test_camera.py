"""Tests for gshoi.render.camera: intrinsics, look-at axes, projection/unprojection."""

from __future__ import annotations

import math

import pytest
import torch

from gshoi.errors import GshoiError
from gshoi.geometry import look_at
from gshoi.render.camera import Cameras


def _cams(C: int = 3, W: int = 40, H: int = 30, dtype=torch.float64) -> Cameras:
    g = torch.Generator().manual_seed(1)
    eye = torch.randn(C, 3, generator=g, dtype=dtype) * 0.3
    target = torch.randn(C, 3, generator=g, dtype=dtype) * 0.05
    return Cameras.look_at(eye, target, fov_deg=50.0, width=W, height=H, near=0.01, far=5.0)


def test_intrinsics_horizontal_fov_and_centre():
    K = Cameras.intrinsics(60.0, 200, 100, dtype=torch.float64)
    f = 100.0 / math.tan(math.radians(30.0))
    assert K[0, 0].item() == pytest.approx(f) and K[1, 1].item() == pytest.approx(f)
    assert K[0, 2].item() == 100.0 and K[1, 2].item() == 50.0
    # A point on the edge of the horizontal FoV projects onto the image's left/right border.
    cams = Cameras(torch.eye(4, dtype=torch.float64), K, 200, 100, 0.01, 10.0)
    tan = math.tan(math.radians(30.0))
    edge = torch.tensor([[tan, 0.0, 1.0], [-tan, 0.0, 1.0]], dtype=torch.float64)
    xy, z = cams.project(edge)
    assert torch.allclose(xy[0, :, 0], torch.tensor([200.0, 0.0], dtype=torch.float64), atol=1e-9)
    assert torch.allclose(xy[0, :, 1], torch.tensor([50.0, 50.0], dtype=torch.float64))
    assert torch.allclose(z[0], torch.ones(2, dtype=torch.float64))


def test_look_at_axes_opencv():
    # Camera on -y looking at the origin, world z up: world +x is image right, +z image up.
    cams = Cameras.look_at(torch.tensor([0.0, -1.0, 0.0]), torch.zeros(3), fov_deg=40, width=64, height=48)
    assert torch.allclose(cams.viewmats[0], look_at(torch.tensor([0.0, -1.0, 0.0]), torch.zeros(3)))
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.1], [0.0, 0.5, 0.0]])
    xy, z = cams.project(pts)
    assert torch.allclose(xy[0, 0], torch.tensor([32.0, 24.0]))  # target at the principal point
    assert xy[0, 1, 0] > 32.0 and abs(xy[0, 1, 1] - 24.0) < 1e-5  # +x → right
    assert xy[0, 2, 1] < 24.0 and abs(xy[0, 2, 0] - 32.0) < 1e-5  # +z (up) → smaller row
    assert torch.allclose(z[0], torch.tensor([1.0, 1.0, 1.0, 1.5]))  # depth is camera z
    assert torch.allclose(cams.centers[0], torch.tensor([0.0, -1.0, 0.0]), atol=1e-6)


def test_look_at_vertical_view_and_broadcast():
    eye = torch.tensor([[0.0, 0.0, 2.0], [1.0, 0.0, 0.0]])
    cams = Cameras.look_at(eye, torch.zeros(3), fov_deg=30, width=8, height=8, near=0.1, far=3.0)
    assert len(cams) == 2 and cams.near.shape == (2,) and cams.far.tolist() == [3.0, 3.0]
    xy, z = cams.project(torch.zeros(1, 3))
    assert torch.allclose(xy[:, 0], torch.full((2, 2), 4.0)) and torch.allclose(
        z[:, 0], torch.tensor([2.0, 1.0])
    )
    R = cams.viewmats[:, :3, :3]
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(2, 3, 3), atol=1e-6)
    assert torch.allclose(torch.linalg.det(R), torch.ones(2))


def test_unproject_project_round_trip():
    cams = _cams()
    g = torch.Generator().manual_seed(2)
    depth = 0.2 + torch.rand(len(cams), cams.height, cams.width, generator=g, dtype=torch.float64)
    pts = cams.unproject(depth)  # [C, H, W, 3]
    xy, z = cams.project(pts.reshape(len(cams), -1, 3))
    assert torch.allclose(z, depth.reshape(len(cams), -1), atol=1e-12)
    pix = cams.pixel_centers().reshape(-1, 2).expand(len(cams), -1, -1)
    assert torch.allclose(xy, pix, atol=1e-9)
    assert pix[0, 0].tolist() == [0.5, 0.5] and pix[0, 1].tolist() == [1.5, 0.5]  # (i + .5, j + .5)


def test_pixel_rays_have_unit_camera_z_and_start_at_centre():
    cams = _cams()
    origins, dirs = cams.pixel_rays()
    assert dirs.shape == (3, cams.height, cams.width, 3)
    assert torch.allclose(origins, cams.centers)
    R = cams.viewmats[:, :3, :3]
    d_cam = torch.einsum("cij,chwj->chwi", R, dirs)
    assert torch.allclose(d_cam[..., 2], torch.ones_like(d_cam[..., 2]))
    # The central ray of an odd-sized image points at the target.
    cams = Cameras.look_at(torch.tensor([0.3, 0.2, 0.1]), torch.zeros(3), fov_deg=20, width=5, height=7)
    o, d = cams.pixel_rays()
    centre_dir = d[0, 3, 2] / d[0, 3, 2].norm()
    assert torch.allclose(centre_dir, -o[0] / o[0].norm(), atol=1e-6)


def test_indexing_and_device_moves():
    cams = _cams(C=4)
    sub = cams[1]
    assert isinstance(sub, Cameras) and len(sub) == 1
    assert torch.equal(sub.viewmats[0], cams.viewmats[1])
    assert len(cams[torch.tensor([0, 2])]) == 2 and len(cams[1:]) == 3
    assert torch.equal(cams[-1].viewmats[0], cams.viewmats[3])
    with pytest.raises(IndexError):
        cams[4]
    c32 = cams.to(dtype=torch.float32)
    assert c32.dtype == torch.float32 and c32.Ks.dtype == torch.float32 and c32.near.dtype == torch.float32
    assert cams.to("cpu").device.type == "cpu"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"viewmats": torch.eye(3)}, "viewmats"),
        ({"Ks": torch.eye(4)}, "Ks"),
        ({"width": 0}, "positive"),
        ({"height": -3}, "positive"),
        ({"near": 2.0, "far": 1.0}, "near < far"),
        ({"near": torch.tensor([0.1, 0.2])}, "near"),
        ({"far": math.inf}, "NaN or Inf"),
        ({"Ks": torch.tensor([[1.0, 0, 0], [0, 1, 0], [0, 1, 1]])}, "last row"),
        ({"Ks": torch.tensor([[-1.0, 0, 0], [0, 1, 0], [0, 0, 1]])}, "focal"),
        ({"viewmats": torch.full((4, 4), math.nan)}, "NaN"),
    ],
)
def test_validation_errors(kwargs, match):
    base = dict(viewmats=torch.eye(4), Ks=Cameras.intrinsics(40, 8, 8), width=8, height=8, near=0.01, far=1.0)
    base.update(kwargs)
    with pytest.raises(GshoiError, match=match):
        Cameras(**base)


def test_look_at_rejects_degenerate_input():
    with pytest.raises(GshoiError):
        Cameras.look_at(torch.zeros(3), torch.zeros(3), fov_deg=30, width=4, height=4)
    with pytest.raises(GshoiError):
        Cameras.look_at(torch.zeros(2, 2), torch.ones(2, 2), fov_deg=30, width=4, height=4)
    with pytest.raises(GshoiError):
        Cameras.intrinsics(180.0, 4, 4)
    cams = _cams()
    with pytest.raises(GshoiError, match="depth"):
        cams.unproject(torch.ones(3, cams.width, cams.height))
