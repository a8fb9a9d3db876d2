"""What a run trains with where its options are left unset: the paper's recipe, or with
``init`` (a fine-tune from a checkpoint) the few-shot recipe — in the library, so
``train(TrainConfig(init=...))`` from Python and ``egagrasp train --init`` train the same.

The recipe options (:data:`~egagrasp.engine.config.RECIPE_OPTIONS`) default to ``None``.
Without ``init`` :class:`~egagrasp.engine.config.TrainConfig` fills them with
:data:`~egagrasp.engine.config.PLAIN_RECIPE` at once.  With it, :func:`init_config` (called
by :func:`~egagrasp.engine.train.train` before a fine-tune starts, and by the CLI) takes the
model, its options, input size and preprocessing from the checkpoint, fills the unset recipe
options from :data:`FEW_SHOT_DEFAULTS` and the unset augmentation options from
:data:`FEW_SHOT_AUGMENT`; ``lr`` left unset follows the number of training frames
(:func:`few_shot_lr`), counted once the data are split (:func:`with_few_shot_lr`; the trainer
does the same for a config that still has no ``lr``).
"""

from __future__ import annotations

from typing import Any

from torch import nn

from egagrasp.data.augment import split_legacy_extra
from egagrasp.errors import EgaGraspError
from egagrasp.preprocessing import Preprocessing

from .config import ConfigError, TrainConfig

#: what ``train --init`` changes when the options are not given (docs/training.md):
#: augmentation on, an image-wise split and no validation split (too few frames: the last
#: epoch is kept), 30 epochs on a cosine schedule from lr 1e-3 (the packaged default's own
#: training rate) — 1e-4 for fewer than :data:`FEW_SHOT_SMALL_FRAMES` training frames
#: (:func:`few_shot_lr`).  Chosen on object-wise folds of 50 real Cornell frames (issue 23,
#: docs/model-card.md): with half the crops anywhere in the view (:data:`FEW_SHOT_AUGMENT`),
#: on 38–42 frames per fold 1e-3 gained 19 → 30 of 50 held-out frames, 1e-4 (the earlier
#: default, chosen on simulated validation frames) 19 → 21; on 5 and 10 frames 1e-3 lost
#: (19 → 6, 19 → 12: it learns the few training objects and forgets the rest), 1e-4 was
#: level (19 → 20 both).  Freezing the encoder stays an option
FEW_SHOT_DEFAULTS: dict[str, Any] = {"lr": 1e-3, "augment": True, "freeze_encoder_epochs": 0,
                                     "val_fraction": 0.0, "epochs": 30, "scheduler": "cosine",
                                     "split": "iw"}

#: a fine-tune on fewer training frames than this takes :data:`FEW_SHOT_SMALL_LR` (between
#: the 10 frames measured to lose at 1e-3 and the 25 measured to gain)
FEW_SHOT_SMALL_FRAMES = 20
FEW_SHOT_SMALL_LR = 1e-4

#: the few-shot defaults of ``augment_options``: ``crop_anywhere`` = the share of training
#: crops centred anywhere in the view instead of on a label.  A camera-aware model searches
#: the whole view, but crops around the labels never show a fine-tune the rest of a real
#: frame (Cornell's view is 1.6 m wide with a 35 cm board at its far edge): without them the
#: fine-tune's quality rises there, and its best grasps land on the board (issue 23,
#: docs/model-card.md)
FEW_SHOT_AUGMENT: dict[str, Any] = {"crop_anywhere": 0.5}

#: loss options a fine-tune takes from its starting run's config unless they are set
INHERITED_LOSS = ("loss_quality", "loss_angle", "loss_width", "loss_positive_weight")


def few_shot_lr(frames: int, replay: bool = False) -> float:
    """The few-shot default learning rate for a fine-tune on ``frames`` training frames:
    1e-3, or :data:`FEW_SHOT_SMALL_LR` below :data:`FEW_SHOT_SMALL_FRAMES` frames unless
    simulated frames are replayed with them (``replay``: 10 frames with 40 replayed gained
    at 1e-3 where 10 alone lost; docs/model-card.md)."""
    if replay:
        return float(FEW_SHOT_DEFAULTS["lr"])
    return FEW_SHOT_SMALL_LR if int(frames) < FEW_SHOT_SMALL_FRAMES \
        else float(FEW_SHOT_DEFAULTS["lr"])


def recipe_lr(cfg: TrainConfig, frames: int) -> float:
    """:func:`few_shot_lr` of a run of ``cfg`` on ``frames`` real frames (replayed or not)."""
    return few_shot_lr(frames, replay=cfg.replay is not None)


def with_few_shot_lr(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with an unset ``lr`` set to :func:`few_shot_lr` of the frames it trains on
    (the dataset's folder is scanned, no image decoded)."""
    from .datasets import training_frames

    return cfg if cfg.lr is not None else cfg.replace(lr=recipe_lr(cfg, training_frames(cfg)))


def few_shot_config(cfg: TrainConfig, given: set[str]) -> TrainConfig:
    """``cfg`` with :data:`FEW_SHOT_DEFAULTS` (``lr`` 1e-3 whatever the frames) for every
    option not in ``given`` and :data:`FEW_SHOT_AUGMENT` for every augmentation option not
    set in ``cfg``: the recipe spelled out, for a caller that fixes the options itself."""
    cfg = cfg.replace(**{k: v for k, v in FEW_SHOT_DEFAULTS.items() if k not in given})
    return cfg.replace(augment_options={**FEW_SHOT_AUGMENT, **cfg.augment_options})


def init_config(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with the model, its options, the input size and the preprocessing of the
    checkpoint ``cfg.init`` (a path or packaged name), so a fine-tuned model runs exactly as
    the one it started from; the loss weights of the run that trained it
    (:data:`INHERITED_LOSS`, where ``cfg`` leaves them at their defaults); and the few-shot
    recipe for the options ``cfg`` leaves unset (module doc; ``lr`` stays unset).

    Augmentation options: ``cfg``'s, else :data:`FEW_SHOT_AUGMENT`, else those an older
    checkpoint kept in its ``preprocessing.extra`` (read as augmentation options, never
    taken into the fine-tune's preprocessing).  Calling it again changes nothing.
    """
    from egagrasp.models import checkpoint
    from egagrasp.models.hub import resolve

    if cfg.init is None:
        return cfg
    try:
        ck = checkpoint.read(resolve(cfg.init))
    except EgaGraspError as exc:
        raise ConfigError(f"init {cfg.init}: {exc}") from exc
    model = ck["model"]
    prep = dict(ck["preprocessing"])
    input_size, crop = int(prep.pop("input_size")), prep.pop("crop", "center")
    kept, legacy = split_legacy_extra(prep.get("extra") or {})
    if "extra" in prep:
        prep["extra"] = kept
    augment_options = {**legacy, **FEW_SHOT_AUGMENT, **cfg.augment_options}
    recipe = {k: v for k, v in FEW_SHOT_DEFAULTS.items() if k != "lr" and getattr(cfg, k) is None}
    # the loss it was trained with, for the options left at their defaults: a model trained
    # with weighted positives collapses towards "no grasp anywhere" under the plain mean
    trained = (ck.get("meta") or {}).get("config") or {}
    defaults = TrainConfig()
    loss = {k: float(trained[k]) for k in INHERITED_LOSS
            if k in trained and getattr(cfg, k) == getattr(defaults, k)}
    return cfg.replace(model=model["name"], model_options=dict(model.get("options") or {}),
                       input_size=input_size, crop=crop, preprocessing=prep,
                       augment_options=augment_options, **recipe, **loss)


def build_model(cfg: TrainConfig, prep: Preprocessing) -> nn.Module:
    """The network a run of ``cfg`` starts from, its ``preprocessing`` set to what its
    checkpoints record: built with the run's seed, or for a fine-tune with the weights of
    ``cfg.init`` and its preprocessing (less the augmentation options an older checkpoint
    kept in ``extra``: they are the run's config's)."""
    from egagrasp import models

    from .distributed import derive_seed
    from .reproducibility import seed_all

    seed_all(derive_seed(cfg.seed, "init"))
    model = models.build(cfg.model, in_channels=prep.in_channels, **cfg.model_options)
    m, low = getattr(model, "size_multiple", 1), getattr(model, "min_size", 1)
    if cfg.input_size % m or cfg.input_size < low:
        near = max(low, -(-cfg.input_size // m) * m)
        raise ConfigError(f"model {model.model_config['name']!r} needs input_size a multiple of "
                          f"{m} and at least {low}; got {cfg.input_size} (e.g. {near})")
    model.preprocessing = prep
    if cfg.init is not None:  # fine-tuning: start from those weights (resume overwrites)
        from egagrasp.models import checkpoint
        from egagrasp.models.hub import resolve

        start = checkpoint.read(resolve(cfg.init))
        model.load_state_dict(start["state_dict"])
        model.preprocessing = prep.replace(extra=split_legacy_extra(
            (start.get("preprocessing") or {}).get("extra") or {})[0])
    return model
