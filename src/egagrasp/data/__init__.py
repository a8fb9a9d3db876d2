"""Datasets (Cornell, Jacquard, Jacquard-format folders), preprocessing, augmentation, splits.

``open_dataset(kind, root, **options)`` builds a dataset by name; every dataset follows the
contract of :mod:`egagrasp.data.base`.  :func:`make_input` is the one frame → network-input
function of the project (datasets and inference alike).
"""

from __future__ import annotations

import os

from egagrasp.data.augment import Augmentation, apply_affine, random_affine
from egagrasp.data.base import SAMPLE_KEYS, TARGET_KEYS, GraspDataset
from egagrasp.data.cache import SampleCache, default_cache_dir
from egagrasp.data.common import ImageGraspDataset, RawSample
from egagrasp.data.cornell import CornellDataset, generate_cornell_depth
from egagrasp.data.folder import FolderDataset
from egagrasp.data.io import LabelWarning
from egagrasp.data.jacquard import JacquardDataset
from egagrasp.data.preprocess import CropWindow, crop_window, gt_centre, make_input
from egagrasp.data.splits import (
    fold_assignment,
    image_split,
    kfold_split,
    object_split,
    split,
    train_val_split,
)

DATASETS = {"cornell": CornellDataset, "jacquard": JacquardDataset, "folder": FolderDataset}


def open_dataset(kind: str, root: str | os.PathLike, **options) -> ImageGraspDataset:
    """Dataset ``kind`` (``cornell`` | ``jacquard`` | ``folder``) at ``root``; ``options`` go
    to its constructor (``prep``, ``augment``, ``cache_dir``, ``depth``, ``depth_dir``, …)."""
    try:
        cls = DATASETS[kind]
    except KeyError:
        raise ValueError(f"unknown dataset kind {kind!r}; known: {', '.join(DATASETS)}") from None
    return cls(root, **options)


__all__ = [
    "DATASETS", "SAMPLE_KEYS", "TARGET_KEYS", "Augmentation", "CornellDataset", "CropWindow",
    "FolderDataset", "GraspDataset", "ImageGraspDataset", "JacquardDataset", "LabelWarning",
    "RawSample", "SampleCache", "apply_affine", "crop_window", "default_cache_dir",
    "fold_assignment", "generate_cornell_depth", "gt_centre", "image_split", "kfold_split",
    "make_input", "object_split", "open_dataset", "random_affine", "split",
    "train_val_split",
]
