"""Grasp networks: a registry of EGA-Net, its ablations and the comparison baselines.

>>> from egagrasp import models
>>> net = models.build("eganet")
>>> q, c, s, w = net(torch.zeros(1, 4, 224, 224))

The names below are loaded on first use (PEP 562 ``__getattr__``), so that importing a light
submodule such as :mod:`egagrasp.models.hub` (the CLI's ``--weights`` defaults) does not load
torch: ``egagrasp --help`` stays fast.  For the same reason the architecture modules, which
register themselves (``@register``), are imported at the registry's first look-up
(:func:`_import_architectures`): the registry itself imports no model module.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from . import registry  # light: no torch

#: public name → submodule defining it
_EXPORTS = {
    "GraspMaps": "base", "GraspNet": "base",
    "load": "hub", "save": "checkpoint",
    "count_flops": "flops", "count_parameters": "flops",
    "DEFAULT_WEIGHTS": "hub", "open_model": "hub",
    "optimize_for_inference": "optimize",
    "available": "registry", "build": "registry", "describe": "registry", "register": "registry",
}

__all__ = ["GraspMaps", "GraspNet", "available", "build", "describe", "register", "save", "load",
           "count_flops", "count_parameters", "optimize_for_inference", "open_model",
           "DEFAULT_WEIGHTS"]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time see __getattr__
    from .base import GraspMaps, GraspNet
    from .checkpoint import save
    from .flops import count_flops, count_parameters
    from .hub import DEFAULT_WEIGHTS, load, open_model
    from .optimize import optimize_for_inference
    from .registry import available, build, describe, register


def _import_architectures() -> None:
    """Fill the registry: importing each architecture module runs its ``@register``."""
    from . import baselines, eganet  # noqa: F401


registry.fill_with(_import_architectures)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
