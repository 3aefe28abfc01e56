"""Fault injection through the emulators, with counted outcomes.

The one place for the reliability runs of ``bench/reliability_devices.py`` and its quick, seeded
subset in ``tests/hardware/emulators/test_faults.py``. Everything goes through the real protocols: Leap
JSON over the WebSocket emulator, LucidGloves lines over the pty glove, HID reports through the
tracker's injected transport, DYNAMIXEL packets through the bus emulator and the unmodified SDK.

* :func:`fuzz_leap`, :func:`fuzz_glove`, :func:`fuzz_hid`: seeded malformed messages of every kind
  in :data:`LEAP_KINDS`, :data:`GLOVE_KINDS`, :data:`HID_KINDS` (each names the counter it must
  land in), mixed with valid ones; the tracker's counters must match exactly and its reader must
  survive (``crashes`` = unexpected exceptions + a dead reader).
* :func:`reconnect_leap`, :func:`reconnect_glove`, :func:`reconnect_hid`: disconnects (an aborted
  connection, a service restart, an unplugged cable) — time from the device being back to the
  next frame, and whether :meth:`~hardware.trackers.base.Tracker.status` held the last frame
  meanwhile.
* :func:`fuzz_servo`: random targets (out of limits, jumps, NaN/Inf/huge) under reply drops, CRC
  errors, garbage, latency/jitter, late replies and servos that die and come back; :class:`WireSafetyMonitor`
  checks every Goal Position the emulated servos *received* against the joint limits and the
  per-step cap.
* :func:`signal_runs`: a child process drives the hand (:func:`servo_child_main`, or a command
  such as ``gshoi servo play``) and is interrupted by SIGINT, SIGTERM or an exception at a random
  point; afterwards every servo's Torque Enable must read 0.

Modules: ``messages``, ``reconnect``, ``servo``, ``signals``, ``esp32`` (and ``common``). Each
function returns a JSON-safe dict of counts. Nothing here is needed at run time.
"""

from hardware.emulators.faults.common import LEAP_HAND_CONFIG, OUTCOME_KEYS, REPO_ROOT
from hardware.emulators.faults.esp32 import esp32_detection
from hardware.emulators.faults.messages import (
    GLOVE_KINDS,
    HID_KINDS,
    HID_LAYOUT,
    LEAP_KINDS,
    ScriptedHidTransport,
    UnpluggableHidGlove,
    fuzz_glove,
    fuzz_hid,
    fuzz_leap,
    hid_layout,
    hid_report,
)
from hardware.emulators.faults.reconnect import reconnect_glove, reconnect_hid, reconnect_leap
from hardware.emulators.faults.servo import WireSafetyMonitor, fuzz_config, fuzz_servo, random_target
from hardware.emulators.faults.signals import (
    CHILD_MODES,
    RaisingBus,
    child_command,
    child_env,
    servo_child_main,
    signal_runs,
)

__all__ = [
    "CHILD_MODES",
    "GLOVE_KINDS",
    "HID_KINDS",
    "HID_LAYOUT",
    "LEAP_HAND_CONFIG",
    "LEAP_KINDS",
    "OUTCOME_KEYS",
    "REPO_ROOT",
    "RaisingBus",
    "ScriptedHidTransport",
    "UnpluggableHidGlove",
    "WireSafetyMonitor",
    "child_command",
    "child_env",
    "esp32_detection",
    "fuzz_config",
    "fuzz_glove",
    "fuzz_hid",
    "fuzz_leap",
    "fuzz_servo",
    "hid_layout",
    "hid_report",
    "random_target",
    "reconnect_glove",
    "reconnect_hid",
    "reconnect_leap",
    "servo_child_main",
    "signal_runs",
]
