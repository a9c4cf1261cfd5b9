"""Cityscapes ``labelIds`` mapped to the thesis' six segmentation classes.

Cityscapes (Cordts et al., CVPR 2016) labels each pixel with one of 34 ``labelIds``
(``*_gtFine_labelIds.png``; table in the cityscapesScripts ``labels.py``). The thesis
retrains its segmentation network on Cityscapes (Table 4.4, §4.2.1); this table is how a
Cityscapes label becomes one of vehicle, sky, tree, building, road, traffic sign (§3.1.1).

Choices:
* vehicle = the four-wheeled classes car 26, truck 27, bus 28, caravan 29, trailer 30
  and train 31 (on rails but a large vehicle on the road scene, as a tram). Motorcycle
  32 and bicycle 33 are ignored: the thesis' vehicles are the cars, vans and trucks it
  detects and ranges (KITTI Car/Van/Truck), and the CamVid mapping ignores Bicyclist
  too, so the two datasets agree on two-wheelers.
* tree = vegetation 21 (trees and hedges: Cityscapes does not split them); terrain 22
  is ground, not tree, and is ignored.
* traffic sign = traffic sign 20 only; traffic light 19 and pole 17 are ignored.
Everything else (sidewalk, walls, fences, people, the void classes) is 255 = ignore,
for the reason given in ``thesislib.data.camvid``: no thesis class matches it.
"""
from __future__ import annotations

import numpy as np

from .frame import IGNORE_INDEX, SEMANTIC_CLASSES

#: Cityscapes labelId -> thesis class name, for the labelIds that have a counterpart.
CITYSCAPES_LABEL_IDS = {
    7: "road", 11: "building", 20: "traffic sign", 21: "tree", 23: "sky",
    26: "vehicle", 27: "vehicle", 28: "vehicle", 29: "vehicle", 30: "vehicle", 31: "vehicle",
}
#: 256-entry uint8 lookup: labelId -> thesis class index, 255 = ignore.
CITYSCAPES_TO_THESIS = np.full(256, IGNORE_INDEX, dtype=np.uint8)
for _label_id, _name in CITYSCAPES_LABEL_IDS.items():
    CITYSCAPES_TO_THESIS[_label_id] = SEMANTIC_CLASSES.index(_name)


def map_cityscapes_labels(label_ids: np.ndarray) -> np.ndarray:
    """Map a Cityscapes ``labelIds`` array to the thesis' six classes.

    Args:
        label_ids: integer array of any shape, e.g. ``[H, W]``. Negative ids (license
            plate is -1 in cityscapesScripts) map to 255.

    Returns:
        uint8 array of the same shape: class indices into ``SEMANTIC_CLASSES``, 255 = ignore.

    Raises:
        ValueError: a non-integer array, or an id above 255.
    """
    label_ids = np.asarray(label_ids)
    if not np.issubdtype(label_ids.dtype, np.integer):
        raise ValueError(f"Cityscapes labelIds must be integers, got dtype {label_ids.dtype}")
    if label_ids.size and label_ids.max() > 255:
        raise ValueError(f"Cityscapes labelIds are 0-33, found {int(label_ids.max())}")
    return np.where(label_ids >= 0, CITYSCAPES_TO_THESIS[np.clip(label_ids, 0, 255)],
                    IGNORE_INDEX).astype(np.uint8)
