"""Grasp synthesis closed in MuJoCo (benchmark v2): antipodal pairs, per-kind templates, closing
with the object pinned, the settle-then-test criterion and lift-and-move sequences.

Entry point: :func:`sim.synth.synthesize.synthesize_sim_grasps` (docs/grasps.md).
"""
