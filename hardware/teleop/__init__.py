"""The teleop loop: tracker → streaming IK → filter → retarget → denoise → safety → servo hand.

Modules: :mod:`~hardware.teleop.config` (settings), :mod:`~hardware.teleop.loop` (the control
loop), :mod:`~hardware.teleop.safety` (the safety state machine), :mod:`~hardware.teleop.oneeuro`
(the One Euro filter), :mod:`~hardware.teleop.denoise` (``--denoise trigger``),
:mod:`~hardware.teleop.record` (recordings) and :mod:`~hardware.teleop.replay` (stepped-mode
inputs). The command is ``gshoi teleop`` (:mod:`gshoi.cli.teleop`); docs/teleop.md describes it.
Nothing is imported here, so that reading a recording does not load the loop.
"""
