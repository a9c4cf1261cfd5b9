"""thesislib: the library behind the book *Vehicle-Related Scene Understanding Using Deep Learning*.

Subpackages: ``data`` (SynthRoad and the real-format readers), ``models`` (a registry of
named models), ``losses``, ``metrics``, ``tracking``; modules ``utils``, ``engine``, ``viz``.
"""
from thesislib import data, losses, metrics, models, tracking, utils

__version__ = "0.1.0"
__all__ = ["data", "losses", "metrics", "models", "tracking", "utils", "__version__"]
