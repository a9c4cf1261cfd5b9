"""Data: the SynthRoad generator and readers/writers of the real datasets' formats.

One path for real and synthetic data: SynthRoad writes its frames in the KITTI,
MOTChallenge and CamVid formats, and every chapter reads them back through the same
readers a user points at the real dataset.
"""
