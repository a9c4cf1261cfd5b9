"""Tensor operations on boxes: the IoU family, greedy matching and non-maximum suppression."""
from thesislib.ops.boxes import (batched_nms, box_area, box_iou, box_iou_pairwise, box_iou_xywh, cxcywh_to_xyxy,
                                 greedy_match, nms, non_max_suppression, xywh_to_xyxy, xyxy_to_cxcywh)

__all__ = ["batched_nms", "box_area", "box_iou", "box_iou_pairwise", "box_iou_xywh", "cxcywh_to_xyxy",
           "greedy_match", "nms", "non_max_suppression", "xywh_to_xyxy", "xyxy_to_cxcywh"]
