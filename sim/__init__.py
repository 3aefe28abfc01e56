"""Physics checks of hand–object grasps in MuJoCo (see docs/sim.md).

scene (MjSpec model of a hand and an object), objects (convex pieces, cached), stability
(displacement, six-direction test), penetration, evaluate (a track), constructed_grasp (constructed
grasps), render (pictures), config (the commands are in gshoi/cli/sim.py).
"""
