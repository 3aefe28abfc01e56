"""Hand models: topology, the built-in OpenHand, the MANO adapter, fitting, streaming IK, calibration."""

from gshoi.hand.base import HandModel, HandOutput, lbs
from gshoi.hand.fit import FitResult, calibrate_shape, fit_pose
from gshoi.hand.openhand import OpenHand
from gshoi.hand.poses import NAMED_POSES, named_pose
from gshoi.hand.stream_ik import IKResult, StreamingIK


def load_hand(spec: str = "openhand", side: str = "right") -> HandModel:
    """A hand model from a spec: ``"openhand"`` or a path to a MANO ``.pkl`` file."""
    if spec in ("openhand", "builtin", ""):
        return OpenHand(side=side)
    from gshoi.hand.mano import ManoHand

    return ManoHand(spec, side=side)


__all__ = [
    "NAMED_POSES",
    "FitResult",
    "HandModel",
    "HandOutput",
    "IKResult",
    "OpenHand",
    "StreamingIK",
    "calibrate_shape",
    "fit_pose",
    "lbs",
    "load_hand",
    "named_pose",
]
