"""Export a teleop recording (``.gstl``) to MCAP, so that Foxglove (or any MCAP reader) opens it.

``gshoi teleop-export REC.gstl OUT.mcap`` (:func:`recording_to_mcap`). Every message is JSON
(``message_encoding`` ``json``) with a JSON schema (``encoding`` ``jsonschema``); the channels are
in docs/formats.md ("MCAP export"):

========================  =========================  ==========================================
topic                     schema                     one message per
========================  =========================  ==========================================
``/tracker/frame``        ``gshoi.teleop.TrackerFrame``  raw tracker frame (keypoints, confidence)
``/tracker/hand``         ``foxglove.SceneUpdate``   raw frame: keypoint spheres + bone lines (3D)
``/teleop/tick``          ``gshoi.teleop.Tick``      control tick (state, flags, latency)
``/teleop/ik_pose``       ``gshoi.teleop.HandPose``  tick with an IK solution (16×3 axis-angle)
``/teleop/denoised``      ``gshoi.teleop.HandPose``  tick with the trigger's denoised pose
``/servo/target``         ``gshoi.teleop.JointState``  tick with a retargeted target
``/servo/command``        ``gshoi.teleop.JointState``  tick: the loop's command to the servos
``/teleop/events``        ``gshoi.teleop.Event``     recorded event (trigger, release, ...)
========================  =========================  ==========================================

``log_time`` and ``publish_time`` are the recorded times in ns (the recording host's monotonic
clock: a frame's receipt time, a tick's time, an event's ``t``); ``sequence`` is the frame's
seq or the tick's index. NaN/Inf (absent values) are written as ``null``. The recording's
header and end summary go into an MCAP metadata record ``gshoi.recording``. A torn tail (a
recording cut by ``kill -9``) exports what is readable; the returned counts say so.

The ``mcap`` package is optional (``pip install 'gshoi[mcap]'``) and imported only here.
"""

from __future__ import annotations

import heapq
import json
import logging
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.errors import GshoiError, require
from gshoi.hand.topology import BONE_CHILD_KEYPOINT, BONE_PARENT_KEYPOINT, KEYPOINT_NAMES

from .record import FLAG_CONNECTED, FLAG_NEW_FRAME, FLAG_TRIGGER, Recording, read_recording

log = logging.getLogger(__name__)

FRAME_ID = "tracker"  # the tracker's frame (metres); Foxglove's 3D panel uses it as the root

_NUM = {"type": ["number", "null"]}
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
    "required": ["sec", "nsec"],
}
_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_ARR = {"type": "array", "items": _NUM}
_ARR3 = {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}}


def _obj(props: dict[str, Any], title: str) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props, "required": sorted(props)}


#: The JSON schemas (name → schema), see the module docstring.
SCHEMAS: dict[str, dict[str, Any]] = {
    "gshoi.teleop.TrackerFrame": _obj(
        {
            "timestamp": _TIME,
            "t": _NUM,
            "seq": {"type": "integer"},
            "device_time": _NUM,
            "side": {"type": "string", "enum": ["right", "left"]},
            "keypoint_names": {"type": "array", "items": {"type": "string"}},
            "keypoints": _ARR3,
            "confidence": _ARR,
        },
        "A raw tracker frame: 21 keypoints (m, MediaPipe order) and their confidence",
    ),
    "gshoi.teleop.Tick": _obj(
        {
            "timestamp": _TIME,
            "t": _NUM,
            "index": {"type": "integer"},
            "frame_time": _NUM,
            "frame_seq": {"type": "integer"},
            "state": {"type": "string"},
            "state_code": {"type": "integer"},
            "new_frame": {"type": "boolean"},
            "connected": {"type": "boolean"},
            "trigger": {"type": "boolean"},
            "latency_ms": _NUM,
        },
        "One control tick: the safety state, flags and latency (null: no servo write for a new frame)",
    ),
    "gshoi.teleop.HandPose": _obj(
        {"timestamp": _TIME, "t": _NUM, "pose": _ARR3, "trans": _ARR},
        "A hand pose: 16 axis-angle rotations (MANO order, rad) and the wrist translation (m)",
    ),
    "gshoi.teleop.JointState": _obj(
        {
            "header": {
                "type": "object",
                "properties": {"stamp": _TIME, "frame_id": {"type": "string"}},
            },
            "name": {"type": "array", "items": {"type": "string"}},
            "position": _ARR,
        },
        "Joint angles (rad) by joint name, laid out like sensor_msgs/JointState",
    ),
    "gshoi.teleop.Event": _obj(
        {"timestamp": _TIME, "kind": {"type": "string"}, "tick": {"type": ["integer", "null"]}},
        "A recorded event (trigger, release, denoise_ready) with its recorded fields",
    ),
    # Foxglove's own schema (abridged to the fields written here): the 3D panel draws it.
    "foxglove.SceneUpdate": {
        "title": "foxglove.SceneUpdate",
        "type": "object",
        "properties": {
            "deletions": {"type": "array"},
            "entities": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "timestamp": _TIME,
                        "frame_id": {"type": "string"},
                        "id": {"type": "string"},
                        "lifetime": _TIME,
                        "frame_locked": {"type": "boolean"},
                        "spheres": {"type": "array"},
                        "lines": {"type": "array"},
                    },
                },
            },
        },
    },
}

#: topic → schema name.
TOPICS: dict[str, str] = {
    "/tracker/frame": "gshoi.teleop.TrackerFrame",
    "/tracker/hand": "foxglove.SceneUpdate",
    "/teleop/tick": "gshoi.teleop.Tick",
    "/teleop/ik_pose": "gshoi.teleop.HandPose",
    "/teleop/denoised": "gshoi.teleop.HandPose",
    "/servo/target": "gshoi.teleop.JointState",
    "/servo/command": "gshoi.teleop.JointState",
    "/teleop/events": "gshoi.teleop.Event",
}

_Msg = tuple[int, int, str, dict[str, Any], int]  # log_time ns, order, topic, body, sequence


def _ns(t: float, where: str) -> int:
    if not math.isfinite(t) or t < 0:
        raise GshoiError(f"{where}: time {t!r} s cannot be an MCAP log time (finite, ≥ 0)")
    return round(t * 1e9)


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _num(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _list(a: np.ndarray) -> list:
    """An array as nested lists, NaN/Inf as None."""
    a = np.asarray(a, dtype=np.float64)
    return np.where(np.isfinite(a), a, None).tolist()


def _scene(kp: np.ndarray, ns: int, side: str) -> dict[str, Any]:
    """A Foxglove SceneUpdate: a sphere per finite keypoint, a LINE_LIST of the finite bones."""
    ok = np.isfinite(kp).all(1)
    color = (
        {"r": 0.1, "g": 0.6, "b": 1.0, "a": 1.0}
        if side == "right"
        else {"r": 1.0, "g": 0.5, "b": 0.1, "a": 1.0}
    )
    ident = {
        "position": {"x": 0.0, "y": 0.0, "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
    }

    def pt(i: int) -> dict[str, float]:
        return {"x": float(kp[i, 0]), "y": float(kp[i, 1]), "z": float(kp[i, 2])}

    spheres = [
        {"pose": {**ident, "position": pt(i)}, "size": {"x": 0.008, "y": 0.008, "z": 0.008}, "color": color}
        for i in range(len(kp))
        if ok[i]
    ]
    points = []
    for p, c in zip(BONE_PARENT_KEYPOINT.tolist(), BONE_CHILD_KEYPOINT.tolist(), strict=True):
        if ok[p] and ok[c]:
            points += [pt(p), pt(c)]
    lines = [
        {
            "type": 2,  # LINE_LIST: each pair of points is a bone
            "pose": ident,
            "thickness": 0.003,
            "scale_invariant": False,
            "points": points,
            "color": color,
            "colors": [],
            "indices": [],
        }
    ]
    entity = {
        "timestamp": _stamp(ns),
        "frame_id": FRAME_ID,
        "id": f"hand_{side}",
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": spheres,
        "cylinders": [],
        "lines": lines,
        "triangles": [],
        "texts": [],
        "models": [],
    }
    return {"deletions": [], "entities": [entity]}


def _frames(rec: Recording) -> Iterator[_Msg]:
    names = list(KEYPOINT_NAMES)
    for i in range(len(rec.frame_time)):
        t = float(rec.frame_time[i])
        ns = _ns(t, f"{rec.path}: frames.timestamp[{i}]")
        seq = int(rec.frame_seq[i])
        side = str(rec.frame_side[i])
        yield (
            ns,
            0,
            "/tracker/frame",
            {
                "timestamp": _stamp(ns),
                "t": t,
                "seq": seq,
                "device_time": _num(rec.frame_device_time[i]),
                "side": side,
                "keypoint_names": names,
                "keypoints": _list(rec.keypoints[i]),
                "confidence": _list(rec.confidence[i]),
            },
            seq,
        )
        yield ns, 1, "/tracker/hand", _scene(rec.keypoints[i], ns, side), seq


def _ticks(rec: Recording) -> Iterator[_Msg]:
    from .safety import STATES

    T = rec.ticks
    names = list(rec.joint_names)
    for i in range(rec.num_ticks):
        t = float(T["t"][i])
        ns = _ns(t, f"{rec.path}: ticks.t[{i}]")
        stamp = _stamp(ns)
        idx = int(T["index"][i])
        flags = int(T["flags"][i])
        lat = float(T["latency_s"][i])
        yield (
            ns,
            2,
            "/teleop/tick",
            {
                "timestamp": stamp,
                "t": t,
                "index": idx,
                "frame_time": _num(T["frame_time"][i]),
                "frame_seq": int(T["seq"][i]),
                "state": STATES[int(T["state"][i])],
                "state_code": int(T["state"][i]),
                "new_frame": bool(flags & FLAG_NEW_FRAME),
                "connected": bool(flags & FLAG_CONNECTED),
                "trigger": bool(flags & FLAG_TRIGGER),
                "latency_ms": _num(lat * 1e3),
            },
            idx,
        )
        for topic, pose, trans in (
            ("/teleop/ik_pose", "ik_pose", "ik_trans"),
            ("/teleop/denoised", "denoised_pose", "denoised_trans"),
        ):
            if np.isfinite(T[pose][i]).all():
                body = {"timestamp": stamp, "t": t, "pose": _list(T[pose][i]), "trans": _list(T[trans][i])}
                yield ns, 3, topic, body, idx
        for topic, key in (("/servo/target", "target"), ("/servo/command", "command")):
            if np.isfinite(T[key][i]).all():
                body = {
                    "header": {"stamp": stamp, "frame_id": ""},
                    "name": names,
                    "position": _list(T[key][i]),
                }
                yield ns, 4, topic, body, idx


def _events(rec: Recording) -> Iterator[_Msg]:
    for i, ev in enumerate(rec.events):
        t = ev.get("t")
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
            log.warning("%s: event %d (%s) has no time; it is not exported", rec.path, i, ev.get("kind"))
            continue
        ns = _ns(float(t), f"{rec.path}: events[{i}].t")
        tick = ev.get("tick")
        body = {**ev, "timestamp": _stamp(ns), "kind": str(ev.get("kind")), "tick": tick}
        seq = tick if isinstance(tick, int) and not isinstance(tick, bool) and 0 <= tick < 2**32 else 0
        yield ns, 5, "/teleop/events", body, seq


def recording_to_mcap(rec_path: str | Path, out_path: str | Path) -> dict[str, Any]:
    """Write the recording ``rec_path`` as MCAP to ``out_path`` (atomically); returns the counts:
    messages per topic, frames, ticks, events, whether the recording was torn or clean, and the
    MCAP's size in bytes. Raises :class:`gshoi.errors.MissingDependencyError` without ``mcap``."""
    from gshoi import __version__
    from gshoi.io import atomic_path

    rec_path, out_path = Path(rec_path), Path(out_path)
    if out_path.suffix.lower() != ".mcap":
        raise GshoiError(f"{out_path}: the MCAP file's name must end in .mcap")
    if out_path.exists() and out_path.resolve() == rec_path.resolve():
        raise GshoiError(f"{out_path}: the output is the recording itself")
    require("mcap", "mcap")
    from mcap.writer import Writer

    rec = read_recording(rec_path)
    counts = dict.fromkeys(TOPICS, 0)
    with atomic_path(out_path) as tmp, open(tmp, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library=f"gshoi {__version__}")
        schema_ids = {
            name: w.register_schema(name=name, encoding="jsonschema", data=json.dumps(s).encode())
            for name, s in SCHEMAS.items()
        }
        channels = {
            topic: w.register_channel(topic=topic, message_encoding="json", schema_id=schema_ids[name])
            for topic, name in TOPICS.items()
        }
        meta = {"source": rec_path.name, "header": json.dumps(rec.header, default=str)}
        meta.update(torn=str(rec.torn).lower(), dropped_bytes=str(rec.dropped_bytes))
        meta["end"] = json.dumps(rec.end, default=str) if rec.end is not None else ""
        w.add_metadata("gshoi.recording", meta)
        for ns, _, topic, body, seq in heapq.merge(
            _frames(rec), _ticks(rec), _events(rec), key=lambda m: m[:2]
        ):
            data = json.dumps(body, allow_nan=False, separators=(",", ":"), default=str).encode()
            w.add_message(channels[topic], log_time=ns, data=data, publish_time=ns, sequence=seq % 2**32)
            counts[topic] += 1
        w.finish()
    return {
        "path": str(out_path),
        "source": str(rec_path),
        "messages": counts,
        "total_messages": sum(counts.values()),
        "frames": len(rec.frame_time),
        "ticks": rec.num_ticks,
        "events": len(rec.events),
        "clean": rec.clean,
        "torn": rec.torn,
        "dropped_bytes": rec.dropped_bytes,
        "bytes": out_path.stat().st_size,
    }
