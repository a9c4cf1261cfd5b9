"""Losses, one file per task (segmentation, yolo, siamrpn, depth)."""
