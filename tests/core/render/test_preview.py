"""Tests for the numpy z-buffer preview renderer (gshoi.render.preview)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from gshoi.render.preview import (
    SKIN,
    camera,
    grid,
    orbit_views,
    rasterize,
    render_mesh,
    save_png,
    standard_views,
)

W = H = 128
FOV = 35.0
BG = np.array([255, 255, 255], dtype=np.uint8)


def _focal(height: int = H, fov: float = FOV) -> float:
    return 0.5 * height / math.tan(math.radians(fov) / 2)


def _project_front(points: np.ndarray, dist: float) -> np.ndarray:
    """Analytic projection for a camera at (0,0,dist) looking at -z with up=+y.

    World +x is image right, world +y is image up, depth is dist - z.
    """
    f = _focal()
    z = dist - points[:, 2]
    return np.stack([f * points[:, 0] / z + W / 2, -f * points[:, 1] / z + H / 2], axis=1)


def _coloured(img: np.ndarray) -> np.ndarray:
    return np.any(img != BG, axis=-1)


def _quad(x0: float, x1: float, y0: float, y1: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def _cube() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)
    # Two triangles per side: x = 0, x = 1, y = 0, y = 1, z = 0, z = 1.
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    return v, f


def test_single_triangle_matches_analytic_coverage() -> None:
    tri = np.array([[-1.0, -0.8, 0.0], [1.2, -0.5, 0.0], [0.1, 1.0, 0.0]])
    img = render_mesh(
        tri,
        [[0, 1, 2]],
        eye=(0, 0, 5),
        target=(0, 0, 0),
        up=(0, 1, 0),
        fov_deg=FOV,
        width=W,
        height=H,
    )
    assert img.shape == (H, W, 3) and img.dtype == np.uint8

    uv = _project_front(tri, 5.0)
    jj, ii = np.mgrid[0:H, 0:W]
    p = np.stack([ii + 0.5, jj + 0.5], axis=-1)

    def edge(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (b[0] - a[0]) * (p[..., 1] - a[1]) - (b[1] - a[1]) * (p[..., 0] - a[0])

    e = np.stack([edge(uv[0], uv[1]), edge(uv[1], uv[2]), edge(uv[2], uv[0])])
    expected = np.all(e >= 0, axis=0) | np.all(e <= 0, axis=0)
    area = 0.5 * abs(
        (uv[1, 0] - uv[0, 0]) * (uv[2, 1] - uv[0, 1]) - (uv[2, 0] - uv[0, 0]) * (uv[1, 1] - uv[0, 1])
    )
    got = _coloured(img)

    cu, cv = uv.mean(0)
    assert got[int(cv), int(cu)]
    assert not got[2, 2] and not got[H - 3, W - 3]
    assert abs(got.sum() - area) < 0.05 * area
    # Same pixel-centre rule as the analytic test, so only grazing-edge pixels may differ.
    assert (got != expected).sum() <= 2


def test_headlight_shading_of_front_facing_triangle() -> None:
    tri = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
    img = render_mesh(
        tri,
        [[0, 1, 2]],
        eye=(0, 0, 5),
        target=(0, 0, 0),
        up=(0, 1, 0),
        width=W,
        height=H,
        outline=False,
    )
    # Default headlight: towards the camera, tilted up by 0.35 -> n.l = 1/sqrt(1 + 0.35^2).
    shade = 0.35 + 0.65 / math.sqrt(1 + 0.35**2)
    want = np.round(np.array(SKIN) * shade * 255)
    np.testing.assert_allclose(img[H // 2, W // 2], want, atol=1)


@pytest.mark.parametrize("near_first", [True, False])
def test_zbuffer_nearer_wins_regardless_of_order(near_first: bool) -> None:
    far_v, far_f = _quad(-1.0, 1.0, -1.0, 1.0, 0.0)
    near_v, near_f = _quad(-0.4, 0.4, -0.4, 0.4, 1.0)
    red, blue = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    kw = dict(eye=(0, 0, 5), target=(0, 0, 0), up=(0, 1, 0), width=W, height=H, ambient=1.0, outline=False)
    first, second = ((near_v, near_f, blue), (far_v, far_f, red))
    if not near_first:
        first, second = second, first
    img = render_mesh(first[0], first[1], face_colors=first[2], extra_meshes=[second], **kw)
    assert tuple(img[H // 2, W // 2]) == (0, 0, 255)
    ((u, v),) = _project_front(np.array([[0.7, 0.0, 0.0]]), 5.0)
    assert tuple(img[int(v), int(u)]) == (255, 0, 0)

    # One mesh, faces in either order: same result.
    verts = np.concatenate([far_v, near_v])
    faces = np.concatenate([far_f, near_f + 4])
    cols = np.array([red, red, blue, blue])
    order = [2, 3, 0, 1] if near_first else [0, 1, 2, 3]
    img2 = render_mesh(verts, faces[order], face_colors=cols[order], **kw)
    np.testing.assert_array_equal(img, img2)


def test_depth_is_perspective_correct_on_tilted_plane() -> None:
    v = np.array([[-1.0, -1.0, -1.0], [1.0, -1.0, 1.0], [1.0, 1.0, 1.0], [-1.0, 1.0, -1.0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    R, t, K = camera((0, 0, 5), (0, 0, 0), (0, 1, 0), FOV, W, H)
    fid, depth = rasterize(v @ R.T + t, f, K, W, H)
    jj, ii = np.nonzero(fid >= 0)
    assert len(jj) > 1000 and np.all(fid[fid < 0] == -1) and np.all(np.isinf(depth[fid < 0]))
    # Ray through the pixel centre hits plane z = x: camera-frame ray d = ((u-cx)/f, (v-cy)/f, 1)
    # from (0, 0, 5) in world is (dx, -dy, -1) * s; z = x gives 5 - s = s*dx.
    fo = _focal()
    dx = (ii + 0.5 - W / 2) / fo
    s = 5.0 / (1.0 + dx)
    np.testing.assert_allclose(depth[jj, ii], s, rtol=1e-9)


def test_cube_covers_its_centre_and_vanishes_when_looking_away() -> None:
    v, f = _cube()
    centre = np.array([0.5, 0.5, 0.5])
    eye = np.array([2.3, 1.7, 1.9])
    img = render_mesh(v, f, eye=eye, target=centre, width=W, height=H)
    assert _coloured(img)[H // 2 - 3 : H // 2 + 4, W // 2 - 3 : W // 2 + 4].all()
    assert not _coloured(img)[:3].any()  # cube does not fill the frame

    away = render_mesh(v, f, eye=eye, target=eye + (eye - centre), width=W, height=H)
    assert (away == BG).all()
    # Camera inside the cube: every face straddles or is in front; must not crash.
    inside = render_mesh(v, f, eye=centre, target=(2, 0.5, 0.5), width=W, height=H)
    assert inside.shape == (H, W, 3)


def test_triangle_behind_camera_is_skipped() -> None:
    tri = np.array([[-1.0, -1.0, 6.0], [1.0, -1.0, 6.0], [0.0, 1.0, 6.0]])
    img = render_mesh(tri, [[0, 1, 2]], eye=(0, 0, 5), target=(0, 0, 0), width=W, height=H)
    assert (img == BG).all()
    # Straddling the camera plane (one vertex behind): skipped whole, no wrapped garbage.
    tri = np.array([[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.1, -0.1, 6.0]])
    img = render_mesh(tri, [[0, 1, 2]], eye=(0, 0, 5), target=(0, 0, 0), up=(0, 1, 0), width=W, height=H)
    assert (img == BG).all()


def test_skipped_faces_keep_face_ids_and_colours_aligned() -> None:
    behind = np.array([[-1.0, -1.0, 6.0], [1.0, -1.0, 6.0], [0.0, 1.0, 6.0]])
    degenerate = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]])
    front = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
    verts = np.concatenate([behind, degenerate, front])
    faces = np.arange(9).reshape(3, 3)
    cols = [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0)]
    img = render_mesh(
        verts,
        faces,
        face_colors=cols,
        eye=(0, 0, 5),
        target=(0, 0, 0),
        up=(0, 1, 0),
        width=W,
        height=H,
        ambient=1.0,
    )
    assert tuple(img[H // 2, W // 2]) == (255, 0, 0)


def test_outline_only_darkens_silhouette() -> None:
    v, f = _cube()
    kw = dict(eye=(2.3, 1.7, 1.9), target=(0.5, 0.5, 0.5), width=W, height=H)
    plain = render_mesh(v, f, outline=False, **kw).astype(int)
    lined = render_mesh(v, f, outline=True, **kw).astype(int)
    diff = np.any(plain != lined, axis=-1)
    assert diff.sum() > 50 and not diff[H // 2, W // 2]
    assert np.all(lined[diff] < plain[diff]) and _coloured(plain.astype(np.uint8))[diff].all()


def test_torch_inputs_and_vertex_colours() -> None:
    torch = pytest.importorskip("torch")
    v, f = _quad(-1.0, 1.0, -1.0, 1.0, 0.0)
    cols = np.tile([[0.0, 1.0, 0.0]], (4, 1))
    kw = dict(eye=(0, 0, 5), target=(0, 0, 0), up=(0, 1, 0), width=W, height=H, ambient=1.0)
    a = render_mesh(torch.tensor(v), torch.tensor(f), colors=torch.tensor(cols), **kw)
    b = render_mesh(v, f, colors=cols, **kw)
    np.testing.assert_array_equal(a, b)
    assert tuple(a[H // 2, W // 2]) == (0, 255, 0)


def test_standard_views_put_fingers_up() -> None:
    views = standard_views((0.08, 0.0, 0.0), 0.5)
    assert {"palm", "back", "side", "three_quarter"} <= set(views)
    assert views["palm"][0][1] > 0 > views["back"][0][1]
    for eye, target, up in [*views.values(), *orbit_views((0.08, 0, 0), 0.5, n=6)]:
        assert math.isclose(np.linalg.norm(eye - target), 0.5)
        R, t, K = camera(eye, target, up)
        pts = np.array([[0.0, 0.0, 0.0], [0.16, 0.0, 0.0]]) @ R.T + t  # wrist, fingertip
        v = K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]
        assert v[1] < v[0]  # fingertips above the wrist in the image


def test_save_png_round_trip(tmp_path) -> None:
    img = np.random.default_rng(0).integers(0, 256, (17, 23, 3), dtype=np.uint8)
    path = save_png(img, tmp_path / "a" / "b" / "x.png")
    back = np.asarray(Image.open(path))
    assert back.shape == (17, 23, 3) and back.dtype == np.uint8
    np.testing.assert_array_equal(back, img)


def test_grid_tiles_and_captions() -> None:
    tiles = [np.full((20, 30, 3), i * 40, dtype=np.uint8) for i in range(5)]
    g = grid(tiles, cols=3)
    assert g.shape == (40, 90, 3)
    np.testing.assert_array_equal(g[20:40, 30:60], tiles[4])
    assert (g[20:, 60:] == 255).all()
    gc = grid(tiles, cols=3, captions=["a", "b", "c", "d", "e"])
    assert (gc != g).any() and gc.shape == g.shape
    with pytest.raises(ValueError):
        grid([tiles[0], np.zeros((5, 5, 3), np.uint8)], cols=2)
