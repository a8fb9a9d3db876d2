"""Name → constructor registry (timm-style). Tests iterate over it.

A leaf: it imports no model module.  Each architecture module registers itself with
:func:`register`; the package :mod:`egagrasp.models` says, with :func:`fill_with`, how to import
them all, and the first look-up (:func:`available`, :func:`build`, …) does it.  Importing this
module loads no torch, so the package can install that hook and stay light.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torch import nn

    from .pretrained import PublishedWeights

_REGISTRY: dict[str, Callable[..., nn.Module]] = {}
_DESCRIPTIONS: dict[str, str] = {}
_RECORDED: dict[str, tuple[str, ...]] = {}
_LEGACY: dict[str, dict[str, Any]] = {}
_PUBLISHED: dict[str, PublishedWeights] = {}
#: imports every architecture module (set by the package); None once it has run
_fill: Callable[[], None] | None = None


def register(name: str, description: str = "", *, recorded: tuple[str, ...] = (),
             legacy: dict[str, Any] | None = None, published: PublishedWeights | None = None
             ) -> Callable[[Callable[..., nn.Module]], Callable]:
    """Decorator: ``@register("eganet")`` records a constructor ``fn(in_channels=4, **options)``.

    ``recorded``: options written into ``model_config`` even when left at their default, so a
    later change of that default never changes what a saved checkpoint rebuilds.  ``legacy``:
    the values those options take for a config saved before they existed (see
    :func:`build_from_config`).  ``published``: what the architecture knows of the weights its
    authors published (:class:`~egagrasp.models.pretrained.PublishedWeights`).
    """

    def deco(fn: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _REGISTRY:
            raise KeyError(f"model {name!r} registered twice")
        _REGISTRY[name] = fn
        _DESCRIPTIONS[name] = description or (inspect.getdoc(fn) or "").split("\n")[0]
        _RECORDED[name] = tuple(recorded)
        _LEGACY[name] = dict(legacy or {})
        if published is not None:
            _PUBLISHED[name] = published
        return fn

    return deco


def fill_with(loader: Callable[[], None]) -> None:
    """``loader`` imports the architecture modules; it runs once, at the first look-up."""
    global _fill
    _fill = loader


def _ensure_loaded() -> None:
    global _fill
    if _fill is not None:
        loader, _fill = _fill, None
        try:
            loader()
        except BaseException:
            _fill = loader  # try again at the next look-up
            raise


def available() -> list[str]:
    """Names accepted by :func:`build`, in registration order."""
    _ensure_loaded()
    return list(_REGISTRY)


def describe(name: str) -> str:
    _ensure_loaded()
    return _DESCRIPTIONS[_check(name)]


def published(name: str) -> PublishedWeights | None:
    """What ``name``'s module says about its published weights; None when it says nothing
    (or ``name`` is not registered)."""
    _ensure_loaded()
    return _PUBLISHED.get(name)


def _check(name: str) -> str:
    if name not in _REGISTRY:
        raise ValueError(f"unknown model {name!r}; available: {', '.join(_REGISTRY)}")
    return name


def build(name: str, in_channels: int = 4, **options: Any) -> nn.Module:
    """Build a registered model; the result carries ``model_config`` to rebuild it later."""
    _ensure_loaded()
    fn = _REGISTRY[_check(name)]
    sig = inspect.signature(fn)
    accepts_kwargs = any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())
    if not accepts_kwargs:
        bad = [k for k in options if k not in sig.parameters]
        if bad:
            allowed = [p for p in sig.parameters if p != "in_channels"]
            raise ValueError(f"model {name!r} has no option(s) {bad}; its options: {allowed}")
    if not isinstance(in_channels, int) or in_channels <= 0:
        raise ValueError(f"in_channels must be a positive int, got {in_channels!r}")
    model = fn(in_channels=in_channels, **options)
    config_options = dict(options)
    for key in _RECORDED.get(name, ()):
        if key not in config_options and key in sig.parameters:
            config_options[key] = sig.parameters[key].default
    model.model_config = {"name": name, "in_channels": in_channels, "options": config_options}
    return model


def build_from_config(config: dict[str, Any]) -> nn.Module:
    """Rebuild the model a ``model_config`` (as stored in a checkpoint) describes.

    Options the config does not mention take their ``legacy`` value where the model declares
    one: the value they had before the option existed (e.g. GG-CNN2's transposed-conv form).
    """
    _ensure_loaded()
    name = config["name"]
    options = {**_LEGACY.get(_check(name), {}), **(config.get("options") or {})}
    return build(name, in_channels=int(config["in_channels"]), **options)
