"""SiamRPN (Li et al. 2018): shapes, anchors, targets, loss and the tracker's geometry."""
import numpy as np
import pytest
import torch

from thesislib import models, utils
from thesislib.losses.siamrpn import anchor_targets, siamrpn_loss
from thesislib.models.siamrpn import SiamRPNConfig, decode_deltas, encode_deltas, generate_anchors
from thesislib.tracking.siamrpn_tracker import SiamRPNTracker, context_size, crop_square


def test_paper_shapes():
    model = models.create("siamrpn-alexnet").eval()
    with torch.no_grad():
        assert model.backbone(torch.zeros(1, 3, 127, 127)).shape == (1, 256, 6, 6)
        assert model.backbone(torch.zeros(1, 3, 255, 255)).shape == (1, 256, 22, 22)
        cls, loc = model(torch.zeros(2, 3, 127, 127), torch.zeros(2, 3, 255, 255))
    assert cls.shape == (2, 10, 17, 17) and loc.shape == (2, 20, 17, 17)


def test_cross_correlation_is_per_sample():
    model = models.create("siamrpn-alexnet", width=0.25).eval()
    z, x = torch.randn(3, 3, 127, 127), torch.randn(3, 3, 255, 255)
    with torch.no_grad():
        together = model(z, x)
        alone = [model(z[i:i + 1], x[i:i + 1]) for i in range(3)]
    for part in range(2):
        torch.testing.assert_close(together[part], torch.cat([a[part] for a in alone]), rtol=1e-4, atol=1e-4)


def test_anchors_follow_the_paper_rule():
    anchors = generate_anchors(SiamRPNConfig())
    assert anchors.shape == (4, 5, 17, 17)
    # area 8², integer sides per ratio, times scale 8: ratio 0.33 -> 13 x 4, ratio 1 -> 8 x 8
    assert anchors[2:, :, 0, 0].T.tolist() == [[104, 32], [88, 40], [64, 64], [40, 80], [32, 96]]
    assert anchors[0, 0, 8, 8] == 0 and anchors[0, 0, 8, 9] == 8 and anchors[1, 0, 9, 8] == 8


def test_deltas_round_trip():
    anchors = generate_anchors(SiamRPNConfig(), center=127)
    boxes = np.stack([anchors[0] + 3, anchors[1] - 5, anchors[2] * 1.3, anchors[3] * 0.7])
    np.testing.assert_allclose(decode_deltas(encode_deltas(boxes, anchors), anchors), boxes, rtol=1e-12)


def test_targets_sample_at_most_16_positives_of_64():
    rng = np.random.default_rng(0)
    targets = anchor_targets([97, 95, 157, 159], SiamRPNConfig(), rng)  # 60 x 64, close to the 64 x 64 anchor
    positives, negatives = (targets.label == 1).sum(), (targets.label == 0).sum()
    assert 0 < positives <= 16 and positives + negatives == 64
    assert targets.weight.sum() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="x2 > x1"):
        anchor_targets([10, 10, 5, 20], SiamRPNConfig(), rng)


def test_loss_falls_on_one_batch():
    utils.seed_everything(0)
    model = models.create("siamrpn-alexnet", width=0.25)
    rng = np.random.default_rng(0)
    z, x = torch.randn(2, 3, 127, 127), torch.randn(2, 3, 255, 255)
    targets = [anchor_targets(b, model.config, rng) for b in ([100, 110, 150, 140], [60, 90, 120, 170])]
    label, deltas, weight = (torch.tensor(np.stack([getattr(t, n) for t in targets])) for n in ("label", "deltas", "weight"))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(15):
        loss, parts = siamrpn_loss(*model(z, x), label, deltas, weight)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    with pytest.raises(ValueError, match="loc_loss"):
        siamrpn_loss(*model(z, x), label, deltas, weight, loc_loss="l2")


def test_crop_square_centres_the_target():
    image = np.zeros((100, 200, 3), dtype=np.uint8)
    image[40:60, 90:110] = 255  # a 20 x 20 square centred at (99.5, 49.5)
    crop = crop_square(image, (99.5, 49.5), side=40, out_size=80, fill=np.zeros(3))
    ys, xs = np.nonzero(crop[..., 0] > 127)
    assert xs.min() == 20 and xs.max() == 59 and ys.min() == 20 and ys.max() == 59
    padded = crop_square(image, (0, 0), side=40, out_size=40, fill=np.array([7, 7, 7]))
    assert (padded[0, 0] == 7).all()  # outside the image: the fill colour
    assert context_size(20, 10) == pytest.approx(np.sqrt(35 * 25))


def test_tracker_api_and_errors():
    tracker = SiamRPNTracker(models.create("siamrpn-alexnet", width=0.25))
    image = np.random.default_rng(0).integers(0, 255, (128, 416, 3), dtype=np.uint8)
    with pytest.raises(RuntimeError, match="init"):
        tracker.track(image)
    with pytest.raises(ValueError, match="positive width"):
        tracker.init(image, [10, 10, 0, 5])
    tracker.init(image, [100, 50, 30, 20])
    box, score = tracker.track(image)
    assert box.shape == (4,) and 0 <= score <= 1 and tracker.last_score_map.shape == (17, 17)
