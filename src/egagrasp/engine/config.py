"""Every training option in one dataclass, loadable from YAML/TOML and saved with each run.

>>> cfg = TrainConfig.from_file("exp.yaml", epochs=5)      # keyword overrides win over the file
>>> cfg.save("runs/x/config.yaml")
>>> TrainConfig.load("runs/x/config.yaml") == cfg
True

``None`` means "auto" for ``augment`` (on for Cornell, off otherwise: the paper's protocol),
``deterministic`` (on for CPU), ``channels_last`` (on for CUDA), ``num_workers`` (one per core,
at most 4 per process) and ``amp`` = ``"auto"`` (bf16 on CUDA where supported, else fp32).

The recipe options (:data:`RECIPE_OPTIONS`: ``lr``, ``epochs``, ``val_fraction``,
``scheduler``) left unset (``None``) take the paper's recipe (:data:`PLAIN_RECIPE`) at once;
with ``init`` (a fine-tune) they stay unset here and take the few-shot recipe when the run
starts (:func:`egagrasp.engine.recipe.init_config`, ``lr`` by the number of training frames:
:func:`egagrasp.engine.recipe.few_shot_lr`).

Configs written before the augmentation options moved (issue 25) carry ``crop_anywhere``,
``colour_dropout`` and ``colour_jitter`` in ``preprocessing.extra``: they are moved into
``augment_options`` when read (:func:`egagrasp.data.augment.split_legacy_extra`), so such a
file trains as before.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from egagrasp.errors import EgaGraspError

CHOICES = {
    "split": ("iw", "ow"),
    "optimizer": ("adam", "adamw"),
    "scheduler": ("none", "cosine", "step"),
    "crop": ("center", "gt"),
    "device": ("auto", "cpu", "cuda"),
    "amp": ("auto", "none", "bf16", "fp16"),
}

#: options that may differ between a run and its resumption (``epochs`` extends or shortens the
#: run, the rest are runtime details; a different ``device`` continues, but not bit-identically)
RESUME_MAY_CHANGE = frozenset({
    "epochs", "num_workers", "progress", "tensorboard", "resume", "out", "cache_dir", "root",
    "val_every", "eval_batch_size", "device",
})


#: the options that are mappings (``from_dict`` merges their overrides key by key)
MAPPINGS = ("model_options", "dataset_options", "preprocessing", "augment_options")

#: the paper's recipe: what the options of :data:`RECIPE_OPTIONS` left unset take without
#: ``init`` (with it: :data:`egagrasp.engine.recipe.FEW_SHOT_DEFAULTS`)
PLAIN_RECIPE: dict[str, Any] = {"lr": 1e-4, "epochs": 50, "val_fraction": 0.1,
                                "scheduler": "none"}
RECIPE_OPTIONS = tuple(PLAIN_RECIPE)


class ConfigError(EgaGraspError, ValueError):
    """A training option is unknown or has an invalid value (the message names it)."""


@dataclass
class TrainConfig:
    """All options of a training run (units: epochs, images, pixels; ``lr`` per step).

    Data: ``dataset`` (an :func:`egagrasp.data.open_dataset` kind: cornell | jacquard | folder),
    ``root``, ``dataset_options`` (passed to ``open_dataset``), ``split`` (``iw`` image-wise or
    ``ow`` object-wise), ``folds`` (k of the k-fold split; 10 → 90 % train / 10 % test as in the
    paper; 1 = no test split, every item trains), ``fold`` (which fold is the test split,
    0…k-1), ``val_fraction`` (share of the *training* part held out for model selection; 0 = no validation, the last epoch is kept),
    ``augment``, ``augment_options`` (:class:`~egagrasp.data.augment.Augmentation` fields,
    e.g. ``crop_anywhere``, ``colour_dropout``, ``colour_jitter``: how the training crops are
    cut and coloured; they never reach a checkpoint's preprocessing), ``input_size``,
    ``crop``, ``preprocessing`` (other :class:`~egagrasp.preprocessing.Preprocessing` fields,
    e.g. ``width_scale``).

    Model and optimisation: ``model`` (a registry name), ``model_options``, ``epochs``,
    ``batch_size`` (global: split over the processes of a distributed run), ``lr``,
    ``optimizer``, ``weight_decay``, ``scheduler`` (per-epoch: none | cosine to ``min_lr`` |
    step ×``step_gamma`` every ``step_size`` epochs), ``loss_quality``/``loss_angle``/
    ``loss_width`` (α, β, γ), ``loss_positive_weight`` (k: labelled pixels weigh ``1 + k``
    in every loss term; 0 = the paper's plain mean), ``loss_negative`` (weight of the
    quality term at grasps that were tried and failed, a dataset's ``_failed.txt``: it pushes
    the quality down there; 0 = ignore them), ``grad_clip`` (max gradient norm, 0 = off).

    Fine-tuning: ``init`` (a checkpoint or packaged name whose weights start the run; its
    model, options, input size and preprocessing are used, so the result runs exactly as the
    original), ``freeze_encoder_epochs`` (the encoder — every layer before the first
    upsampling, :meth:`egagrasp.models.base.GraspNet.encoder_parameters` — is not trained
    for the first N epochs).  With ``init``, the recipe options left unset take the few-shot
    recipe (module doc).

    Runtime: ``seed``, ``deterministic``, ``device``, ``amp``, ``channels_last``, ``sync_bn``
    (SyncBatchNorm in distributed CUDA runs), ``num_workers``, ``cache_dir``, ``out`` (run
    folder), ``val_every`` (epochs between validations), ``top_k`` (grasps scored per image),
    ``eval_batch_size``, ``progress``, ``tensorboard``, ``resume`` (a run folder to continue).
    """

    dataset: str = "cornell"
    root: str | None = None
    dataset_options: dict[str, Any] = field(default_factory=dict)
    model: str = "eganet"
    model_options: dict[str, Any] = field(default_factory=dict)
    split: str = "iw"
    folds: int = 10
    fold: int = 0
    split_seed: int = 0
    val_fraction: float | None = None  # PLAIN_RECIPE: 0.1
    epochs: int | None = None  # PLAIN_RECIPE: 50
    batch_size: int = 8
    lr: float | None = None  # PLAIN_RECIPE: 1e-4
    optimizer: str = "adam"
    weight_decay: float = 0.0
    scheduler: str | None = None  # PLAIN_RECIPE: "none"
    step_size: int = 20
    step_gamma: float = 0.5
    min_lr: float = 0.0
    loss_quality: float = 1.0
    loss_angle: float = 10.0
    loss_width: float = 5.0
    loss_positive_weight: float = 0.0
    grad_clip: float = 0.0
    loss_negative: float = 1.0
    init: str | None = None
    freeze_encoder_epochs: int = 0
    augment: bool | None = None
    augment_options: dict[str, Any] = field(default_factory=dict)
    input_size: int = 224
    crop: str = "center"
    preprocessing: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    deterministic: bool | None = None
    device: str = "auto"
    amp: str = "auto"
    channels_last: bool | None = None
    sync_bn: bool = False
    num_workers: int | None = None
    cache_dir: str | None = None
    out: str = "runs/train"
    val_every: int = 1
    top_k: int = 1
    eval_batch_size: int | None = None
    progress: bool = True
    tensorboard: bool = True
    resume: str | None = None
    #: train on this many images of the training split only (a seeded, nested subset: the
    #: data-size curve); None = all
    train_images: int | None = None
    #: a fine-tune's replayed frames (issue 23): a folder dataset of simulated frames (e.g.
    #: ``egagrasp sim generate``) whose ``replay_frames`` items (default
    #: :data:`egagrasp.engine.datasets.REPLAY_PER_FRAME` per training frame) train with the
    #: real ones every epoch, against forgetting what the starting model knew; None = none
    replay: str | None = None
    replay_frames: int | None = None

    def __post_init__(self) -> None:
        self._move_legacy_extra()
        if self.init is None:  # the paper's recipe; a fine-tune's is resolved when it starts
            for name, value in PLAIN_RECIPE.items():
                if getattr(self, name) is None:
                    setattr(self, name, value)
        unset = {n for n in RECIPE_OPTIONS if getattr(self, n) is None}
        for name, allowed in CHOICES.items():
            value = getattr(self, name)
            if name in unset:
                continue
            if value not in allowed:
                raise ConfigError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")
        ints = {"folds": 1, "epochs": 1, "batch_size": 1, "input_size": 8, "step_size": 1,
                "val_every": 1, "top_k": 1, "fold": 0, "freeze_encoder_epochs": 0}
        for name, low in ints.items():
            value = getattr(self, name)
            if name in unset:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"{name} must be an integer >= {low}; got {value!r}")
        if self.train_images is not None and (
                isinstance(self.train_images, bool) or not isinstance(self.train_images, int)
                or self.train_images < 1):
            raise ConfigError(f"train_images must be an integer >= 1 (or null for all); got "
                              f"{self.train_images!r}")
        if self.replay_frames is not None and (
                isinstance(self.replay_frames, bool) or not isinstance(self.replay_frames, int)
                or self.replay_frames < 1):
            raise ConfigError(f"replay_frames must be an integer >= 1 (or null for the "
                              f"default); got {self.replay_frames!r}")
        if self.fold >= self.folds:
            raise ConfigError(f"fold must be in 0..{self.folds - 1} (folds={self.folds}); "
                              f"got {self.fold}")
        floats = ("val_fraction", "lr", "weight_decay", "step_gamma", "min_lr", "loss_quality",
                  "loss_angle", "loss_width", "loss_positive_weight", "grad_clip",
                  "loss_negative")
        for name in floats:
            value = getattr(self, name)
            if name in unset:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
                raise ConfigError(f"{name} must be a number >= 0; got {value!r}")
            setattr(self, name, float(value))
        if "val_fraction" not in unset and not self.val_fraction < 1:
            raise ConfigError(f"val_fraction must be in [0, 1); got {self.val_fraction}")
        if "lr" not in unset and not self.lr > 0:
            raise ConfigError(f"lr must be positive; got {self.lr}")
        for name in ("augment", "deterministic", "channels_last"):
            if getattr(self, name) not in (None, True, False):
                raise ConfigError(f"{name} must be true, false or null (auto); "
                                  f"got {getattr(self, name)!r}")
        for name in ("sync_bn", "progress", "tensorboard"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be true or false; got {getattr(self, name)!r}")
        for name in ("num_workers", "eval_batch_size"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                      or value < (0 if name == "num_workers" else 1)):
                raise ConfigError(f"{name} must be a non-negative integer or null; got {value!r}")
        for name in ("seed", "split_seed"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f"{name} must be an integer; got {value!r}")
        for name in ("dataset_options", "model_options", "preprocessing", "augment_options"):
            if not isinstance(getattr(self, name), dict):
                raise ConfigError(f"{name} must be a mapping; got {getattr(self, name)!r}")
        if self.augment_options:
            from egagrasp.data.augment import Augmentation

            try:
                Augmentation(**self.augment_options)
            except TypeError:
                known = [f.name for f in dataclasses.fields(Augmentation)]
                raise ConfigError(f"augment_options {self.augment_options}: known options are "
                                  f"{', '.join(known)}") from None
            except ValueError as exc:
                raise ConfigError(f"augment_options: {exc}") from None
        for name in ("root", "cache_dir", "resume", "init", "replay"):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, os.fspath(value))
        self.out = os.fspath(self.out)
        known = {"input_size", "crop"}
        clash = known & set(self.preprocessing)
        if clash:
            raise ConfigError(f"set {sorted(clash)} with the top-level options, not in "
                              "preprocessing")

    def _move_legacy_extra(self) -> None:
        """Training-augmentation keys in ``preprocessing.extra`` (configs written before
        issue 25) → ``augment_options`` (where both set one, ``augment_options`` wins)."""
        extra = self.preprocessing.get("extra") if isinstance(self.preprocessing, dict) else None
        if not isinstance(extra, dict) or not isinstance(self.augment_options, dict):
            return
        from egagrasp.data.augment import split_legacy_extra

        kept, moved = split_legacy_extra(extra)
        if moved:
            self.preprocessing = {**self.preprocessing, "extra": kept}
            self.augment_options = {**moved, **self.augment_options}

    # -- derived values --------------------------------------------------------------------
    @property
    def augment_resolved(self) -> bool:
        """``augment``, with auto = on for Cornell only (the paper augments Cornell alone)."""
        return self.dataset == "cornell" if self.augment is None else self.augment

    @property
    def loss_weights(self) -> dict[str, float]:
        return {"quality": self.loss_quality, "angle": self.loss_angle,
                "width": self.loss_width, "positive_weight": self.loss_positive_weight,
                "negative": self.loss_negative}

    # -- (de)serialisation -----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], **overrides: Any) -> TrainConfig:
        """Build from a mapping; ``overrides`` (``None`` values ignored) win over it.

        ``model_options``, ``dataset_options``, ``preprocessing`` and ``augment_options``
        overrides are merged key by key into the mapping's, the rest replace.
        """
        if not isinstance(d, dict):
            raise ConfigError(f"a training config must be a mapping of options, got {type(d)}")
        names = [f.name for f in dataclasses.fields(cls)]
        merged = dict(d)
        for key, value in overrides.items():
            if value is None:
                continue
            if key in MAPPINGS:
                merged[key] = {**(merged.get(key) or {}), **value}
            else:
                merged[key] = value
        unknown = [k for k in merged if k not in names]
        if unknown:
            hints = []
            for k in unknown:
                close = difflib.get_close_matches(k, names, n=1)
                hints.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
            raise ConfigError(f"unknown training option(s) {', '.join(hints)}; "
                              f"known: {', '.join(names)}")
        for key in MAPPINGS:
            if merged.get(key) is None and key in merged:
                merged[key] = {}
        try:
            return cls(**merged)
        except TypeError as exc:  # pragma: no cover - names are checked above
            raise ConfigError(str(exc)) from exc

    @classmethod
    def from_file(cls, path: str | os.PathLike, **overrides: Any) -> TrainConfig:
        """Read a ``.yaml``/``.yml`` or ``.toml`` file; ``overrides`` win (see ``from_dict``)."""
        return cls.from_dict(read_config_file(path), **overrides)

    load = from_file

    def save(self, path: str | os.PathLike) -> Path:
        """Write as YAML (atomically); the file reads back to an equal config."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        text = "# egagrasp training config (resolved: file + command-line options)\n"
        text += yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)
        tmp.write_text(text)
        os.replace(tmp, path)
        return path

    def replace(self, **changes: Any) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def differences(self, other: TrainConfig) -> dict[str, tuple[Any, Any]]:
        """``{option: (self's value, other's value)}`` for the options that differ."""
        a, b = self.to_dict(), other.to_dict()
        return {k: (a[k], b[k]) for k in a if a[k] != b[k]}


def read_config_file(path: str | os.PathLike) -> dict[str, Any]:
    """The mapping in a YAML or TOML file (chosen by extension; unknown ones are read as YAML)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    text = path.read_text()
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            data = tomllib.loads(text)
        else:
            data = yaml.safe_load(text)
    except Exception as exc:  # yaml.YAMLError / tomllib.TOMLDecodeError
        raise ConfigError(f"cannot parse {path}: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must hold a mapping of options, got {type(data).__name__}")
    return data
