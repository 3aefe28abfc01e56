"""Teleop recordings: round trip, torn tails, corruption refused by name, fuzzing, replay as a tracker."""

from __future__ import annotations

import json
import struct
import zlib

import numpy as np
import pytest

from gshoi.errors import GshoiError
from gshoi.testing import fuzz
from hardware.teleop.config import TeleopConfig
from hardware.teleop.record import (
    CHUNK_HEAD,
    MAGIC,
    Recorder,
    RecordingError,
    read_recording,
)
from hardware.trackers.base import HandFrame

NAMES = ["a", "b", "c"]


def header() -> dict:
    return {
        "side": "right",
        "rate_hz": 100.0,
        "joint_names": NAMES,
        "lower": [-1.0] * 3,
        "upper": [1.0] * 3,
        "max_step_rad": 0.1,
        "start_position": [0.0, 0.1, 0.2],
        "config": TeleopConfig(rate_hz=100.0).to_dict(),
    }


def write(path, n: int = 20, close: bool = True, seed: int = 0):
    rng = np.random.default_rng(seed)
    rec = Recorder(path, header(), flush_s=0.01)
    frames = []
    for k in range(n):
        f = HandFrame(1.0 + k * 0.01, rng.normal(0, 0.05, (21, 3)), rng.random(21), "right", "test", k + 1)
        frames.append(f)
        rec.frame(f)
        rec.tick(
            k,
            1.0 + k * 0.01,
            f.timestamp,
            f.seq,
            2,
            3,
            0.004,
            ik_pose=rng.normal(size=(16, 3)),
            ik_trans=rng.normal(size=3),
            target=rng.normal(size=3),
            command=rng.uniform(-1, 1, 3),
        )
        if k == 5:
            rec.event("trigger", tick=k, t=f.timestamp)
    rec.close({"ticks": n} if close else None)
    return frames


def test_round_trip(tmp_path):
    p = tmp_path / "r.gstl"
    frames = write(p)
    r = read_recording(p)
    assert r.clean and not r.torn and r.dropped_bytes == 0 and r.end == {"ticks": 20}
    assert r.joint_names == tuple(NAMES) and r.num_ticks == 20 and len(r.frame_time) == 20
    assert np.array_equal(r.keypoints, np.stack([f.keypoints for f in frames]))
    assert np.array_equal(r.frame_seq, np.arange(1, 21)) and list(r.frame_tick) == list(range(20))
    assert np.isnan(r.ticks["denoised_pose"]).all() and r.ticks["command"].shape == (20, 3)
    assert r.events == [{"kind": "trigger", "tick": 5, "t": frames[5].timestamp}]
    with pytest.raises(GshoiError, match="never overwritten"):
        Recorder(p, header())


def test_a_torn_tail_reads_up_to_the_cut_and_reports_what_it_dropped(tmp_path):
    p = tmp_path / "r.gstl"
    write(p, close=False)
    data = p.read_bytes()
    full = read_recording(p)
    hdr_end = len(MAGIC) + CHUNK_HEAD.size + CHUNK_HEAD.unpack_from(data, len(MAGIC))[1]
    for cut in np.random.default_rng(0).integers(hdr_end, len(data), 25):
        q = tmp_path / f"cut{cut}.gstl"
        q.write_bytes(data[:cut])
        r = read_recording(q)
        assert not r.clean and r.num_ticks <= full.num_ticks
        assert np.array_equal(r.ticks["command"], full.ticks["command"][: r.num_ticks])
        assert r.dropped_bytes == (cut - sum_chunks(data[:cut])) and (r.torn == (r.dropped_bytes > 0))


def sum_chunks(data: bytes) -> int:
    """Bytes of complete chunks (an independent walk of the layout)."""
    pos = len(MAGIC)
    while pos + CHUNK_HEAD.size <= len(data):
        _, n, _ = CHUNK_HEAD.unpack_from(data, pos)
        if pos + CHUNK_HEAD.size + n > len(data):
            break
        pos += CHUNK_HEAD.size + n
    return pos


def test_corruption_before_the_tail_is_refused_naming_the_file(tmp_path):
    p = tmp_path / "r.gstl"
    write(p)
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x40
    q = tmp_path / "bad.gstl"
    q.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"bad\.gstl.*(CRC|chunk)"):
        read_recording(q)
    q.write_bytes(b"not a recording")
    with pytest.raises(RecordingError, match=r"bad\.gstl: magic"):
        read_recording(q)


def _header_mutator(b: bytes, rng):
    """Mutate the header's JSON (and fix its CRC), so that validation, not the CRC, must catch it."""
    pos = len(MAGIC)
    kind, n, _ = CHUNK_HEAD.unpack_from(b, pos)
    payload = b[pos + CHUNK_HEAD.size : pos + CHUNK_HEAD.size + n]
    edit = fuzz._json_mutator(payload, rng)
    if edit is None:
        return None
    new, how, fld = edit
    head = CHUNK_HEAD.pack(kind, len(new), zlib.crc32(kind + new))
    return b[:pos] + head + new + b[pos + CHUNK_HEAD.size + n :], f"header {how}", fld


def _validate(r) -> None:
    kp, conf = r.keypoints, r.confidence
    assert (np.abs(kp[np.isfinite(kp)]) < 1e3).all() and np.isfinite(r.ticks["command"]).all()
    c = conf[np.isfinite(conf)]
    assert np.isfinite(r.frame_time).all() and ((c >= 0) & (c <= 1)).all()
    assert len(r.ticks["t"]) < 2 or (np.diff(r.ticks["t"]) > 0).all()
    assert r.dropped_bytes >= 0
    TeleopConfig.from_dict(r.header["config"])


def test_fuzzed_recordings_read_or_are_refused_by_name(tmp_path):
    p = tmp_path / "seed.gstl"
    write(p, n=12)
    seed = p.read_bytes()
    target = fuzz.Target(
        "teleop_recording",
        read_recording,
        lambda: [fuzz.Sample({"run.gstl": seed}, entry="run.gstl")],
        _validate,
        mutators={".gstl": (_header_mutator,)},
    )
    fuzz.assert_clean(target, 300, seed=0)


def test_replay_tracker_plays_a_recording(tmp_path):
    from hardware.trackers.factory import open_tracker

    p = tmp_path / "r.gstl"
    frames = write(p)
    import time

    with open_tracker(f"replay:{p}?speed=4") as tr:
        end = time.monotonic() + 5.0
        while not tr.finished and time.monotonic() < end:
            time.sleep(0.01)
        got = tr.drain()
    assert len(got) == 20 and tr.recording is not None and np.isclose(tr.fps, 400.0)
    assert np.array_equal(got[-1].keypoints, frames[-1].keypoints)


def test_header_fields_are_checked(tmp_path):
    p = tmp_path / "r.gstl"
    h = {"format": "gshoi-teleop-log", "version": 1, **header(), "start_position": [0.0, float("nan")]}
    body = json.dumps(h).encode()
    p.write_bytes(MAGIC + struct.pack("<cII", b"H", len(body), zlib.crc32(b"H" + body)) + body)
    with pytest.raises(RecordingError, match=r"r\.gstl: header\.start_position"):
        read_recording(p)
