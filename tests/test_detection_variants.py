"""Where the YOLOv5 variants put the Swin stage and the attention (§3.1.3 and our choices,
``models/yolov5.py``), and the thesis tables of the detection chapter as the notebook reads them."""
import pytest
import torch

from thesislib import models, utils
from thesislib.models.attention import CBAM, CoordAttention
from thesislib.models.yolo_head import C3STR
from thesislib.models.yolov5 import TRANSFORMER_AT, YOLOv5, YOLOv5Config
from thesislib.tasks import detection as detection_task
from thesislib.tasks import detection_study


def _swin_layers(model):
    return sorted(name for name, module in model.named_children() if isinstance(module, C3STR))


def test_registered_tr_names_put_swin_in_the_p5_c3_only():
    for name in ("yolov5s-tr", "yolov5s-ca-tr", "yolov5s-se-tr", "yolov5s-cbam-tr", "yolov5s-se-c3-tr"):
        assert _swin_layers(models.create(name)) == ["out5"], name


def test_tr_head_puts_swin_in_every_head_c3():
    model = models.create("yolov5s-cbam-tr-head", num_classes=80)
    assert _swin_layers(model) == sorted(TRANSFORMER_AT["head"])
    assert sum(isinstance(m, CBAM) for m in model.modules()) == 4  # CBAM stays after the concatenations
    # more parameters than the registered -tr (one Swin stage per head C3 instead of one)
    assert utils.count_parameters(model) > utils.count_parameters(models.create("yolov5s-cbam-tr", num_classes=80))
    with torch.no_grad():
        out = models.create("yolov5n-cbam-tr-head", num_classes=1).eval()(torch.zeros(1, 3, 64, 96))
    assert [tuple(o.shape) for o in out] == [(1, 3, 8, 12, 6), (1, 3, 4, 6, 6), (1, 3, 2, 3, 6)]


def test_ca_goes_after_the_backbone_or_after_the_concatenations():
    assert isinstance(models.create("yolov5s-ca").backbone_attn, CoordAttention)
    neck = models.create("yolov5s-ca", attn_at="neck")
    assert sum(isinstance(m, CoordAttention) for m in neck.modules()) == 4


def test_transformer_at_is_checked():
    with pytest.raises(AssertionError, match="transformer_at"):
        YOLOv5Config(transformer=True, transformer_at="backbone")
    assert _swin_layers(YOLOv5(YOLOv5Config(depth=0.33, width=0.25, transformer=False, transformer_at="head"))) == []


def test_thesis_tables_of_the_chapter():
    # every Table 4.7 row our ablation trains has a thesis row, and Table 5.1 holds six networks
    assert set(detection_study.VARIANTS.values()) - set(detection_task.THESIS_TABLE_4_7) == {"YOLOv5-SE (in every backbone C3)"}
    assert len(detection_task.THESIS_TABLE_5_1) == 6
    for table in (detection_task.THESIS_TABLE_5_2, detection_task.THESIS_TABLE_5_3):
        assert set(table) == {4, 8, 16, 32}
        assert all(len(row) == len(detection_task.TABLE_5_2_EPOCHS) for row in table.values())
    # the thesis' own numbers: Table 5.2's best cell is Table 4.7's proposed row
    assert max(detection_task.THESIS_TABLE_5_2[16]) == detection_task.THESIS_TABLE_4_7["YOLOv5-CBAM-Transformer"][0]
