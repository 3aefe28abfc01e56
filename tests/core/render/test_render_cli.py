"""``gshoi render``: hand + object Gaussians to a PNG, through a throwaway argparse parser."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import torch
from PIL import Image

from gshoi.cli.render import register
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError
from gshoi.gaussians import Gaussians, write_ply
from gshoi.hand import OpenHand
from gshoi.render.scene import SceneView, frame_camera, parse_view, scene_radius

RED = (0.85, 0.1, 0.1)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="command", required=True))
    return p


def _run(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    return args.func(args)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A red ball of surfels (r = 3 cm) at the origin and a 3-frame track of an open hand beside it."""
    d = tmp_path_factory.mktemp("render")
    n = 3000
    i = torch.arange(n, dtype=torch.float32) + 0.5
    phi, theta = torch.acos(1 - 2 * i / n), math.pi * (1 + 5**0.5) * i
    u = torch.stack(
        [torch.cos(theta) * torch.sin(phi), torch.sin(theta) * torch.sin(phi), torch.cos(phi)], -1
    )
    ball = Gaussians.from_points(0.03 * u, u, scales=1.5e-3, colors=RED, opacities=0.95)
    obj = write_ply(ball, d / "ball.ply")
    hand = OpenHand()
    F = 3
    pose = torch.zeros(F, 16, 3)
    trans = torch.tensor([[0.0, -0.06, 0.0], [0.0, -0.07, 0.0], [0.0, 0.0, -0.2]])  # last: far below
    track = PoseTrack.from_pose(hand, pose, trans).save(d / "track.npz")
    return d, obj, track


def _classes(img: np.ndarray) -> tuple[float, float, float]:
    """Fractions of red (object), skin (hand) and white (background) pixels."""
    f = img.astype(np.float64) / 255
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    red = (r > 0.4) & (g < 0.25) & (b < 0.25)
    skin = (r > 0.5) & (g > 0.35) & (g < 0.85) & (b > 0.25) & (r > g + 0.08) & (g > b)
    white = (r > 0.97) & (g > 0.97) & (b > 0.97)
    return float(red.mean()), float(skin.mean()), float(white.mean())


def test_render_hand_and_object(scene, capsys):
    d, obj, track = scene
    out = d / "frame0.png"
    argv = ["render", "--object", str(obj), "--track", str(track), "--frame", "0", "--view", "0,90"]
    argv += ["--size", "64", "--out", str(out), "--hand-gaussians", "1500"]
    assert _run(argv) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["frame"] == 0 and info["object_gaussians"] == 3000 and info["hand_gaussians"] == 1500
    img = np.asarray(Image.open(out))
    assert img.shape == (64, 64, 3)
    red, skin, white = _classes(img)
    assert red > 0.02 and skin > 0.02 and white > 0.3, (red, skin, white)
    assert img[0, 0].min() > 245 and img[-1, -1].min() > 245  # corners: background
    # Default frame is the last: the hand moved 20 cm away, so the picture zooms out and the ball shrinks.
    last = d / "last.png"
    assert _run(["render", "--object", str(obj), "--track", str(track), "--size", "64", "--out", str(last),
                 "--hand-gaussians", "1500", "--view=-45,30"]) == 0  # fmt: skip
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["frame"] == 2
    red_last, _, _ = _classes(np.asarray(Image.open(last)))
    assert 0 < red_last < red


def test_camera_frames_every_point():
    g = torch.Generator().manual_seed(0)
    centre = torch.tensor([0.1, -0.2, 0.05])
    obj = centre + 0.03 * torch.randn(500, 3, generator=g)
    hand_pts = centre + torch.tensor([0.12, 0.0, 0.0]) + 0.02 * torch.randn(300, 3, generator=g)
    r = scene_radius(centre, obj, hand_pts)
    assert r >= float((hand_pts - centre).norm(dim=-1).max()) - 1e-7
    for az, el in [(0, 0), (90, 45), (-120, -30), (10, 90)]:
        cams = frame_camera(centre, r, SceneView(az, el, 40.0), 100)
        xy, z = cams.project(torch.cat([obj, hand_pts]))
        assert bool((z > cams.near).all())
        assert bool((xy >= 0).all()) and bool((xy <= 100).all())
        # The camera sits on the requested direction from the centre.
        a, e = math.radians(az), math.radians(el)
        want = torch.tensor([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        got = cams.centers[0] - centre
        assert torch.allclose(got / got.norm(), want, atol=1e-5)


def test_user_errors(scene, tmp_path):
    _, obj, track = scene
    base = ["render", "--object", str(obj), "--track", str(track), "--out", str(tmp_path / "x.png")]
    with pytest.raises(GshoiError, match="azimuth,elevation"):
        _run([*base, "--view", "north"])
    with pytest.raises(GshoiError, match="elevation"):
        parse_view("10,100")
    with pytest.raises(GshoiError, match="out of range"):
        _run([*base, "--frame", "3"])
    with pytest.raises(GshoiError, match="does not exist"):
        _run(["render", "--object", str(tmp_path / "none.ply"), "--track", str(track), "--out", "x.png"])
    with pytest.raises(GshoiError, match="--size"):
        _run([*base, "--size", "2"])
    bad = PoseTrack.load(track)
    bad.shape = np.zeros(5, np.float32)
    bad.save(tmp_path / "bad.npz")
    with pytest.raises(GshoiError, match="shape has 5 values"):
        _run(["render", "--object", str(obj), "--track", str(tmp_path / "bad.npz"), "--out", "x.png"])
