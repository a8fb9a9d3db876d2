"""Self-describing checkpoints: weights + everything needed to rebuild and feed the model.

File layout (a plain dict, loadable with ``torch.load(path, weights_only=True)``)::

    {"format": "egagrasp-checkpoint", "format_version": 1, "egagrasp_version": "...",
     "model": {"name": ..., "in_channels": ..., "options": {...}},
     "preprocessing": {...Preprocessing fields...},
     "meta": {...free-form: epoch, metrics, dataset...},
     "state_dict": {...}}

Writes go to a temporary file in the same folder, are flushed and fsynced, then renamed over
the target (atomic on POSIX), so a crash never leaves a half-written checkpoint.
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

FORMAT = "egagrasp-checkpoint"
FORMAT_VERSION = 1


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` through a temp file + fsync + rename in the target's folder."""
    return atomic_write(path, lambda f: torch.save(obj, f), fsync=True)


def _plain(value: Any) -> Any:
    """Keep config values to types ``weights_only`` unpickling accepts."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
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
        "model": _plain(config),
        "preprocessing": _plain(prep.to_dict()),
        "meta": _plain(meta or {}),
        "state_dict": state,
    }


def save(model: nn.Module, path: str | os.PathLike, preprocessing: Preprocessing | None = None,
         meta: dict | None = None) -> Path:
    """Write ``model``'s weights and config to ``path`` atomically; returns the path."""
    return atomic_torch_save(checkpoint_dict(model, preprocessing, meta), path)


def read(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a checkpoint file (weights_only); raises CheckpointError."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt, truncated, or a pickled whole model
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(
            f"{path} is not an egagrasp checkpoint (no 'format': {FORMAT!r}); a plain published "
            "state dict can be loaded with load_state_dict(path, model=NAME)"
        )
    if ckpt.get("format_version", 0) > FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has format version {ckpt['format_version']}, newer than this egagrasp "
            f"understands ({FORMAT_VERSION}); upgrade egagrasp"
        )
    return ckpt


def load(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> nn.Module:
    """Rebuild a model from a checkpoint file or a packaged name (``"eganet-s-sim"``).

    The result is in eval mode and has ``.preprocessing`` and ``.meta``.
    """
    from .hub import PACKAGED, resolve
    from .registry import build

    if str(path) in PACKAGED:
        path = resolve(path)
    ckpt = read(path)
    cfg = ckpt["model"]
    try:
        model = build(cfg["name"], in_channels=int(cfg["in_channels"]), **cfg.get("options", {}))
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: cannot rebuild model from {cfg}: {exc}") from exc
    try:
        model.load_state_dict(ckpt["state_dict"], strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not fit {cfg['name']}: {exc}") from exc
    model.preprocessing = Preprocessing.from_dict(ckpt["preprocessing"])
    model.meta = ckpt.get("meta", {})
    model.eval()
    return model.to(map_location)


def load_state_dict(path: str | os.PathLike, model: str, in_channels: int | None = None,
                    **options: Any) -> nn.Module:
    """Load a *published* plain state dict (GR-ConvNet, GG-CNN, GG-CNN2) into ``model``.

    The reference repos save either a state dict or a pickled whole model; only state dicts
    are read (``weights_only=True``).  The model gets the preprocessing its authors trained
    with (REFERENCE.md §3) as ``.preprocessing``.
    """
    from egagrasp.preprocessing import reference_preprocessing

    from .registry import build

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"weights file not found: {path}")
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(
            f"cannot read {path} as a state dict ({exc}); pickled whole-model files are not "
            "loaded for safety: re-save with torch.save(model.state_dict(), ...)"
        ) from exc
    if isinstance(sd, dict) and sd.get("format") == FORMAT:
        return load(path)
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise CheckpointError(f"{path} does not hold a plain state dict of tensors")
    prep = reference_preprocessing(model)
    if in_channels is None:  # the first conv's weight is (out, in, k, k) in every reference
        first = next((v for v in sd.values() if v.dim() == 4), None)
        if first is None:
            raise CheckpointError(f"{path} holds no convolution weights")
        in_channels = int(first.shape[1])
    net = build(model, in_channels=in_channels, **options)
    try:
        net.load_state_dict(sd, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: not a {model} state dict: {exc}") from exc
    channels = {1: "d", 3: "rgb", 4: "drgb"}.get(in_channels)
    if channels is None:
        raise CheckpointError(f"{path}: cannot tell the input of a {in_channels}-channel model")
    prep = prep.replace(channels=channels)
    net.preprocessing = prep
    net.meta = {"source": str(path), "published": True}
    net.eval()
    return net
