"""``egagrasp convert`` and the published checkpoints in every command's ``--weights``:
the GR-ConvNet authors' pickled whole model, a state dict whose width and channels are inferred,
and a malicious pickle refused in one line without running."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest
import torch

from egagrasp import models
from egagrasp.cli.main import build_parser, iter_commands, main


def test_every_command_with_weights_has_the_same_weights_options():
    with_weights = {}
    for name, p in iter_commands(build_parser()):
        opts = {a.dest: a for a in p._actions}
        if "weights" in opts and "model" in opts:
            with_weights[name] = opts
    expected = {"predict", "visualize", "serve", "run", "demo", "sim benchmark", "export",
                "evaluate"}
    assert expected <= set(with_weights)
    for name, opts in with_weights.items():
        assert "model_option" in opts, name
        assert opts["model_option"].option_strings == ["--model-option"], name
        assert "channels" not in opts, name  # the width comes from the weights now
    ns = build_parser().parse_args(["export", "--out", "x.onnx", "--model-option",
                                    "upsample=transpose", "--model-option", "dropout=false"])
    assert ns.model_option == [("upsample", "transpose"), ("dropout", False)]


def _authors():
    """tests/models/authors_grconvnet.py: the authors' code stand-in and the released files
    (loaded by path: tests/models is not on sys.path here)."""
    if "authors_grconvnet" not in sys.modules:
        path = Path(__file__).resolve().parents[1] / "models" / "authors_grconvnet.py"
        spec = importlib.util.spec_from_file_location("authors_grconvnet", path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules["authors_grconvnet"] = mod
        spec.loader.exec_module(mod)
    return sys.modules["authors_grconvnet"]


@pytest.fixture(scope="module")
def grconvnet8():
    torch.manual_seed(0)
    return models.build("grconvnet", in_channels=4, channels=8)


def _released(key: str):
    authors = _authors()
    spec = authors.RELEASED[key]
    return authors, spec, authors.build(spec)


@pytest.fixture(scope="module")
def released16():
    """The authors' GenerativeResnet of cornell-randsplit-rgbd-grconvnet3-drop1-ch16."""
    return _released("cornell-ch16")


def test_convert_authors_pickle(tmp_path, monkeypatch, capsys):
    """README: ``egagrasp convert epoch_19_iou_0.98 --out grconvnet.pt`` on a file written as
    trained-models/cornell-randsplit-rgbd-grconvnet3-drop1-ch32/epoch_19_iou_0.98 is (torch's
    legacy format, ResidualBlock in grconvnet3)."""
    authors, spec, model = _released("cornell-ch32")
    assert spec.name == "epoch_19_iou_0.98"
    monkeypatch.chdir(tmp_path)
    authors.save_released(model, "epoch_19_iou_0.98")
    assert b"cinference.models.grconvnet3\nResidualBlock\n" in (
        tmp_path / "epoch_19_iou_0.98").read_bytes()
    assert main(["convert", "epoch_19_iou_0.98", "--out", "grconvnet.pt"]) == 0
    text = capsys.readouterr().out
    assert "inference.models.grconvnet3.GenerativeResnet; nothing in it was run" in text
    assert "in_channels=4 (RGB-D), channels=32" in text
    back = models.load(tmp_path / "grconvnet.pt")
    ref = model.state_dict()
    assert list(back.state_dict()) == list(ref)
    assert all(torch.equal(back.state_dict()[k], v) for k, v in ref.items())
    assert "inference" not in sys.modules


def test_convert_needs_model_for_a_plain_state_dict(grconvnet8, tmp_path, capsys):
    src = tmp_path / "sd.pt"
    torch.save(grconvnet8.state_dict(), src)
    assert main(["convert", str(src), "--out", str(tmp_path / "o.pt")]) == 2
    err = capsys.readouterr().err
    assert "pass --model grconvnet" in err and str(src) in err
    assert main(["convert", str(src), "--model", "grconvnet", "--out",
                 str(tmp_path / "o.pt")]) == 0
    assert models.load(tmp_path / "o.pt").model_config["options"]["channels"] == 8


def _predict(tabletop_dir, weights, *extra):
    return main(["predict", "--rgb", str(tabletop_dir / "color.png"), "--depth",
                 str(tabletop_dir / "depth.png"), "--weights", str(weights), "--threshold", "0",
                 "--top-k", "1", "--json", *extra])


def test_predict_with_model_alone_infers_the_width(grconvnet8, tmp_path, tabletop_dir, capsys):
    """A narrow GR-ConvNet state dict: ``--model grconvnet`` alone, no size mismatch."""
    path = tmp_path / "grconvnet8.pt"
    torch.save(grconvnet8.state_dict(), path)
    assert _predict(tabletop_dir, path, "--model", "grconvnet") == 0
    err = capsys.readouterr().err
    assert (f"egagrasp: {path}: grconvnet state dict; inferred from its weights: "
            "in_channels=4 (RGB-D), channels=8") in err
    # an explicit option that contradicts the weights: one line saying what they say
    assert _predict(tabletop_dir, path, "--model", "grconvnet", "--model-option",
                    "channels=32") == 2
    err = capsys.readouterr().err
    assert "the file says in_channels=4 (RGB-D), channels=8" in err and "Traceback" not in err


def test_predict_opens_the_authors_pickle(released16, tmp_path, tabletop_dir, capsys):
    """``--weights trained-models/cornell-randsplit-rgbd-grconvnet3-drop1-ch16/
    epoch_30_iou_0.97`` directly, in the released files' format."""
    authors, spec, model = released16
    src = tmp_path / spec.name
    authors.save_released(model, src)
    assert _predict(tabletop_dir, src) == 0
    captured = capsys.readouterr()
    assert "pickled whole model inference.models.grconvnet3.GenerativeResnet" in captured.err
    assert "inference" not in sys.modules
    via_pickle = json.loads(captured.out)
    # the same grasps as from the checkpoint that convert writes
    assert main(["convert", str(src), "--out", str(tmp_path / "c.pt")]) == 0
    capsys.readouterr()
    assert _predict(tabletop_dir, tmp_path / "c.pt") == 0
    via_checkpoint = json.loads(capsys.readouterr().out)
    assert via_pickle["grasps"] and via_pickle["grasps"] == via_checkpoint["grasps"]


class _Payload:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("argv", [
    ["convert", "{path}", "--model", "grconvnet", "--out", "{tmp}/out.pt"],
    ["export", "--weights", "{path}", "--model", "grconvnet", "--out", "{tmp}/m.onnx"],
])
def test_malicious_pickle_is_refused_in_one_line(argv, tmp_path, capsys):
    marker = tmp_path / "marker"
    path = tmp_path / "epoch_01_iou_0.99"
    torch.save({"conv1.weight": torch.zeros(1), "x": _Payload(marker)}, path)
    rc = main([a.format(path=path, tmp=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert f"{path} is not a plain state dict and is refused: it references posix.system" in err
    assert "weights_only" not in err
    assert not marker.exists()
    assert not (tmp_path / "out.pt").exists()
