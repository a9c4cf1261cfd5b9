"""IoU family and NMS against torchvision.ops on random boxes, plus bad input."""
import pytest
import torch

from thesislib.ops import batched_nms, box_iou, box_iou_pairwise, cxcywh_to_xyxy, nms, non_max_suppression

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
