"""Multi-vehicle tracking: Hungarian assignment, track management, the SiamRPN tracker."""
from thesislib.tracking.hungarian import hungarian
from thesislib.tracking.multi import MultiTracker, Track
from thesislib.tracking.siamrpn_tracker import SiamRPNTracker

__all__ = ["hungarian", "MultiTracker", "SiamRPNTracker", "Track"]
