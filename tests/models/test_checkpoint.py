"""Checkpoint round trip, weights_only loading, atomic writes and clear errors."""

from __future__ import annotations

import os

import pytest
import torch

from egagrasp import models
from egagrasp.errors import CheckpointError
from egagrasp.models.checkpoint import read
from egagrasp.models.hub import load_state_dict
from egagrasp.preprocessing import Preprocessing


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_round_trip_rebuilds_model_options_and_preprocessing(tmp_path):
    net = models.build("grconvnet", in_channels=4, channels=16)
    prep = Preprocessing(input_size=160, crop="gt", width_scale=80.0)
    path = models.save(net, tmp_path / "g.pt", preprocessing=prep, meta={"epoch": 3})
    # the file is plain data: weights_only loading must accept it
    raw = torch.load(path, weights_only=True)
    assert raw["model"] == {"name": "grconvnet", "in_channels": 4, "options": {"channels": 16}}
    back = models.load(path)
    assert type(back) is type(net)
    assert _same_weights(net, back)
    assert back.preprocessing == prep
    assert back.meta == {"epoch": 3}
    x = torch.randn(1, 4, 64, 64)
    net.eval()
    torch.testing.assert_close(tuple(net(x)), tuple(back(x)))


def test_save_leaves_no_temp_files_and_replaces_atomically(tmp_path):
    net = models.build("ggcnn2", in_channels=1)
    target = tmp_path / "c.pt"
    target.write_bytes(b"old")
    models.save(net, target)
    assert os.listdir(tmp_path) == ["c.pt"]
    assert read(target)["model"]["name"] == "ggcnn2"


def test_unbuilt_model_cannot_be_saved(tmp_path):
    with pytest.raises(CheckpointError, match="model_config"):
        models.save(torch.nn.Conv2d(1, 1, 1), tmp_path / "x.pt")


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        models.load(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        models.load(junk)
    plain = tmp_path / "plain.pt"
    torch.save(models.build("ggcnn2", in_channels=1).state_dict(), plain)
    with pytest.raises(CheckpointError, match="not an egagrasp checkpoint"):
        models.load(plain)


def test_published_state_dict_loads_with_reference_preprocessing(tmp_path):
    ref = models.build("grconvnet", in_channels=4)
    path = tmp_path / "published.pt"
    torch.save(ref.state_dict(), path)
    net = load_state_dict(path, "grconvnet")
    assert _same_weights(ref, net)
    # GR-ConvNet trained widths normalised by output_size / 2, depth first, gt crop
    assert net.preprocessing.width_scale == 112.0
    assert net.preprocessing.channels == "drgb"
    gg = models.build("ggcnn", in_channels=1)
    torch.save(gg.state_dict(), tmp_path / "gg.pt")
    net = load_state_dict(tmp_path / "gg.pt", "ggcnn")
    assert net.preprocessing.width_scale == 150.0 and net.preprocessing.channels == "d"
    with pytest.raises(CheckpointError, match="not a ggcnn2 state dict"):
        load_state_dict(path, "ggcnn2")
