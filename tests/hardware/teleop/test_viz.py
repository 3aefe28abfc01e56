"""The rerun live view (hardware/teleop/viz.py): what it logs, into a recording fake of the rerun
API; that the observer never blocks on a stuck viewer thread; the CLI wiring; and, when
rerun-sdk is installed (the optional [viz] extra), a real .rrd read back with rerun's own CLI."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest

from gshoi.errors import GshoiError
from hardware.teleop.viz import RerunView, parse_view_spec
from hardware.trackers.base import HandFrame

NAMES = [f"j{i}" for i in range(16)]
#: MediaPipe's hand: wrist → thumb, index, middle, ring, pinky (written out, not derived).
FINGERS = [[0, 1, 2, 3, 4], [0, 5, 6, 7, 8], [0, 9, 10, 11, 12], [0, 13, 14, 15, 16], [0, 17, 18, 19, 20]]


class Archetype:
    def __init__(self, kind: str, *args, **kwargs) -> None:
        self.kind, self.args, self.kwargs = kind, args, kwargs


class FakeStream:
    """Records every call of a rerun RecordingStream; ``gate`` (an Event) makes ``log`` hang."""

    def __init__(self, app_id: str, gate: threading.Event | None = None, fail_after: int | None = None):
        self.app_id, self.gate, self.fail_after = app_id, gate, fail_after
        self.calls: list[tuple] = []
        self.time: float | None = None
        self.entered = threading.Event()

    def save(self, path) -> None:
        self.calls.append(("save", str(path)))

    def spawn(self) -> None:
        self.calls.append(("spawn",))

    def set_time(self, timeline: str, *, duration: float) -> None:
        assert timeline == "time"
        self.time = duration

    def log(self, path: str, entity: Archetype, static: bool = False) -> None:
        self.entered.set()
        if self.gate is not None:
            self.gate.wait()
        if self.fail_after is not None and len(self.logs()) >= self.fail_after:
            raise RuntimeError("the viewer went away")
        self.calls.append(("log", path, entity, None if static else self.time))

    def flush(self, timeout_sec: float) -> None:
        self.calls.append(("flush",))

    def disconnect(self) -> None:
        self.calls.append(("disconnect",))

    def logs(self, path: str | None = None) -> list[tuple]:
        return [c for c in self.calls if c[0] == "log" and (path is None or c[1] == path)]


def fake_rr(**stream_kw) -> types.SimpleNamespace:
    rr = types.SimpleNamespace(streams=[])

    def stream(app_id):
        s = FakeStream(app_id, **stream_kw)
        rr.streams.append(s)
        return s

    rr.RecordingStream = stream
    for kind in ("Points3D", "LineStrips3D", "Scalars", "SeriesLines", "Mesh3D", "Transform3D"):
        setattr(rr, kind, lambda *a, _k=kind, **kw: Archetype(_k, *a, **kw))
    return rr


def hand(k: float) -> np.ndarray:
    rng = np.random.default_rng(int(k))
    return rng.normal(0, 0.05, (21, 3))


def test_view_specs():
    assert parse_view_spec("rerun") is None
    assert parse_view_spec("rerun:run.rrd") == Path("run.rrd")
    for bad, msg in (
        ("foxglove", "give rerun"),
        ("rerun:", "give rerun"),
        ("rerun:x.txt", ".rrd"),
        ("rerun:/no/such/dir/x.rrd", "does not exist"),
    ):
        with pytest.raises(GshoiError, match=msg):
            parse_view_spec(bad)


def test_the_view_logs_hands_bones_object_commands_and_timing():
    rr = fake_rr()
    now = [0.0]
    frames: list[HandFrame | None] = [None]
    verts, faces = np.eye(3), np.array([[0, 1, 2]])
    pose = np.eye(4)
    pose[:3, 3] = [0.1, 0.2, 0.3]
    view = RerunView(
        "v.rrd",
        NAMES,
        frame_source=lambda: frames[0],
        object_points=verts,
        object_faces=faces,
        object_pose=pose,
        rr=rr,
        max_hz=1000.0,
        clock=lambda: now[0],
    )
    s = rr.streams[0]
    sent = []
    for n in range(10):  # ticks 10 ms apart; a new tracker frame every other tick, 3 ms old
        t = 1.0 + 0.01 * n
        raw = hand(n)
        if n % 2 == 0:
            frames[0] = HandFrame(t - 0.003, raw, np.ones(21), "right", "test", n + 1)
        now[0] = t
        kp = raw + 0.001 if n % 2 == 0 else None
        if n == 4:
            kp[6] = np.nan  # index PIP lost: the index strip breaks in two
        view(t, np.full(16, 0.1 * n), kp)
        sent.append((t, kp, frames[0].keypoints))
    stats = view.close()
    assert stats == {
        "viewer": "rerun",
        "save": "v.rrd",
        "ticks": 10,
        "offered": 10,
        "dropped": 0,
        "logged": 10,
        "queued": 0,
        "error": None,
    }
    assert s.calls[0] == ("save", "v.rrd") and s.calls[-2:] == [("flush",), ("disconnect",)]
    (names,) = s.logs("robot/command")[:1]
    assert names[2].kind == "SeriesLines" and names[2].kwargs["names"] == NAMES and names[3] is None
    tf, mesh = s.logs("world/object")
    assert tf[2].kwargs["translation"].tolist() == [0.1, 0.2, 0.3] and tf[3] is None
    assert mesh[2].kind == "Mesh3D" and mesh[2].kwargs["triangle_indices"].tolist() == [[0, 1, 2]]

    cmds = s.logs("robot/command")[1:]
    assert [c[3] for c in cmds] == [t for t, _, _ in sent]
    assert [c[2].args[0].tolist() for c in cmds] == [[0.1 * n] * 16 for n in range(10)]
    hands = s.logs("world/hand/bones")
    assert len(hands) == 5 and [h[3] for h in hands] == [sent[n][0] for n in (0, 2, 4, 6, 8)]
    strips = hands[0][2].args[0]
    kp0 = sent[0][1]
    assert len(strips) == 5 and all(np.array_equal(a, kp0[f]) for a, f in zip(strips, FINGERS, strict=True))
    broken = hands[2][2].args[0]  # frame 4: [0, 5] and [7, 8] instead of the index finger
    kp4 = sent[4][1]
    expected = [FINGERS[0], [0, 5], [7, 8], *FINGERS[2:]]
    assert [a.tolist() for a in broken] == [kp4[f].tolist() for f in expected]
    pts = s.logs("world/hand/keypoints")
    assert [len(p[2].args[0]) for p in pts] == [21, 21, 20, 21, 21]
    raw = s.logs("world/tracker/keypoints")  # each tracker frame once
    assert len(raw) == 5 and np.array_equal(raw[1][2].args[0], sent[2][2])
    lat = [c[2].args[0] for c in s.logs("timing/latency_ms")]
    assert lat == pytest.approx([3.0] * 5)
    dt = [c[2].args[0] for c in s.logs("timing/tick_dt_ms")]
    assert dt == pytest.approx([10.0] * 9)


def test_the_view_rate_caps_what_it_queues():
    rr = fake_rr()
    view = RerunView(None, NAMES, rr=rr, max_hz=30.0)
    for n in range(120):  # 1 s of 120 Hz ticks; items are due on ticks 0, 4, 8, ...
        view(n / 120.0, np.zeros(16), hand(n) if n % 4 == 1 else None)  # hands accepted in between
    stats = view.close()
    assert rr.streams[0].calls[0] == ("spawn",)
    assert stats["ticks"] == 120 and stats["offered"] == stats["logged"] == 30
    hands = rr.streams[0].logs("world/hand/keypoints")  # each item shows the hand accepted before it
    assert [h[3] for h in hands] == pytest.approx([n / 120.0 for n in range(4, 120, 4)])
    assert all(
        np.array_equal(h[2].args[0], hand(n - 3)) for h, n in zip(hands, range(4, 120, 4), strict=True)
    )
    dts = [c[2].args[0] for c in rr.streams[0].logs("timing/tick_dt_ms")]
    assert dts == pytest.approx([1000 / 120] * 29)


def test_a_stuck_viewer_never_blocks_the_observer():
    rr = fake_rr()
    view = RerunView(None, NAMES[:2], rr=rr, queue_size=4, max_hz=1e6)
    s = rr.streams[0]
    hang = threading.Event()  # from now on log() hangs: the viewer thread sticks on its first item
    s.gate = hang
    s.entered.clear()
    worst = 0.0
    try:
        for n in range(200):
            a = time.perf_counter()
            view(n * 1e-3, np.zeros(2), hand(n))
            worst = max(worst, time.perf_counter() - a)
            if n == 0:
                assert s.entered.wait(5.0)  # the viewer thread is now stuck in log()
        assert worst < 0.02
        c = view.counts
        assert c["offered"] == 200 and c["dropped"] == 200 - 1 - 4 and c["logged"] == 0
        a = time.perf_counter()
        stats = view.close(timeout=0.2)
        assert time.perf_counter() - a < 1.0 and "did not finish" in stats["error"]
    finally:
        hang.set()
    view._thread.join(5.0)
    assert not view._thread.is_alive()


def test_a_failing_viewer_is_given_up_and_the_observer_goes_on():
    rr = fake_rr(fail_after=3)  # the static SeriesLines, then two logs, then it raises
    view = RerunView(None, NAMES, rr=rr, max_hz=1e6)
    for n in range(50):
        view(n * 0.01, np.zeros(16), None)
        time.sleep(0.001)
    stats = view.close()
    assert "the viewer went away" in stats["error"] and stats["logged"] < 50


def test_without_rerun_the_view_names_the_extra(monkeypatch):
    from gshoi.errors import MissingDependencyError

    monkeypatch.setitem(sys.modules, "rerun", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'gshoi\[viz\]'"):
        RerunView(None, NAMES)


def test_teleop_view_flag_logs_a_live_run(tmp_path, monkeypatch):
    """`gshoi teleop --view rerun:FILE.rrd` with a synthetic tracker, the rerun module faked."""
    from gshoi.cli.main import main

    rr = fake_rr()
    monkeypatch.setitem(sys.modules, "rerun", types.ModuleType("rerun"))
    sys.modules["rerun"].__dict__.update(vars(rr))
    out, stats_path = tmp_path / "view.rrd", tmp_path / "s.json"
    argv = ["teleop", "--tracker", "synthetic:0", "--servo", "none", "--seconds", "1.5", "--quiet"]
    argv += ["--object", "shape:sphere", "--view", f"rerun:{out}", "--stats", str(stats_path)]
    assert main(argv) == 0
    stats = json.loads(stats_path.read_text())
    v = stats["view"]
    assert v["error"] is None and v["save"] == str(out) and stats["observer_errors"] == 0
    assert v["ticks"] == stats["ticks"] and 20 <= v["offered"] <= 1.5 * 30 + 2
    assert v["logged"] + v["dropped"] == v["offered"]
    s = sys.modules["rerun"].streams[0]
    assert s.calls[0] == ("save", str(out))
    assert len(s.logs("world/tracker/keypoints")) > 10 and len(s.logs("world/hand/bones")) > 10
    assert s.logs("world/object")[1][2].kind == "Mesh3D"
    lat = [c[2].args[0] for c in s.logs("timing/latency_ms")]
    assert lat and all(0 <= x < 1000 for x in lat)


def test_teleop_view_refuses_bad_specs_before_the_run(tmp_path, monkeypatch, capsys):
    from gshoi.cli.main import main

    monkeypatch.setitem(sys.modules, "rerun", None)
    base = ["teleop", "--tracker", "synthetic:0", "--servo", "none", "--seconds", "0.1", "--quiet"]
    assert main([*base, "--view", "rerun:x.png"]) == 2
    assert ".rrd" in capsys.readouterr().err
    assert main([*base, "--view", f"rerun:{tmp_path / 'v.rrd'}"]) == 2
    assert "gshoi[viz]" in capsys.readouterr().err


def test_a_real_rerun_file_is_written_and_reads_back(tmp_path, monkeypatch):
    """Only with rerun-sdk installed (the [viz] extra; not in the lock)."""
    rr = pytest.importorskip("rerun")
    rerun_cli = pytest.importorskip("rerun_cli")
    monkeypatch.setenv("RERUN_ANALYTICS", "0")
    path = tmp_path / "view.rrd"
    frames: list[HandFrame | None] = [None]
    view = RerunView(path, NAMES, rr=rr, frame_source=lambda: frames[0], object_points=np.eye(3), max_hz=1e3)
    for n in range(40):
        frames[0] = HandFrame(time.monotonic(), hand(n), np.ones(21), "right", "test", n + 1)
        view(n * 0.01, np.full(16, 0.01 * n), hand(n) + 0.01)
        time.sleep(0.002)
    stats = view.close()
    assert stats["error"] is None and stats["logged"] + stats["dropped"] == 40 and stats["logged"] > 0
    exe = str(Path(rerun_cli.__file__).parent / "rerun")
    run = subprocess.run([exe, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    text = subprocess.run([exe, "rrd", "print", str(path)], capture_output=True, text=True, timeout=60).stdout
    rows: dict[str, int] = {}
    for line in text.splitlines():
        if " rows " in line and " - /" in line:
            n = int(line.split(" with ", 1)[1].split(" rows", 1)[0])
            entity = line.split(" - /", 1)[1].split(" - ", 1)[0]
            rows[entity] = rows.get(entity, 0) + n
    logged = stats["logged"]
    assert rows["world/hand/bones"] == rows["world/hand/keypoints"] == logged
    assert rows["world/tracker/keypoints"] == logged and rows["world/object"] >= 1
    assert rows["robot/command"] == logged + 1  # the series' names, then one row per item
