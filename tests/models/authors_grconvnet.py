"""The GR-ConvNet authors' released ``trained-models/*`` files, rebuilt for tests.

Those files are ``torch.save(model)`` of ``inference.models.grconvnet3.GenerativeResnet`` in
torch's *legacy* (non-zip) serialisation, with the residual blocks pickled as
``inference.models.grconvnet3.ResidualBlock`` (the class lived there when they were saved).
:func:`build` makes such a model with the test stand-in of the authors' code
(``authors_code/grconvnet3.py``, loaded under its real module name) and :func:`save_released`
writes it the way the released files are written.  The fake ``inference.*`` modules are in
``sys.modules`` only while saving, so a reader that imported them would fail.

Importable as ``authors_grconvnet`` from ``tests/models``; other test folders load it by path.
"""

from __future__ import annotations

import contextlib
import importlib.util
import sys
import types
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

AUTHORS_CODE = Path(__file__).resolve().with_name("authors_code")


@dataclass(frozen=True)
class Released:
    """One released file of skumra/robotic-grasping and the constructor arguments it was
    trained with (folder name: dataset, input, ``drop1``/``drop0``, ``chNN`` = channel_size)."""

    path: str
    input_channels: int
    channel_size: int
    dropout: bool
    prob: float = 0.1  # train_network.py's --dropout-prob default

    @property
    def name(self) -> str:
        return self.path.rsplit("/", 1)[-1]


RELEASED = {
    "cornell-ch16": Released(
        "trained-models/cornell-randsplit-rgbd-grconvnet3-drop1-ch16/epoch_30_iou_0.97", 4, 16,
        True),
    "cornell-ch32": Released(
        "trained-models/cornell-randsplit-rgbd-grconvnet3-drop1-ch32/epoch_19_iou_0.98", 4, 32,
        True),
    "jacquard-rgbd": Released(
        "trained-models/jacquard-rgbd-grconvnet3-drop0-ch32/epoch_48_iou_0.93", 4, 32, False),
    "jacquard-d": Released(
        "trained-models/jacquard-d-grconvnet3-drop0-ch32/epoch_50_iou_0.94", 1, 32, False),
}


def _load(name: str, file: Path) -> types.ModuleType:
    """``file`` executed as module ``name`` (not registered in ``sys.modules``)."""
    spec = importlib.util.spec_from_file_location(name, file)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_CODE: dict[str, types.ModuleType] = {}


def authors_code(layout: str = "released") -> types.ModuleType:
    """The stand-in ``inference.models.grconvnet3`` module.

    ``layout="released"``: ResidualBlock is ``inference.models.grconvnet3.ResidualBlock`` (the
    released files); ``"current"``: grconvnet3 uses ``inference.models.grasp_model
    .ResidualBlock``, as the authors' repository does today.
    """
    if layout not in ("released", "current"):
        raise ValueError(f"layout must be 'released' or 'current', not {layout!r}")
    if layout not in _CODE:
        mod = _load("inference.models.grconvnet3", AUTHORS_CODE / "grconvnet3.py")
        if layout == "current":
            parts = _load("inference.models.grasp_model", AUTHORS_CODE / "grasp_model.py")
            mod.ResidualBlock = parts.ResidualBlock  # `from ...grasp_model import ResidualBlock`
        _CODE[layout] = mod
    return _CODE[layout]


def randomize(model: nn.Module, seed: int = 0) -> nn.Module:
    """Trained-looking BN state (statistics, affine terms, batch counter) and non-zero biases,
    so a mix-up of any two tensors changes the outputs."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.BatchNorm2d):
                c = m.num_features
                m.running_mean.copy_(torch.rand(c, generator=g) - 0.5)
                m.running_var.copy_(torch.rand(c, generator=g) + 0.5)
                m.weight.copy_(torch.rand(c, generator=g) + 0.5)
                m.bias.copy_(torch.rand(c, generator=g) * 0.4 - 0.2)
                m.num_batches_tracked.fill_(int(torch.randint(1, 10**6, (), generator=g)))
            elif isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)) and m.bias is not None:
                m.bias.copy_(torch.rand(m.bias.shape, generator=g) * 0.2 - 0.1)
    return model


def build(spec: Released, layout: str = "released", seed: int = 0) -> nn.Module:
    """The authors' GenerativeResnet for ``spec`` (their constructor, their init), randomized."""
    code = authors_code(layout)
    torch.manual_seed(seed)
    model = code.GenerativeResnet(input_channels=spec.input_channels,
                                  channel_size=spec.channel_size, dropout=spec.dropout,
                                  prob=spec.prob)
    return randomize(model, seed)


@contextlib.contextmanager
def registered(model: nn.Module, roots: tuple[str, ...] = ("inference.",)):
    """The classes of ``model`` from modules under ``roots`` importable under their names (with
    their source files where there is one, so a legacy save stores the source as the released
    files do), then removed."""
    fakes: dict[str, types.ModuleType] = {}
    for m in model.modules():
        cls = type(m)
        if not cls.__module__.startswith(roots):
            continue
        parts = cls.__module__.split(".")
        for i in range(1, len(parts) + 1):
            name = ".".join(parts[:i])
            if name not in fakes:
                fakes[name] = types.ModuleType(name)
                if i < len(parts):
                    fakes[name].__path__ = []  # a package
        mod = fakes[cls.__module__]
        source = AUTHORS_CODE / f"{parts[-1]}.py"
        if cls.__module__.startswith("inference.") and source.is_file():
            mod.__file__ = str(source)
        setattr(mod, cls.__name__, cls)
    before = {k: sys.modules.get(k) for k in fakes}
    sys.modules.update(fakes)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def save_released(model: nn.Module, path, legacy: bool = True) -> None:
    """``torch.save(model, path)`` in the legacy format of the released files (or zip)."""
    with registered(model), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy saver's notes on source code
        torch.save(model, path, _use_new_zipfile_serialization=not legacy)


def save_state_dict(model: nn.Module, path) -> None:
    """What the authors' own code gives as the weights: ``torch.save(model.state_dict())``."""
    torch.save(model.state_dict(), path)
