"""Models, each built by name: ``models.create("yolov5s-cbam-tr", num_classes=1)``.

Every model family lives in one file of this package and registers its variants with
:func:`register`; ``models.available()`` lists the names (lower-case, with dashes).
"""
from thesislib.models.registry import available, create, register

__all__ = ["available", "create", "register"]
