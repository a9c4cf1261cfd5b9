"""Metrics, one file per task: segmentation IoU, detection mAP, CLEAR-MOT, depth and distance errors."""
from thesislib.metrics.tracking import clear_mot
