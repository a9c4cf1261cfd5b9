"""Tensor operations on boxes shared by the detectors: IoU family and non-maximum suppression."""
from thesislib.ops.boxes import (batched_nms, box_area, box_iou, box_iou_pairwise, cxcywh_to_xyxy,
                                 nms, non_max_suppression, xyxy_to_cxcywh)

__all__ = ["batched_nms", "box_area", "box_iou", "box_iou_pairwise", "cxcywh_to_xyxy", "nms",
           "non_max_suppression", "xyxy_to_cxcywh"]
