"""The preprocessing, datasets and splits a :class:`TrainConfig` describes, built in one place
(training, fine-tuning, cross-validation and studies all open their data here)."""

from __future__ import annotations

import os
from typing import Any, NamedTuple

import numpy as np

from egagrasp.data.augment import Augmentation
from egagrasp.preprocessing import Preprocessing

from .config import ConfigError, TrainConfig


class TrainData(NamedTuple):
    """``prep``: the preprocessing the datasets resolved (what checkpoints record);
    ``train``: the training set (augmented as the config says); ``eval``: its un-augmented
    twin for validation and test (``train`` itself when nothing is augmented)."""

    prep: Preprocessing
    train: Any
    eval: Any


def preprocessing(cfg: TrainConfig) -> Preprocessing:
    """The :class:`Preprocessing` of ``cfg`` (``input_size``, ``crop`` and ``preprocessing``)."""
    return Preprocessing(input_size=cfg.input_size, crop=cfg.crop, **cfg.preprocessing)


def augmentation(cfg: TrainConfig) -> Augmentation | None:
    """The training augmentation of ``cfg`` (``augment`` and ``augment_options``), or None."""
    return Augmentation(**cfg.augment_options) if cfg.augment_resolved else None


def open_datasets(cfg: TrainConfig, *, augment: bool = True, cache: bool = True,
                  datasets: tuple[Any, Any] | None = None) -> TrainData:
    """Open ``cfg.dataset`` at ``cfg.root`` with ``cfg``'s preprocessing, dataset options
    and cache folder: the training set (augmented when ``cfg`` says so and ``augment``) and
    its un-augmented twin.  ``datasets`` = (train, eval) given instead are used as they are.

    ``prep`` is the dataset's resolved preprocessing (e.g. Cornell's centre-crop size, so
    inference on camera frames crops the same), except for a fine-tune (``cfg.init``): it
    keeps its starting model's preprocessing exactly, and runs as that one.
    """
    from egagrasp.data import open_dataset

    prep = preprocessing(cfg)
    if datasets is not None:
        train, plain = datasets
    elif cfg.root is None:
        raise ConfigError("no dataset root: pass --root DIR (or root: in the config file)")
    else:
        opts = dict(cfg.dataset_options)
        if cfg.cache_dir:
            opts["cache_dir"] = cfg.cache_dir
        aug = augmentation(cfg) if augment else None
        train = open_dataset(cfg.dataset, cfg.root, prep=prep, augment=aug or False,
                             cache=cache, **opts)
        plain = (open_dataset(cfg.dataset, cfg.root, prep=prep, augment=False, cache=cache,
                              **opts) if aug is not None else train)
    resolved = getattr(train, "prep", None)
    if isinstance(resolved, Preprocessing) and cfg.init is None:
        prep = resolved
    return TrainData(prep, train, plain)


#: replayed simulated frames per real training frame (``TrainConfig.replay``): 40 for 10
#: measured on object-wise folds of 50 Cornell frames (docs/model-card.md, issue 23)
REPLAY_PER_FRAME = 4


class ReplayConcat:
    """The training set of a fine-tune with replay: the real items ``0…n−1`` (``real``),
    then the replayed ones (``replay``); ``sample``/``[]`` dispatch by index."""

    def __init__(self, real: Any, replay: Any) -> None:
        self.real, self.replay = real, replay
        self.n_real = len(real)
        self.prep = getattr(real, "prep", None)
        self.item_ids = [*getattr(real, "item_ids", []), *getattr(replay, "item_ids", [])]
        self.object_ids = [*getattr(real, "object_ids", []),
                           *getattr(replay, "object_ids", [])]

    def __len__(self) -> int:
        return self.n_real + len(self.replay)

    def _at(self, i: int) -> tuple[Any, int]:
        i = int(i)
        return (self.real, i) if i < self.n_real else (self.replay, i - self.n_real)

    def __getitem__(self, i: int) -> Any:
        ds, j = self._at(i)
        return ds[j]

    def sample(self, i: int, rng: Any) -> Any:
        ds, j = self._at(i)
        return ds.sample(j, rng)


def with_replay(cfg: TrainConfig, train: Any, n_train: int) -> tuple[Any, np.ndarray]:
    """(``train`` with ``cfg.replay``'s frames after its items, their indices there): the
    replayed frames are ``cfg.replay_frames`` (default :data:`REPLAY_PER_FRAME` ×
    ``n_train``, at most the folder's) items of the folder, a seeded choice, augmented as the
    training set is and read with its preprocessing."""
    from egagrasp.data import open_dataset

    prep = getattr(train, "prep", None) or preprocessing(cfg)
    aug = augmentation(cfg)
    opts = {"depth": "stereo", **({"cache_dir": cfg.cache_dir} if cfg.cache_dir else {})}
    folder = open_dataset("folder", cfg.replay, prep=prep, augment=aug or False, **opts)
    want = cfg.replay_frames or REPLAY_PER_FRAME * max(int(n_train), 1)
    n = min(int(want), len(folder))
    if n < 1:
        raise ConfigError(f"replay {cfg.replay}: no labelled frames there")
    pick = np.sort(np.random.default_rng([cfg.seed, 4231]).choice(len(folder), n,
                                                                   replace=False))
    combined = ReplayConcat(train, folder.subset(pick))
    return combined, np.arange(combined.n_real, len(combined), dtype=np.int64)


def open_eval_dataset(cfg: TrainConfig, cache: bool = True) -> Any:
    """``cfg``'s dataset without augmentation (evaluation, splits)."""
    return open_datasets(cfg, augment=False, cache=cache).eval


def split_indices(cfg: TrainConfig, dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(train, val, test) index arrays for ``cfg``'s split, fold and validation share.

    The test split is fold ``cfg.fold`` of a ``cfg.folds``-fold split (image-wise: items;
    object-wise: whole objects); validation is carved from the remaining training part, by
    object for an object-wise split, so no object is shared between any two of the three.
    """
    from egagrasp.data import splits

    n = len(dataset)
    groups = None if cfg.split == "iw" else [str(g) for g in dataset.object_ids]
    if cfg.folds == 1:  # no test split: every item trains (a fine-tune's final model)
        idx = np.arange(n, dtype=np.int64)
        if cfg.val_fraction > 0 and n >= 2:
            train, val = splits.train_val_split(idx, cfg.val_fraction, seed=cfg.split_seed,
                                                groups=groups)
            return (np.asarray(train, dtype=np.int64), np.asarray(val, dtype=np.int64),
                    np.zeros(0, dtype=np.int64))
        return idx, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    try:
        trainval, test = splits.kfold_split(n if groups is None else groups, cfg.folds,
                                            cfg.fold, seed=cfg.split_seed)
        val = np.zeros(0, dtype=np.int64)
        train = trainval
        if cfg.val_fraction > 0 and len(trainval) >= 2:
            train, val = splits.train_val_split(trainval, cfg.val_fraction,
                                                seed=cfg.split_seed, groups=groups)
    except ValueError as exc:
        what = "images" if groups is None else f"objects ({len(set(groups))} in the dataset)"
        raise ConfigError(f"cannot split {n} items by {what} into folds={cfg.folds} with "
                          f"val_fraction={cfg.val_fraction}: {exc}") from exc
    if len(train) == 0:
        raise ConfigError(f"the training split is empty ({n} items, folds={cfg.folds}, "
                          f"val_fraction={cfg.val_fraction})")
    train = np.asarray(train, dtype=np.int64)
    if cfg.train_images is not None and cfg.train_images < len(train):
        # a seeded prefix of one permutation: the subsets of a data-size curve are nested
        # (741 ⊂ 2,500 ⊂ all) and validation and test stay those of the full split
        order = np.random.default_rng(cfg.split_seed + 7919).permutation(len(train))
        train = np.sort(train[order[: cfg.train_images]])
    return (train, np.asarray(val, dtype=np.int64), np.asarray(test, dtype=np.int64))


def training_frames(cfg: TrainConfig) -> int:
    """How many frames a run of ``cfg`` trains on (its split's training part; the
    dataset's folder is scanned, no image decoded)."""
    return len(split_indices(cfg, open_eval_dataset(cfg, cache=False))[0])


def default_workers() -> int:
    """Data-loader workers per process: the cores of this node shared by its processes, ≤ 4."""
    local = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(0, min(4, cores // max(1, local)))
