"""Shared by the fault-injection runs: paths, outcome counter names, waiting."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[3]
LEAP_HAND_CONFIG = REPO_ROOT / "configs" / "leap_hand.yaml"
#: Counters a tracker message can end in (Leap adds its control messages).
OUTCOME_KEYS = ("frames", "malformed", "out_of_range", "nonfinite", "no_hand", "errors")
LEAP_CONTROL_KEYS = ("handshakes", "events")


def wait_until(pred: Callable[[], bool], timeout: float, poll: float = 0.002) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll)
    return bool(pred())
