"""Data: the SynthRoad generator and readers/writers of the real datasets' formats.

One path for real and synthetic data: SynthRoad writes its frames in the KITTI,
MOTChallenge and CamVid formats, and every chapter reads them back through the same
readers a user points at the real dataset.
"""
from thesislib.data import camvid, cityscapes, export, kitti, mot, synthetic
from thesislib.data.frame import IGNORE_INDEX, SEMANTIC_CLASSES, VEHICLE_TYPES, Frame
from thesislib.data.paths import SAMPLES_DIR, dataset_root, sample_path
from thesislib.data.synthetic import SceneOptions, SynthRoad

__all__ = ["camvid", "cityscapes", "export", "kitti", "mot", "synthetic", "Frame", "SynthRoad",
           "SceneOptions", "SEMANTIC_CLASSES", "IGNORE_INDEX", "VEHICLE_TYPES", "SAMPLES_DIR",
           "dataset_root", "sample_path"]
