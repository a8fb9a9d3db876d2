"""The egagrasp checkpoint file format: weights + everything needed to rebuild and feed the
model.

File layout (a plain dict, loadable with ``torch.load(path, weights_only=True)``)::

    {"format": "egagrasp-checkpoint", "format_version": 1, "egagrasp_version": "...",
     "model": {"name": ..., "in_channels": ..., "options": {...}},
     "preprocessing": {...Preprocessing fields...},
     "meta": {...free-form: epoch, metrics, dataset...},
     "state_dict": {...}}

Writes go to a temporary file in the same folder, are flushed and fsynced, then renamed over
the target (atomic on POSIX), so a crash never leaves a half-written checkpoint.  Reads go
through :func:`~egagrasp.models.weights_file.read_weights_file` (nothing in the file runs);
the other kinds of weights file (plain state dicts, pickled whole models) are made models by
:mod:`egagrasp.models.state_dicts`, and :mod:`egagrasp.models.hub` opens any of them.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from egagrasp.errors import CheckpointError
from egagrasp.fileio import atomic_write
from egagrasp.preprocessing import Preprocessing

from .pickle_import import PickledModel
from .registry import build_from_config
from .state_dicts import describe_options, load_strict, needs_model_hint
from .weights_file import AGAIN, is_state_dict, read_weights_file, what

FORMAT = "egagrasp-checkpoint"
FORMAT_VERSION = 1


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` through a temp file + fsync + rename in the target's folder."""
    return atomic_write(path, lambda f: torch.save(obj, f), fsync=True)


def to_plain(value: Any) -> Any:
    """Keep config values to types ``weights_only`` unpickling accepts."""
    if isinstance(value, dict):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if hasattr(value, "item"):  # numpy / torch scalars
        return value.item()
    return str(value)


def checkpoint_dict(model: nn.Module, preprocessing: Preprocessing | None = None,
                    meta: dict | None = None) -> dict[str, Any]:
    """The checkpoint payload of ``model`` (built by :func:`egagrasp.models.build`)."""
    from egagrasp import __version__

    config = getattr(model, "model_config", None)
    if config is None:
        raise CheckpointError(
            "model has no model_config: build it with egagrasp.models.build(name, ...) so the "
            "checkpoint can describe how to rebuild it"
        )
    prep = preprocessing or getattr(model, "preprocessing", None) or Preprocessing()
    model_ = getattr(model, "module", model)  # unwrap DDP
    state = {k: v.detach().cpu() for k, v in model_.state_dict().items()}
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "egagrasp_version": __version__,
        "model": to_plain(config),
        "preprocessing": to_plain(prep.to_dict()),
        "meta": to_plain(meta or {}),
        "state_dict": state,
    }


def save(model: nn.Module, path: str | os.PathLike, preprocessing: Preprocessing | None = None,
         meta: dict | None = None) -> Path:
    """Write ``model``'s weights and config to ``path`` atomically; returns the path."""
    return atomic_torch_save(checkpoint_dict(model, preprocessing, meta), path)


# ------------------------------------------------------------------ reading


def check_checkpoint(ckpt: Any, path: Path) -> dict[str, Any]:
    """``ckpt`` (the content of ``path``) if it is an egagrasp checkpoint this version reads;
    CheckpointError naming the fix otherwise."""
    if not is_checkpoint(ckpt):
        if is_state_dict(ckpt):
            hint = "; it is a plain state dict: " + needs_model_hint(ckpt)
        else:
            hint = f" ({what(ckpt)})"
        raise CheckpointError(f"{path} is not an egagrasp checkpoint (no 'format': {FORMAT!r})"
                              + hint)
    if ckpt.get("format_version", 0) > FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has format version {ckpt['format_version']}, newer than this egagrasp "
            f"understands ({FORMAT_VERSION}); upgrade egagrasp"
        )
    missing = [k for k in ("model", "preprocessing", "state_dict") if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path} is a damaged egagrasp checkpoint: no {', '.join(missing)}"
                              f"; {AGAIN}, or use the run's other checkpoint")
    return ckpt


def read(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate an egagrasp checkpoint file (weights_only); raises CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    ckpt = read_weights_file(path)
    if isinstance(ckpt, PickledModel):
        raise CheckpointError(
            f"{path} is not an egagrasp checkpoint: it is a pickled whole model "
            f"({ckpt.class_name}); open it with --weights {path} (read without running it) or "
            f"convert it once: egagrasp convert {path} --out weights.pt")
    return check_checkpoint(ckpt, path)


def is_checkpoint(content: Any) -> bool:
    """Whether the content of a weights file says it is an egagrasp checkpoint."""
    return isinstance(content, dict) and content.get("format") == FORMAT


def from_checkpoint(ckpt: dict[str, Any], path: Path, model: str | None = None,
                    in_channels: int | None = None, **options: Any) -> nn.Module:
    """The model a checkpoint describes, its weights loaded strictly, in eval mode.

    A checkpoint rebuilds itself: ``model``, ``in_channels`` and ``options``, where given (they
    are for plain state dicts), must agree with it.
    """
    ckpt = check_checkpoint(ckpt, path)
    cfg = ckpt["model"]
    try:
        net = build_from_config(cfg)
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: cannot rebuild model from {cfg}: {exc}") from exc
    load_strict(net, ckpt["state_dict"], path, cfg.get("name", "?"), {})
    net.preprocessing = Preprocessing.from_dict(ckpt["preprocessing"])
    net.meta = ckpt.get("meta", {})
    net.eval()
    cfg = net.model_config
    if model and model != cfg["name"]:
        raise CheckpointError(
            f"{path} is an egagrasp checkpoint of {cfg['name']}, and it rebuilds itself; "
            f"--model {model} is for plain state dicts: leave it out")
    given = {**options, **({"in_channels": in_channels} if in_channels else {})}
    have = {**cfg["options"], "in_channels": cfg["in_channels"]}
    clash = {k: v for k, v in given.items() if have.get(k, object()) != to_plain(v)}
    if clash:
        raise CheckpointError(
            f"{path} is an egagrasp checkpoint of {cfg['name']} with "
            f"{describe_options(have)}; the options {describe_options(clash)} contradict "
            "it: leave them out (--model-option is for plain state dicts)")
    return net


def load(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> nn.Module:
    """Rebuild a model from a checkpoint file (:func:`egagrasp.models.load`, in
    :mod:`~egagrasp.models.hub`, also takes a packaged name).

    The result is in eval mode and has ``.preprocessing`` and ``.meta``.  A config saved
    before an option existed rebuilds with the option's legacy value
    (:func:`~egagrasp.models.registry.build_from_config`).
    """
    path = Path(path)
    return from_checkpoint(read(path), path).to(map_location)
