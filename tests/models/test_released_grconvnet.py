"""The GR-ConvNet authors' released ``trained-models/`` files (issue 23): ``torch.save(model)`` of
``inference.models.grconvnet3.GenerativeResnet`` in torch's legacy (non-zip) format, whose
residual blocks are ``inference.models.grconvnet3.ResidualBlock``.

Each fixture is written the way the released file it stands for was: a model built with the
authors' constructor (test stand-in ``authors_code/grconvnet3.py``, loaded under its real module
name), saved with ``torch.save(model, f, _use_new_zipfile_serialization=False)``.  The reference
for the weights is what the authors' own code gives, ``torch.save(model.state_dict())``; the
reference for the outputs is the authors' module itself.
"""

from __future__ import annotations

import io
import pickle
import sys
import warnings
import zipfile

import pytest
import torch
from authors_grconvnet import RELEASED, build, registered, save_released, save_state_dict
from model_helpers import build as build_egagrasp
from torch import nn

from egagrasp import models
from egagrasp.cli.main import main
from egagrasp.models.checkpoint import read
from egagrasp.models.hub import open_weights
from egagrasp.models.pickle_import import read_pickled_model

_LEGACY_MAGIC = 0x1950A86A20F9469CFC6C  # torch/serialization.py MAGIC_NUMBER


class _NoGlobals(pickle.Unpickler):
    def find_class(self, module, name):  # the header pickles hold plain values only
        raise AssertionError(f"header pickle references {module}.{name}")


def _legacy_header(data: bytes) -> tuple:
    f = io.BytesIO(data)
    return tuple(_NoGlobals(f).load() for _ in range(3))


def _authors_outputs(model: nn.Module, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
    model.eval()
    with torch.no_grad():
        return tuple(model(x))


@pytest.mark.parametrize("key", list(RELEASED))
def test_convert_a_released_file(key, tmp_path, monkeypatch, capsys):
    """README: ``egagrasp convert epoch_19_iou_0.98 --out grconvnet.pt``, on each released
    file's format: cornell ch16 ``epoch_30_iou_0.97``, cornell ch32 ``epoch_19_iou_0.98``,
    jacquard RGB-D ``epoch_48_iou_0.93``, jacquard depth-only ``epoch_50_iou_0.94``."""
    spec = RELEASED[key]
    model = build(spec)
    monkeypatch.chdir(tmp_path)
    save_released(model, spec.name)
    save_state_dict(model, "authors_state_dict.pt")

    data = (tmp_path / spec.name).read_bytes()  # it really is the released files' format
    assert not zipfile.is_zipfile(tmp_path / spec.name)
    magic, protocol, sys_info = _legacy_header(data)
    assert (magic, protocol, sys_info["little_endian"]) == (_LEGACY_MAGIC, 1001, True)
    assert b"cinference.models.grconvnet3\nGenerativeResnet\n" in data
    assert b"cinference.models.grconvnet3\nResidualBlock\n" in data
    assert b"cinference.models.grasp_model\n" not in data

    assert main(["convert", spec.name, "--out", "grconvnet.pt"]) == 0  # no --model
    text = capsys.readouterr().out
    assert "inference.models.grconvnet3.GenerativeResnet; nothing in it was run" in text
    assert "inference" not in sys.modules  # the authors' code was not imported

    ref = torch.load("authors_state_dict.pt", weights_only=True)
    ckpt = read("grconvnet.pt")
    assert list(ckpt["state_dict"]) == list(ref)
    for name, tensor in ref.items():
        got = ckpt["state_dict"][name]
        assert got.dtype == tensor.dtype and got.shape == tensor.shape, name
        assert torch.equal(got, tensor), name
    cfg = ckpt["model"]
    assert cfg["name"] == "grconvnet" and cfg["in_channels"] == spec.input_channels
    assert cfg["options"]["channels"] == spec.channel_size
    assert cfg["options"]["dropout"] is spec.dropout
    assert cfg["options"]["prob"] == pytest.approx(spec.prob)

    net = models.load("grconvnet.pt")
    x = torch.randn(2, spec.input_channels, 32, 40, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        ours = tuple(net(x))
    theirs = _authors_outputs(model, x)
    assert theirs[0].shape == (2, 1, 32, 40)
    torch.testing.assert_close(ours, theirs, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("layout", ["released", "current"],
                         ids=["grconvnet3.ResidualBlock", "grasp_model.ResidualBlock"])
@pytest.mark.parametrize("legacy", [True, False], ids=["legacy", "zip"])
def test_both_block_paths_in_both_formats(layout, legacy, tmp_path):
    """cornell ch16 ``epoch_30_iou_0.97`` as released (legacy, block in grconvnet3), and as the
    authors' current code would save it (block in grasp_model), in either torch format; read
    directly and as a ``--weights`` file."""
    spec = RELEASED["cornell-ch16"]
    model = build(spec, layout)
    src = tmp_path / spec.name
    save_released(model, src, legacy=legacy)
    if legacy:
        pickled = src.read_bytes()
    else:
        with zipfile.ZipFile(src) as zf:
            pickled = zf.read(next(n for n in zf.namelist() if n.endswith("/data.pkl")))
    where = "grconvnet3" if layout == "released" else "grasp_model"
    assert f"inference.models.{where}\nResidualBlock\n".encode() in pickled

    pm = read_pickled_model(src)
    assert pm.class_name == "inference.models.grconvnet3.GenerativeResnet"
    ref = model.state_dict()
    assert list(pm.state_dict) == list(ref)
    assert all(torch.equal(pm.state_dict[k], v) and pm.state_dict[k].dtype == v.dtype
               for k, v in ref.items())

    net = models.open_model(src, log=None)  # the file itself as --weights, no --model
    assert net.meta["pickled_class"] == pm.class_name
    x = torch.randn(1, 4, 24, 24, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        torch.testing.assert_close(tuple(net(x)), _authors_outputs(model, x), rtol=1e-5,
                                   atol=1e-6)
    assert "inference" not in sys.modules


def _as_authors_class(net: nn.Module, module: str, name: str) -> nn.Module:
    """A copy of ``net`` whose class is ``module.name`` (the GG-CNN authors' path)."""
    import copy

    twin = copy.deepcopy(net)
    twin.__class__ = type(name, (type(net),), {"__module__": module, "__qualname__": name})
    return twin


@pytest.mark.parametrize("arch, module, name, release", [
    ("ggcnn", "models.ggcnn", "GGCNN", "ggcnn_weights_cornell/ggcnn_epoch_23_cornell"),
    ("ggcnn2", "models.ggcnn2", "GGCNN2", "ggcnn2_weights_cornell/epoch_50_cornell"),
])
@pytest.mark.parametrize("legacy", [True, False], ids=["legacy", "zip"])
def test_ggcnn_whole_model_pickles_still_work(arch, module, name, release, legacy, tmp_path):
    """The GG-CNN authors' whole-model pickles (``release`` in their v0.1 downloads)."""
    from model_helpers import randomize_batchnorm

    net = randomize_batchnorm(build_egagrasp(arch, in_channels=1))
    authors = _as_authors_class(net, module, name)
    src = tmp_path / release.rsplit("/", 1)[-1]
    with registered(authors, roots=("models.",)), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy saver finds no source for the stand-in
        torch.save(authors, src, _use_new_zipfile_serialization=not legacy)
    assert zipfile.is_zipfile(src) is not legacy
    pm = read_pickled_model(src)
    assert pm.class_name == f"{module}.{name}" and pm.model == arch
    loaded = open_weights(src)
    ref = net.state_dict()
    assert set(loaded.state_dict()) == set(ref)
    assert all(torch.equal(loaded.state_dict()[k], v) for k, v in ref.items())
