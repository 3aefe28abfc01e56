"""Force feedback (hardware/teleop/haptics.py): the mapping, the rate limit, and the real
LucidGloves protocol through the glove emulator: in range, on the touching finger, zero when far."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from helpers import wait_until

from hardware.teleop.haptics import (
    GLOVE_FINGERS,
    FingertipSdfDepth,
    ForceFeedback,
    ForceFeedbackConfig,
    depth_to_force,
    sim_forces,
)

#: The host → glove force-feedback line of the LucidGloves firmware (alpha encoding).
FF_LINE = re.compile(rb"A(\d+)B(\d+)C(\d+)D(\d+)E(\d+)")


def ff_lines(received: bytes) -> list[list[int]]:
    """Every force-feedback line the glove received; any other line fails the test."""
    out = []
    for raw in received.split(b"\n")[:-1]:
        m = FF_LINE.fullmatch(raw)
        assert m is not None, raw
        out.append([int(g) for g in m.groups()])
    return out


def test_mappings():
    np.testing.assert_allclose(depth_to_force([0.0, 0.005, 0.01, 0.5, np.nan], 0.01), [0, 500, 1000, 1000, 0])
    assert depth_to_force([-0.01] * 5, 0.01).tolist() == [0] * 5
    # LEAP chains (index, middle, ring, thumb) → glove order; the robot has no pinky
    f = sim_forces(np.array([1.0, 4.0, np.nan, 0.5]), ("index", "middle", "ring", "thumb"), 2.0)
    assert f.tolist() == [250.0, 500.0, 1000.0, 0.0, 0.0]
    assert sim_forces(None, (), 2.0).tolist() == [0.0] * 5
    with pytest.raises(Exception, match="full_depth_m"):
        ForceFeedbackConfig(full_depth_m=0.0)


def test_rate_limit_keepalive_stale_and_release_on_close():
    now = [0.0]
    sent: list[list[float]] = []
    cfg = ForceFeedbackConfig(rate_hz=50, max_step=250, keepalive_s=0.5, stale_s=0.25)
    ff = ForceFeedback(lambda v: sent.append(list(v)), None, cfg, clock=lambda: now[0])
    ff.publish([0, 1000, 0, 0, 0])
    for _ in range(6):
        ff.step()
        ff.step()  # a second update within 1/rate writes nothing
        now[0] += 0.02
        ff.publish([0, 1000, 0, 0, 0])
    assert [v[1] for v in sent] == [250, 500, 750, 1000]  # ≤ max_step per write, then unchanged
    n = len(sent)
    now[0] += 0.3  # no new input: stale → the finger is released, rate-limited
    for _ in range(5):
        ff.step()
        now[0] += 0.02
    assert [v[1] for v in sent[n:]] == [750, 500, 250, 0]
    ff.publish([np.nan, -5, 2000, 0, 0])  # bad numbers: NaN → 0, clamped into 0…1000
    ff.step()
    assert sent[-1] == [0, 0, 250, 0, 0]
    ff.close()
    assert sent[-1] == [0.0] * 5  # closing releases every finger at once


def test_glove_receives_real_force_feedback_on_the_touching_finger(pyserial):
    import trimesh

    from gshoi.mesh import MeshSDF
    from hardware.emulators.glove import GloveEmulator, constant_script
    from hardware.trackers.factory import open_tracker

    r = 0.006
    ball = trimesh.creation.icosphere(subdivisions=3, radius=r)
    with GloveEmulator(constant_script([0.2, 0.3, 0.3, 0.3, 0.3]), rate=100) as glove:
        tracker = open_tracker(glove.spec)
        tracker.connect()
        try:
            assert wait_until(lambda: tracker.status("right").frame is not None, 5.0)
            kp = np.asarray(tracker.status("right").frame.keypoints, dtype=np.float64)
            centre = kp[8].copy()  # the ball sits on the index fingertip keypoint
            pose = np.eye(4)
            pose[:3, 3] = centre
            cfg = ForceFeedbackConfig()
            depth = FingertipSdfDepth(MeshSDF(ball.vertices, ball.faces), pose, cfg.pad_radius_m)
            # independent expectation: the analytic sphere
            dist = np.linalg.norm(kp[[4, 8, 12, 16, 20]] - centre, axis=1) - r
            expected = 1000 * np.clip((cfg.pad_radius_m - dist) / cfg.full_depth_m, 0, 1)
            assert expected[1] == 1000 and expected.sum() < 1000 + 1e-9  # only the index touches
            ff = ForceFeedback(tracker.send_force_feedback, depth.forces(cfg.full_depth_m), cfg).start()
            try:

                def publish_until(keypoints, goal, timeout=5.0) -> bool:
                    end = time.monotonic() + timeout
                    while time.monotonic() < end:
                        ff.publish(keypoints)
                        got = glove.force_feedback[-1] if glove.force_feedback else None
                        if got is not None and np.allclose(got, goal, atol=15):
                            return True
                        time.sleep(0.01)
                    return False

                assert publish_until(kp, expected), (glove.force_feedback[-3:], expected)
                far = kp + np.array([1.0, 0.0, 0.0])  # the hand 1 m away: nothing touches
                assert publish_until(far, np.zeros(5)), glove.force_feedback[-3:]
            finally:
                stats = ff.close()
            assert wait_until(lambda: glove.force_feedback and glove.force_feedback[-1] == [0] * 5, 2.0)
        finally:
            tracker.close()
    lines = ff_lines(glove.received)
    assert len(lines) == stats["writes"] >= 6 and stats["write_errors"] == 0
    arr = np.array(lines)
    assert arr.min() >= 0 and arr.max() <= 1000
    assert np.abs(np.diff(arr, axis=0)).max() <= cfg.max_step  # rate-limited, closing aside
    assert arr[:, 1].max() >= 985 and arr[:, [0, 2, 3, 4]].max() <= 15  # the index finger only
    assert len(GLOVE_FINGERS) == arr.shape[1]


def test_grid_sdf_agrees_with_the_exact_sdf_near_the_surface():
    import trimesh

    from gshoi.mesh import MeshSDF
    from hardware.teleop.haptics import GridSdf

    r = 0.03
    ball = trimesh.creation.icosphere(subdivisions=4, radius=r)
    grid = GridSdf.of(ball, margin=0.02, cell=0.003)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(300, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(r - 0.01, r + 0.015, (300, 1))
    exact = MeshSDF(ball.vertices, ball.faces).distance(pts)
    np.testing.assert_allclose(grid.distance(pts), exact, atol=3e-4)
    np.testing.assert_allclose(exact, np.linalg.norm(pts, axis=1) - r, atol=3e-4)  # both vs the analytic ball
    assert np.all(np.isinf(grid.distance(np.array([[0.2, 0, 0], [np.nan, 0, 0]]))))  # outside: far


def test_teleop_cli_drives_the_glove_from_the_tracked_hand_and_an_object_mesh(pyserial, tmp_path):
    """glove emulator → gshoi teleop --servo none --force-feedback --object BALL.obj: the signed
    distance of the tracked fingertips (no simulation) restrains the finger at the object."""
    import json

    import trimesh

    from gshoi.cli.main import main
    from hardware.emulators.glove import GloveEmulator, constant_script
    from hardware.trackers.factory import open_tracker

    ball = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=3, radius=0.006).export(ball)
    with GloveEmulator(constant_script([0.2, 0.3, 0.3, 0.3, 0.3]), rate=100) as glove:
        probe = open_tracker(glove.spec)
        probe.connect()
        try:
            assert wait_until(lambda: probe.status("right").frame is not None, 5.0)
            tip = np.asarray(probe.status("right").frame.keypoints, dtype=np.float64)[8]
        finally:
            probe.close()
        glove.received = b""
        stats_path = tmp_path / "s.json"
        pose = ",".join(f"{x:.6f}" for x in tip) + ",0,0,0"
        rc = main(
            [
                "teleop",
                "--tracker",
                glove.spec,
                "--servo",
                "none",
                "--object",
                str(ball),
                "--object-pose",
                pose,
            ]
            + ["--force-feedback", "--seconds", "2.5", "--quiet", "--stats", str(stats_path)]
        )
        assert rc == 0
        received = bytes(glove.received)
    lines = np.array(ff_lines(received))
    stats = json.loads(stats_path.read_text())["force_feedback"]
    assert len(lines) == stats["writes"] and stats["input_errors"] == 0
    assert lines[:, 1].max() == 1000 and lines[:, [0, 2, 3, 4]].max() == 0  # the index finger only
    assert lines[-1].tolist() == [0] * 5


def test_force_feedback_settings_come_from_the_config_section(tmp_path):
    from gshoi.cli.teleop import force_feedback_config
    from gshoi.errors import GshoiError
    from hardware.teleop.config import TeleopConfig

    path = tmp_path / "teleop.yaml"
    path.write_text("teleop:\n  rate_hz: 90\nforce_feedback:\n  rate_hz: 25\n  max_step: 100\n")
    cfg = force_feedback_config(str(path))
    assert (cfg.rate_hz, cfg.max_step, cfg.full_force_n) == (25.0, 100.0, 2.0)
    assert TeleopConfig.from_yaml(path).rate_hz == 90.0  # the loop reads its own section
    assert force_feedback_config(None) == ForceFeedbackConfig()
    path.write_text("force_feedback:\n  rate_hz: 0\n")
    with pytest.raises(GshoiError, match="rate_hz"):
        force_feedback_config(str(path))
    path.write_text("force_feedback:\n  nonesuch: 1\n")
    with pytest.raises(GshoiError, match="nonesuch"):
        force_feedback_config(str(path))
