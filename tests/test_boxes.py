"""IoU family and NMS against torchvision.ops on random boxes, plus bad input."""
import pytest
import torch

import numpy as np

from thesislib.ops import (batched_nms, box_iou, box_iou_pairwise, box_iou_xywh, cxcywh_to_xyxy, greedy_match, nms,
                           non_max_suppression, xywh_to_xyxy)

tv = pytest.importorskip("torchvision.ops")


def _boxes(n, seed):
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g, dtype=torch.float64) * 100
    return torch.cat([xy, xy + 1 + torch.rand(n, 2, generator=g, dtype=torch.float64) * 40], 1)


@pytest.mark.parametrize("kind,reference", [("iou", "box_iou"), ("giou", "generalized_box_iou"),
                                            ("diou", "distance_box_iou"), ("ciou", "complete_box_iou")])
def test_iou_family_matches_torchvision(kind, reference):
    a, b = _boxes(40, 0), _boxes(30, 1)
    expected = getattr(tv, reference)(a, b)
    torch.testing.assert_close(box_iou_pairwise(a, b, kind), expected, atol=1e-6, rtol=0)
    # Element-wise with broadcasting gives the diagonal.
    torch.testing.assert_close(box_iou(a[:30], b, kind), expected[:30].diagonal(), atol=1e-6, rtol=0)


def test_hand_worked_iou():
    a, b = torch.tensor([[0., 0, 2, 2]]), torch.tensor([[1., 0, 3, 2]])
    assert box_iou_pairwise(a, b).item() == pytest.approx(2 / 6, abs=1e-6)  # 2 / (4 + 4 - 2)
    c = torch.tensor([[3., 0, 4, 1]])  # disjoint: IoU 0, enclosing box 4 x 2 = 8, union 4 + 1 = 5
    assert box_iou_pairwise(a, c, "giou").item() == pytest.approx(0 - (8 - 5) / 8, abs=1e-6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nms_matches_torchvision(seed):
    boxes = _boxes(300, seed).float()
    scores = torch.rand(300, generator=torch.Generator().manual_seed(seed + 10))
    labels = torch.randint(0, 3, (300,), generator=torch.Generator().manual_seed(seed + 20))
    for threshold in (0.3, 0.5, 0.7):
        assert torch.equal(nms(boxes, scores, threshold), tv.nms(boxes, scores, threshold))
        assert torch.equal(batched_nms(boxes, scores, labels, threshold),
                           tv.batched_nms(boxes, scores, labels, threshold))


def test_bad_boxes_raise():
    good = torch.tensor([[0., 0, 2, 2]])
    with pytest.raises(ValueError, match="x2 < x1"):
        box_iou_pairwise(torch.tensor([[2., 0, 0, 2]]), good)
    with pytest.raises(ValueError, match="NaN"):
        nms(torch.tensor([[0., 0, float("nan"), 2]]), torch.tensor([1.0]), 0.5)
    with pytest.raises(ValueError, match="NaN"):
        non_max_suppression(torch.full((1, 4, 6), float("nan")))


def test_non_max_suppression_output():
    # Two overlapping candidates of class 0 and one of class 1 at the same place.
    cxcywh = torch.tensor([[10., 10, 10, 10], [11, 10, 10, 10], [10, 10, 10, 10]])
    obj = torch.tensor([[0.9], [0.8], [0.7]])
    cls = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    out = non_max_suppression(torch.cat([cxcywh, obj, cls], 1)[None], conf_threshold=0.1, iou_threshold=0.5)[0]
    assert out["labels"].tolist() == [0, 1]
    torch.testing.assert_close(out["boxes"][0], cxcywh_to_xyxy(cxcywh[0]))
    torch.testing.assert_close(out["scores"], torch.tensor([0.9, 0.7]))


def test_exact_iou_and_empty_boxes():
    a = torch.tensor([[0.0, 0.0, 2.0, 1.0]], dtype=torch.float64)
    b = torch.tensor([[1.0, 0.0, 3.0, 1.0]], dtype=torch.float64)
    assert box_iou_pairwise(a, b, eps=0.0).item() == 1 / 3  # the exact ratio, no eps
    assert box_iou_pairwise(a, a, eps=0.0).item() == 1.0
    empty = torch.zeros(1, 4, dtype=torch.float64)
    assert box_iou(empty, empty, eps=0.0).item() == 0.0  # 0 / 0 -> 0, not NaN
    xywh = np.array([[10.0, 20.0, 4.0, 8.0], [0.0, 0.0, 0.0, 0.0]])
    assert xywh_to_xyxy(torch.from_numpy(xywh))[0].tolist() == [10.0, 20.0, 14.0, 28.0]
    ious = box_iou_xywh(xywh, xywh)
    assert ious.dtype == np.float64 and ious.tolist() == [[1.0, 0.0], [0.0, 0.0]]


def test_greedy_match_is_cocos_rule():
    iou = torch.tensor([[0.6, 0.9, 0.0],    # best detection first: takes column 1
                        [0.7, 0.8, 0.0],    # column 1 taken: takes 0 at 0.5, nothing at 0.75
                        [0.55, 0.0, 0.4]])  # all left below 0.5 except column 0, taken at 0.5
    assert greedy_match(iou, 0.5).tolist() == [1, 0, -1]
    assert greedy_match(iou, torch.tensor([0.5, 0.75])).tolist() == [[1, 0, -1], [1, -1, -1]]
    assert greedy_match(torch.tensor([[0.5, 0.5]]), 0.5).tolist() == [0]  # ties: the lower column
    assert greedy_match(torch.zeros(2, 0), 0.5).tolist() == [-1, -1]
    assert greedy_match(torch.zeros(0, 3), [0.5, 0.6]).shape == (2, 0)
