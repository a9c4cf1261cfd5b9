"""Multi-vehicle tracking: Hungarian assignment, track management, the SiamRPN tracker."""
