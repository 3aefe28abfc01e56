"""ESP32 LucidGloves (0..4095): range detection through the pty glove emulator."""

from __future__ import annotations

import time
from typing import Any


# =============================================================================================
# ESP32 gloves: range detection
# =============================================================================================
def esp32_detection(seconds: float = 1.0, seed: int = 0) -> dict:
    """A default reader (no ``esp32`` option) on an ESP32 glove (0…4095) must detect the range and
    publish frames; on an AVR glove that sends 10 % corrupted lines with values in 1024…2046 it
    must not switch; forced to AVR on an ESP32 glove it must say what to pass."""
    from hardware.emulators.glove import GloveEmulator, sine_script
    from hardware.trackers.lucidgloves import LucidGlovesTracker

    out: dict[str, Any] = {}
    with GloveEmulator(sine_script(1.0), esp32=True, rate=200.0, seed=seed) as emu:
        with LucidGlovesTracker(emu.port) as tr:
            time.sleep(seconds)
            s = tr.stats()
    out["esp32_glove"] = {
        k: s[k] for k in ("messages", "frames", "out_of_range", "malformed", "max_value", "range_detected")
    }
    with GloveEmulator(sine_script(1.0), rate=200.0, out_of_range_every=10, seed=seed) as emu:
        with LucidGlovesTracker(emu.port) as tr:
            time.sleep(seconds)
            s = tr.stats()
            noisy = emu.stats["out_of_range"]
    out["noisy_avr_glove"] = {
        **{k: s[k] for k in ("messages", "frames", "out_of_range", "max_value", "range_detected")},
        "noisy_lines_sent": noisy,
    }
    with GloveEmulator(sine_script(1.0), esp32=True, rate=200.0, seed=seed) as emu:
        with LucidGlovesTracker(emu.port, esp32=False) as tr:
            time.sleep(min(seconds, 0.5))
            s = tr.stats()
    out["esp32_glove_forced_avr"] = {k: s.get(k) for k in ("messages", "frames", "out_of_range", "hint")}
    out["ok"] = bool(
        out["esp32_glove"]["range_detected"] == "esp32"
        and out["esp32_glove"]["frames"] > 0
        and out["noisy_avr_glove"]["range_detected"] is None
        and out["noisy_avr_glove"]["max_value"] == 1023
        and "?esp32=true" in (out["esp32_glove_forced_avr"]["hint"] or "")
    )
    return out
