"""What a plain state dict tells, and the model made of it.

The generic half of reading published weights: the key names are compared with every
registered layout (:func:`guess_architecture`), the options the tensors tell are read with the
architecture's own :class:`~egagrasp.models.pretrained.PublishedWeights`
(:func:`infer_options`), the weights are loaded strictly with a message that names the fix
(:func:`load_strict`), and the model gets the preprocessing its authors trained with
(:func:`from_state_dict`).  What each architecture knows sits next to its code, in its
``@register(..., published=...)``.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import torch
from torch import nn

from egagrasp.errors import CheckpointError
from egagrasp.preprocessing import Preprocessing

from .pickle_import import PickledModel
from .registry import available, build, published
from .weights_file import few, is_state_dict, torch_reason, what

#: input channels → (Preprocessing.channels, in words)
INPUT_CHANNELS = {1: ("d", "depth-only"), 3: ("rgb", "RGB"), 4: ("drgb", "RGB-D")}


@functools.lru_cache(maxsize=1)
def _reference_key_sets() -> tuple[tuple[str, frozenset[str]], ...]:
    """(name, state-dict keys) of every registered model (and of each published layout of
    it), built on the meta device: names only, no memory, no initialisation cost."""
    names = available()
    variants = [(name, {}) for name in names] + [
        (name, dict(options)) for name in names
        for options in getattr(published(name), "layouts", ())]
    out = []
    with torch.device("meta"):
        for name, options in variants:
            out.append((name, frozenset(build(name, **options).state_dict())))
    return tuple(out)


def guess_architecture(sd: dict[str, Any]) -> list[str]:
    """Registered models whose state-dict key names match ``sd``'s (exactly, or the closest
    ones above 80 % overlap); [] when nothing resembles it."""
    keys = frozenset(sd)
    scored = []
    for name, ref in _reference_key_sets():
        score = len(keys & ref) / max(1, len(keys | ref))
        scored.append((score, name))
    best = max(score for score, _ in scored)
    if best < 0.8:
        return []
    return list(dict.fromkeys(name for score, name in scored if score == best))


def _a(word: str) -> str:
    return f"{'an' if word[:1].lower() in 'aeiou' else 'a'} {word}"


def display_name(model: str) -> str:
    """How ``model`` is called in messages (``GR-ConvNet``)."""
    cfg = published(model)
    return cfg.display if cfg is not None else model


def _architecture_phrase(names: list[str], n_keys: int) -> str:
    shown = " or ".join(display_name(n) for n in names)
    return (f"this looks like {_a(shown)} state dict ({n_keys} keys); pass "
            + " or ".join(f"--model {n}" for n in names))


def needs_model_hint(sd: dict[str, Any]) -> str:
    """Which ``--model`` a plain state dict wants, or that none fits."""
    guess = guess_architecture(sd)
    if guess:
        return _architecture_phrase(guess, len(sd))
    return (f"its {len(sd)} keys ({few(sd)}) match no architecture egagrasp knows "
            f"({', '.join(available())})")


def infer_options(model: str, sd: dict[str, torch.Tensor]) -> dict[str, Any]:
    """What ``sd``'s tensors tell about the ``model`` they were trained as: ``in_channels``
    (1 depth-only, 3 RGB, 4 RGB-D) and what the architecture's ``PublishedWeights.infer``
    reads (GR-ConvNet's ``channels``, GG-CNN2's ``upsample`` layout and non-default filter
    sizes, the EGA-Net family's ``base_channels``)."""
    cfg = published(model)
    first = sd.get(cfg.first_conv) if cfg is not None else None
    if not isinstance(first, torch.Tensor) or first.dim() != 4:
        # the first conv's weight is (out, in, k, k) in every architecture here
        first = next((v for v in sd.values() if isinstance(v, torch.Tensor) and v.dim() == 4),
                     None)
    out: dict[str, Any] = {}
    if first is not None:
        out["in_channels"] = int(first.shape[1])
    if cfg is not None and cfg.infer is not None:
        out.update(cfg.infer(sd))
    return out


def describe_options(options: dict[str, Any]) -> str:
    """``in_channels=4 (RGB-D), channels=16``."""
    parts = []
    for k, v in options.items():
        if k == "in_channels" and v in INPUT_CHANNELS:
            parts.append(f"in_channels={v} ({INPUT_CHANNELS[v][1]})")
        else:
            parts.append(f"{k}={v}")
    return ", ".join(parts)


def load_strict(net: nn.Module, sd: dict[str, Any], source: Any, model: str,
                inferred: dict[str, Any]) -> None:
    """``net.load_state_dict(sd, strict=True)`` with a short message naming the fix."""
    if not is_state_dict(sd):
        raise CheckpointError(f"{source} holds no state dict of tensors ({what(sd)})")
    own = net.state_dict()
    missing = [k for k in own if k not in sd]
    unexpected = [k for k in sd if k not in own]
    if missing or unexpected:
        guess = guess_architecture(sd)
        if guess and model not in guess:
            raise CheckpointError(f"{source}: not {_a(model)} state dict: "
                                  + _architecture_phrase(guess, len(sd)))
        parts = []
        if missing:
            parts.append(f"{len(missing)} of the {len(own)} tensors it needs are missing "
                         f"({few(missing)})")
        if unexpected:
            parts.append(f"{len(unexpected)} of the file's {len(sd)} are unexpected "
                         f"({few(unexpected)})")
        raise CheckpointError(f"{source}: not {_a(model)} state dict: " + "; ".join(parts))
    bad = [k for k in own if tuple(sd[k].shape) != tuple(own[k].shape)]
    if bad:
        k = bad[0]
        said = f"; the file says {describe_options(inferred)}" if inferred else ""
        raise CheckpointError(
            f"{source}: the {model} weights do not fit the model built with "
            f"{getattr(net, 'model_config', {}).get('options', {})} and "
            f"in_channels={getattr(net, 'model_config', {}).get('in_channels', '?')}: "
            f"{len(bad)} of {len(own)} tensors differ in shape, e.g. {k} is "
            f"{tuple(sd[k].shape)} in the file, {tuple(own[k].shape)} in the model{said}; "
            "drop or correct the --model-option that contradicts it")
    try:
        net.load_state_dict(sd, strict=True)
    except RuntimeError as exc:  # e.g. a dtype that cannot be copied
        raise CheckpointError(f"{source}: the {model} weights do not load: "
                              f"{torch_reason(exc)}") from exc


def reference_preprocessing(model: str, in_channels: int) -> Preprocessing:
    """The preprocessing ``model``'s authors trained with (its ``PublishedWeights``), fed
    ``in_channels`` channels; the defaults for a model that says nothing."""
    cfg = published(model)
    prep = Preprocessing(**(cfg.preprocessing if cfg is not None else {}))
    return prep.replace(channels=INPUT_CHANNELS[in_channels][0])


def from_state_dict(sd: dict[str, torch.Tensor], model: str, source: Any = "state dict",
                    in_channels: int | None = None, inferred_extra: dict | None = None,
                    **options: Any) -> nn.Module:
    """Build ``model`` from what ``sd`` tells (:func:`infer_options`) overridden by the given
    options, load ``sd`` strictly, and attach the preprocessing its authors trained with.

    ``.meta["inferred"]`` lists what was taken from the weights rather than given.
    """
    if model not in available():
        raise CheckpointError(f"unknown --model {model!r}; available: {', '.join(available())}")
    if not is_state_dict(sd):
        raise CheckpointError(f"{source} does not hold a plain state dict of tensors "
                              f"({what(sd)})")
    inferred = {**infer_options(model, sd), **(inferred_extra or {})}
    given = dict(options)
    if in_channels is not None:
        given["in_channels"] = in_channels
    used = {**inferred, **given}
    cin = used.pop("in_channels", None)
    if cin is None:
        raise CheckpointError(f"{source} holds no convolution weights: not a grasp network")
    if cin not in INPUT_CHANNELS:
        raise CheckpointError(f"{source}: its first convolution takes {cin} input channels; "
                              "egagrasp feeds 1 (depth), 3 (RGB) or 4 (RGB-D)")
    try:
        net = build(model, in_channels=int(cin), **used)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{source}: cannot build {model} with {used}: {exc}") from exc
    load_strict(net, sd, source, model, inferred)
    net.preprocessing = reference_preprocessing(model, cin)
    net.meta = {"source": str(source), "published": True,
                "inferred": {k: v for k, v in inferred.items() if k not in given}}
    net.eval()
    return net


def from_pickled(pm: PickledModel, path: Path, model: str | None, in_channels: int | None,
                 **options: Any) -> nn.Module:
    """The model of a :class:`~egagrasp.models.pickle_import.PickledModel` (its class tells
    the architecture; ``model``, if given, must agree)."""
    if pm.model and model and model != pm.model:
        raise CheckpointError(f"{path} is a pickled {pm.class_name}, a {pm.model} model: pass "
                              f"--model {pm.model} (or leave --model out)")
    name = model or pm.model
    cfg = published(name)
    extra = cfg.from_pickle(pm.attributes) if cfg is not None and cfg.from_pickle else {}
    net = from_state_dict(pm.state_dict, name, path, in_channels, inferred_extra=extra,
                          **options)
    net.meta["pickled_class"] = pm.class_name
    return net


def from_published(content: Any, path: Path, model: str | None, in_channels: int | None,
                   not_weights: str, **options: Any) -> nn.Module:
    """The model of what a weights file at ``path`` holds, other than an egagrasp checkpoint:
    a pickled whole model, or a plain state dict of the architecture ``model`` names.
    ``not_weights`` ends the message for anything else (``"holds no model weights"``)."""
    if isinstance(content, PickledModel):
        return from_pickled(content, path, model, in_channels, **options)
    if not is_state_dict(content):
        raise CheckpointError(f"{path} {not_weights} ({what(content)})")
    if not model:
        raise CheckpointError(f"{path} is a plain state dict: say which architecture it is "
                              f"with --model; {needs_model_hint(content)}")
    return from_state_dict(content, model, path, in_channels, **options)
