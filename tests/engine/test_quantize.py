"""INT8 static quantisation (issue 26): calibrated on the Predictor's own inputs, close to
float32 where the network allows it, labelled in the file, refused with clear errors."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

from egagrasp import models  # noqa: E402
from egagrasp.data import open_dataset  # noqa: E402
from egagrasp.engine.predict import Predictor  # noqa: E402
from egagrasp.engine.quantize import (  # noqa: E402
    calibration_inputs,
    precision_of,
    quantize_model,
    quantize_onnx,
)
from egagrasp.models.export import OnnxGraspModel, export_onnx  # noqa: E402


@pytest.fixture(scope="module")
def net():
    return models.load("ggcnn2-dr").eval()


def test_calibration_inputs_are_what_the_predictor_feeds_the_network(net, cornell_root):
    """One input per frame, each equal to the tensor the model receives when the Predictor
    runs that frame (recorded independently with a forward pre-hook on the network)."""
    got = calibration_inputs(net, cornell_root, frames=3, dataset="cornell")
    assert len(got) == 3
    ds = open_dataset("cornell", cornell_root, prep=net.preprocessing, augment=False,
                      cache=False)
    seen: list[np.ndarray] = []
    hook = net.register_forward_pre_hook(lambda m, a: seen.append(a[0].numpy().copy()))
    try:
        predictor = Predictor(net, device="cpu", optimize=False)  # the module itself runs
        with torch.inference_mode():
            for i in (0, 3, 6):  # frames spread evenly: 10 frames, 3 picked
                raw = ds.load_raw(i, ("rgb", "depth"))
                predictor.predict(raw.rgb, raw.depth, top_k=1, camera=ds.camera(i),
                                  depth_is_range=True)  # (as evaluate runs Cornell)
    finally:
        hook.remove()
    assert len(seen) == 3
    for a, b in zip(got, seen, strict=True):
        np.testing.assert_array_equal(a, b)
    for x in got:
        assert x.dtype == np.float32 and x.ndim == 4 and x.shape[:2] == (1, 1)


def test_int8_model_is_close_to_float32_and_says_it_is_int8(net, cornell_root, tmp_path,
                                                             capsys):
    out = quantize_model(net, tmp_path / "g.int8.onnx", cornell_root, frames=4,
                         dataset="cornell")
    assert precision_of(out) == "int8"
    fp32 = export_onnx(net, tmp_path / "g.onnx")
    assert precision_of(fp32) == "fp32"
    q, f = OnnxGraspModel(out), OnnxGraspModel(fp32)
    assert q.model_config == f.model_config and q.preprocessing == f.preprocessing
    # on a frame it was not calibrated on: the maps stay near float32's, the best grasp too
    x = calibration_inputs(net, cornell_root, frames=10, dataset="cornell")[9]
    a, b = f(x), q(x)
    assert float((a.quality - b.quality).abs().max()) < 0.3  # a few pixels (4 frames)
    assert float((a.quality - b.quality).abs().mean()) < 0.02  # 2 % of the quality scale
    ia = np.unravel_index(int(a.quality.argmax()), a.quality.shape)
    ib = np.unravel_index(int(b.quality.argmax()), b.quality.shape)
    assert np.hypot(ia[2] - ib[2], ia[3] - ib[3]) < 6
    # the weights really are 8-bit: the file is a fraction of the float one
    assert out.stat().st_size < 0.6 * fp32.stat().st_size
    # `egagrasp evaluate` runs the INT8 file, and says so
    import json

    from egagrasp.cli.main import main
    from egagrasp.engine.evaluate import evaluate

    assert main(["evaluate", "--weights", str(out), "--dataset", "cornell", "--root",
                 str(cornell_root), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    ds = open_dataset("cornell", cornell_root, prep=q.preprocessing, augment=False,
                      cache=False)
    assert printed["correct"] == evaluate(OnnxGraspModel(out), ds).correct
    assert "int8" in printed["note"]


def test_bad_quantisation_requests_are_refused(net, tmp_path, cornell_root):
    fp32 = export_onnx(net, tmp_path / "g.onnx")
    with pytest.raises(ValueError, match="at least one calibration input"):
        quantize_onnx(fp32, tmp_path / "x.onnx", [])
    with pytest.raises(ValueError, match="unknown calibration method"):
        quantize_onnx(fp32, tmp_path / "x.onnx", [np.zeros((1, 1, 32, 32), np.float32)],
                      method="magic")
    with pytest.raises(ValueError, match="at least 1"):
        calibration_inputs(net, cornell_root, frames=0, dataset="cornell")
    from egagrasp.cli import export_cmd

    parser = argparse.ArgumentParser(prog="egagrasp")
    export_cmd.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["export", "--precision", "int8", "--out",
                              str(tmp_path / "y.onnx")])
    with pytest.raises(ValueError, match="needs --calibrate"):
        args.func(args)
    args = parser.parse_args(["export", "--calibrate", str(cornell_root), "--out",
                              str(tmp_path / "y.onnx")])
    with pytest.raises(ValueError, match="goes with --precision int8"):
        args.func(args)
