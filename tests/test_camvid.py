"""CamVid and Cityscapes labels mapped to the thesis' six classes."""
import numpy as np
import pytest

from thesislib.data.camvid import (CAMVID_CLASSES, CAMVID_COLOURS, CAMVID_TO_THESIS,
                                   CamVidDataset, read_camvid_label, write_camvid_label)
from thesislib.data.cityscapes import CITYSCAPES_TO_THESIS, map_cityscapes_labels
from thesislib.data.frame import IGNORE_INDEX, SEMANTIC_CLASSES
from thesislib.data.image_io import read_image, write_label_png
from thesislib.data.paths import sample_path

VEHICLE, SKY, TREE, BUILDING, ROAD, SIGN = range(6)


def test_camvid_lookup_table():
    assert CAMVID_TO_THESIS.shape == (256,) and CAMVID_TO_THESIS.dtype == np.uint8
    expected = {0: SKY, 1: BUILDING, 3: ROAD, 5: TREE, 6: SIGN, 8: VEHICLE}
    for index in range(256):
        assert CAMVID_TO_THESIS[index] == expected.get(index, IGNORE_INDEX), index
    assert CAMVID_CLASSES[8] == "Car" and CAMVID_CLASSES[11] == "Void"
    assert tuple(CAMVID_COLOURS[3]) == (128, 64, 128) and tuple(CAMVID_COLOURS[8]) == (64, 0, 128)


@pytest.mark.parametrize("split, n", [("train", 24), ("val", 8), ("test", 8)])
def test_every_sample_annotation_has_vehicle_road_and_sky(split, n):
    dataset = CamVidDataset(sample_path("camvid"), split)
    assert len(dataset) == n
    for i in range(n):
        sample = dataset[i]
        assert sample.image.shape == (360, 480, 3) and sample.label.shape == (360, 480)
        present = set(np.unique(sample.label).tolist())
        assert {VEHICLE, ROAD, SKY} <= present <= set(range(6)) | {IGNORE_INDEX}


def test_raw_indices_and_mapping_agree():
    path = sample_path("camvid", "trainannot", "0016E5_06000.png")
    raw = read_camvid_label(path, six_classes=False)
    assert raw.max() <= 11
    six = read_camvid_label(path)
    np.testing.assert_array_equal(six[raw == 8], VEHICLE)
    np.testing.assert_array_equal(six[np.isin(raw, [2, 4, 7, 9, 10, 11])], IGNORE_INDEX)


def test_write_then_read_is_the_identity(tmp_path):
    rng = np.random.default_rng(0)
    semantic = rng.choice(np.array([0, 1, 2, 3, 4, 5, 255], np.uint8), size=(31, 47))
    path = write_camvid_label(tmp_path / "x.png", semantic)
    np.testing.assert_array_equal(read_camvid_label(path), semantic)
    assert set(np.unique(read_camvid_label(path, six_classes=False))) == {0, 1, 3, 5, 6, 8, 11}
    with pytest.raises(ValueError, match="six-class"):
        write_camvid_label(tmp_path / "y.png", np.full((2, 2), 7, np.uint8))


def test_bad_annotations_raise(tmp_path):
    write_label_png(tmp_path / "big.png", np.full((3, 3), 12, np.uint8))
    with pytest.raises(ValueError, match=r"big\.png: CamVid indices are 0-11"):
        read_camvid_label(tmp_path / "big.png")
    colour = sample_path("camvid", "train", "0016E5_06000.png")
    with pytest.raises(ValueError, match="single-channel 8-bit"):
        read_camvid_label(colour)
    assert read_image(colour).shape == (360, 480, 3)


def test_missing_camvid_folders(tmp_path, monkeypatch):
    monkeypatch.delenv("THESISLIB_CAMVID_ROOT", raising=False)
    with pytest.raises(FileNotFoundError, match="THESISLIB_CAMVID_ROOT"):
        CamVidDataset()
    (tmp_path / "val").mkdir()
    with pytest.raises(FileNotFoundError, match=r"(?s)valannot.*<split>annot/<name>\.png"):
        CamVidDataset(tmp_path, "val")
    (tmp_path / "valannot").mkdir()
    (tmp_path / "val" / "a.png").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match=r"no annotation .*a\.png"):
        CamVidDataset(tmp_path, "val")


def test_cityscapes_table():
    assert CITYSCAPES_TO_THESIS.shape == (256,) and CITYSCAPES_TO_THESIS.dtype == np.uint8
    expected = {7: ROAD, 11: BUILDING, 20: SIGN, 21: TREE, 23: SKY,
                **{i: VEHICLE for i in (26, 27, 28, 29, 30, 31)}}
    for label_id in range(256):
        assert CITYSCAPES_TO_THESIS[label_id] == expected.get(label_id, IGNORE_INDEX), label_id
    assert SEMANTIC_CLASSES[CITYSCAPES_TO_THESIS[26]] == "vehicle"
    # motorcycle 32, bicycle 33, rider 25, terrain 22, sidewalk 8, license plate -1: ignore
    ids = np.array([[7, 26, 32, 33], [25, 22, 8, -1]], dtype=np.int16)
    np.testing.assert_array_equal(map_cityscapes_labels(ids),
                                  [[ROAD, VEHICLE, 255, 255], [255, 255, 255, 255]])
    assert map_cityscapes_labels(ids).dtype == np.uint8
    with pytest.raises(ValueError, match="integers"):
        map_cityscapes_labels(np.zeros((2, 2), np.float32))
