"""thesislib: the library behind the book *Vehicle-Related Scene Understanding Using Deep Learning*.

Subpackages: ``data`` (SynthRoad, the real-format readers, each chapter's data recipe),
``models`` (a registry of named models), ``losses``, ``metrics``, ``ops`` (boxes: the one IoU
and matcher), ``tracking``, ``tasks`` (each chapter's glue, study and verbs), ``viz`` (every
picture); modules ``study`` (the study pipeline and results files), ``config``, ``engine``,
``checkpoint``, ``geometry``, ``utils``, ``cli``. README.md, "Library layout", says what lives where.
"""
from thesislib import data, losses, metrics, models, tracking, utils

__version__ = "0.1.0"
__all__ = ["data", "losses", "metrics", "models", "tracking", "utils", "__version__"]
