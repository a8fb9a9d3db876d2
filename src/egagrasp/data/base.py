"""What every grasp dataset of the project provides (the contract training/evaluation rely on).

An item is a dict of tensors for the network plus enough to score predictions:

* ``x``: float32 C×S×S network input (channel order and normalisation from the
  :class:`~egagrasp.preprocessing.Preprocessing`), S = ``input_size``;
* ``quality``, ``cos``, ``sin``, ``width``: float32 1×S×S training targets
  (``width`` already divided by ``width_scale`` and clipped to [0, 1]);
* ``index``: int, the item's position in the dataset.

``dataset.ground_truth(i)`` returns the item's ground-truth grasps (N, 5) in *network-input*
pixel coordinates for the un-augmented item (what the rectangle metric compares with), and
``dataset.object_ids[i]`` names the item's object (object-wise splits group on it).
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

SAMPLE_KEYS = ("x", "quality", "cos", "sin", "width", "index")
TARGET_KEYS = ("quality", "cos", "sin", "width")
#: optional target maps (datasets with failed grasps or partial labels): see engine.losses
EXTRA_TARGETS = ("known", "neg")


class GraspDataset(Dataset):
    """Base class; subclasses fill ``item_ids``, ``object_ids`` and implement ``__getitem__``."""

    item_ids: list[str]
    object_ids: list[str]

    def __len__(self) -> int:
        return len(self.item_ids)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor | int]:  # pragma: no cover
        raise NotImplementedError

    def ground_truth(self, i: int) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError
