"""Multi-vehicle tracking: Hungarian assignment, track management, the SiamRPN tracker."""
from thesislib.tracking.hungarian import hungarian

__all__ = ["hungarian"]
