"""The restricted unpickler: pickled whole models of the reference repositories are read without
importing or running anything; every other pickle is refused with the class named."""

from __future__ import annotations

import os
import pickle
import sys
import warnings

import pytest
import torch
from model_helpers import build, randomize_batchnorm, save_authors_pickle

from egagrasp import models
from egagrasp.errors import CheckpointError
from egagrasp.models.checkpoint import read
from egagrasp.models.hub import convert, open_weights
from egagrasp.models.pickle_import import RefusedPickle, read_pickled_model


def _save(net, path, legacy=False):
    with warnings.catch_warnings():  # legacy format: "Couldn't retrieve source code for ..."
        warnings.simplefilter("ignore")
        save_authors_pickle(net, path, legacy=legacy)


@pytest.fixture(scope="module")
def grconvnet16():
    net = randomize_batchnorm(build("grconvnet", in_channels=4, channels=16))
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.num_batches_tracked.fill_(1234)
    return net


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_authors_grconvnet_pickle_is_read_without_its_code(grconvnet16, tmp_path, legacy):
    path = tmp_path / "epoch_30_iou_0.97"
    _save(grconvnet16, path, legacy=legacy)
    raw = path.read_bytes() if legacy else b""
    if legacy:  # the class path is really in the file
        assert b"inference.models.grconvnet3" in raw
    assert "inference" not in sys.modules
    pm = read_pickled_model(path)
    assert "inference" not in sys.modules  # nothing was imported
    assert pm.class_name == "inference.models.grconvnet3.GenerativeResnet"
    assert pm.model == "grconvnet"
    ref = grconvnet16.state_dict()
    assert list(pm.state_dict) == list(ref)
    for k, v in ref.items():
        assert pm.state_dict[k].dtype == v.dtype, k
        assert torch.equal(pm.state_dict[k], v), k
    assert pm.attributes["dropout"] is True and pm.attributes["dropout_p"] == pytest.approx(0.1)


def test_convert_writes_a_checkpoint_with_the_original_weights(grconvnet16, tmp_path):
    src = tmp_path / "epoch_19_iou_0.98"
    _save(grconvnet16, src)
    out = tmp_path / "weights.pt"
    convert(src, out, model="grconvnet")
    ckpt = read(out)  # an egagrasp checkpoint, weights_only-loadable
    assert ckpt["model"]["name"] == "grconvnet"
    assert ckpt["model"]["in_channels"] == 4 and ckpt["model"]["options"]["channels"] == 16
    assert ckpt["meta"]["pickled_class"] == "inference.models.grconvnet3.GenerativeResnet"
    back = models.load(out)
    ref = grconvnet16.state_dict()
    assert all(torch.equal(back.state_dict()[k], v) for k, v in ref.items())
    assert back.preprocessing.channels == "drgb" and back.preprocessing.width_scale == 112.0
    x = torch.randn(1, 4, 64, 64)
    grconvnet16.eval()
    with torch.no_grad():
        torch.testing.assert_close(tuple(back(x)), tuple(grconvnet16(x)))


def test_the_pickle_path_works_as_weights_too(grconvnet16, tmp_path):
    src = tmp_path / "epoch_19"
    _save(grconvnet16, src)
    net = models.open_model(src, log=None)  # the class says which architecture it is
    assert net.model_config["name"] == "grconvnet"
    assert net.meta["pickled_class"].endswith("GenerativeResnet")
    with pytest.raises(CheckpointError, match="pass --model grconvnet"):
        open_weights(src, model="ggcnn2")


def test_authors_ggcnn2_pickle(tmp_path):
    net = build("ggcnn2", in_channels=1)
    path = tmp_path / "epoch_50_cornell"
    _save(net, path)
    pm = read_pickled_model(path)
    assert pm.class_name == "models.ggcnn2.GGCNN2" and pm.model == "ggcnn2"
    loaded = open_weights(path)
    assert loaded.model_config["options"]["upsample"] == "bilinear"
    assert all(torch.equal(loaded.state_dict()[k], v) for k, v in net.state_dict().items())


# ------------------------------------------------------------------ refusals


def _make_marker(path):  # what a malicious pickle would call
    with open(path, "w") as f:
        f.write("ran")


class _CallsSystem:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))

    def __deepcopy__(self, memo):  # copy.deepcopy would run the payload through __reduce__
        return self


class _CallsFunction:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (_make_marker, (self.marker,))


class _CallsEval:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (eval, (f"open({self.marker!r}, 'w').write('ran')",))


@pytest.mark.parametrize("payload", [_CallsSystem, _CallsFunction, _CallsEval])
@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
def test_malicious_pickle_is_refused_without_running(payload, legacy, tmp_path):
    marker = tmp_path / "marker"
    path = tmp_path / "evil.pt"
    torch.save({"weight": torch.zeros(2), "x": payload(marker)}, path,
               _use_new_zipfile_serialization=not legacy)
    with pytest.raises(RefusedPickle) as info:
        read_pickled_model(path)
    assert info.value.name and info.value.name in str(info.value)
    with pytest.raises(CheckpointError) as info:
        open_weights(path, model="grconvnet")
    text = str(info.value)
    assert "not a plain state dict and is refused" in text and str(path) in text
    assert info.value.__class__ is CheckpointError
    assert "weights_only" not in text
    expected = {_CallsSystem: os.system.__module__ + ".system",
                _CallsFunction: f"{__name__}._make_marker",
                _CallsEval: "builtins.eval"}[payload]
    assert expected in text
    assert not marker.exists()


def test_malicious_payload_inside_an_authors_model_is_refused(grconvnet16, tmp_path):
    """A known class does not make the rest of the pickle trusted."""
    marker = tmp_path / "marker"
    net = grconvnet16.__class__.__new__(grconvnet16.__class__)
    net.__dict__.update(grconvnet16.__dict__)
    net.__dict__["payload"] = _CallsSystem(marker)
    path = tmp_path / "epoch_1"
    _save(net, path)
    with pytest.raises(RefusedPickle, match="system"):
        read_pickled_model(path)
    assert not marker.exists()


def test_non_model_pickle_is_refused_by_class_name(tmp_path):
    path = tmp_path / "m.pt"
    torch.save(torch.nn.Sequential(torch.nn.Linear(2, 2)), path)
    with pytest.raises(RefusedPickle, match=r"torch\.nn\.modules\.linear\.Linear"):
        read_pickled_model(path)


def test_hand_made_pickle_with_a_bad_tensor_is_refused(tmp_path):
    """Opcodes aimed at the stand-ins (a tensor without storage) are refused cleanly."""
    from egagrasp.models import pickle_import

    class Rebuild:
        def __reduce__(self):
            return (pickle_import._rebuild_tensor, ("not a storage", 0, (2,), (1,)))

    data = pickle.dumps(Rebuild(), protocol=2)
    data = data.replace(b"egagrasp.models.pickle_import", b"torch._utils")
    data = data.replace(b"_rebuild_tensor\n", b"_rebuild_tensor_v2\n")
    with pytest.raises(RefusedPickle):
        pickle_import._unpickle(data, legacy=False)


def test_extension_opcodes_are_refused():
    """EXT1/2/4 resolve objects from copyreg's cache without find_class: refused unread."""
    from egagrasp.models import pickle_import

    with pytest.raises(RefusedPickle, match="EXT1"):
        pickle_import._unpickle(b"\x80\x02\x82\x01.", legacy=False)


def test_legacy_storage_larger_than_the_file_is_not_allocated(tmp_path):
    path = tmp_path / "legacy.pt"
    net = build("ggcnn2", in_channels=1)
    _save(net, path, legacy=True)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 4000])  # cut inside the last storage
    with pytest.raises(CheckpointError, match="is truncated"):
        read_pickled_model(path)
