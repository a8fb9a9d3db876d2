"""INT8 grasp networks: static quantisation with ONNX Runtime, calibrated on camera frames.

:func:`quantize_model` exports a model to ONNX (:func:`egagrasp.models.export.export_onnx`), records the
network inputs of real inference on calibration frames (:func:`calibration_inputs`: each
frame through the :class:`~egagrasp.engine.predict.Predictor`'s own input path, whole views
for camera-aware models), and hands both to ``onnxruntime.quantization.quantize_static``:

* QDQ format (QuantizeLinear/DequantizeLinear around every quantised op; ONNX Runtime's CPU
  provider fuses them into integer kernels), weights signed INT8 per output channel,
  activations unsigned INT8 per tensor;
* activation ranges: min–max over the calibration inputs (the default; ``percentile`` and
  ``entropy`` are ONNX Runtime's other choices);
* the checkpoint's config and preprocessing travel in the file's metadata as in every
  exported model, plus ``egagrasp_precision = int8`` and the calibration's description, so
  :class:`egagrasp.models.export.OnnxGraspModel` runs the result like any ``.onnx`` file
  (``--backend onnxruntime``) and commands can say which precision ran.

Calibrate on simulated frames (``egagrasp sim generate`` folders) or frames of your own
camera — never on the frames you will measure the quantised model on.  The accuracy cost
is measured in docs/benchmarks.md ("INT8").
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from egagrasp.errors import require

__all__ = ["METHODS", "calibration_inputs", "precision_of", "quantize_model", "quantize_onnx"]

#: activation-range methods (``onnxruntime.quantization.CalibrationMethod`` names)
METHODS = {"minmax": "MinMax", "percentile": "Percentile", "entropy": "Entropy"}


class _Recorder:
    """A stand-in network that records the inputs it is called with (and runs ``net``)."""

    def __init__(self, net: Any, keep: list[np.ndarray]) -> None:
        self.net, self.keep = net, keep
        self.model_config = net.model_config
        self.preprocessing = net.preprocessing
        self.in_channels = int(net.model_config["in_channels"])

    def eval(self) -> _Recorder:
        return self

    def __call__(self, x):
        import torch

        t = torch.as_tensor(x)
        self.keep.append(t.detach().cpu().numpy().astype(np.float32, copy=True))
        return self.net(t)


def calibration_inputs(model: Any, root: str | os.PathLike, frames: int = 32,
                       dataset: str = "folder",
                       progress: Callable[[int, int], None] | None = None
                       ) -> list[np.ndarray]:
    """The network inputs (1×C×H×W float32 each) of ``model`` on up to ``frames`` frames of
    the dataset ``dataset`` at ``root`` (default an egagrasp frame folder, e.g. from
    ``sim generate``), spread evenly over it; each frame goes through the Predictor exactly
    as at run time (whole views for camera-aware models)."""
    import torch

    from egagrasp.data import open_dataset
    from egagrasp.engine.predict import Predictor

    if frames < 1:
        raise ValueError(f"calibration frames must be at least 1, got {frames}")
    ds = open_dataset(dataset, root, prep=model.preprocessing, augment=False, cache=False)
    if len(ds) == 0:
        raise ValueError(f"--calibrate {root}: no frames there")
    step = max(len(ds) / frames, 1.0)
    picked = [int(i * step) for i in range(min(frames, len(ds)))]
    keep: list[np.ndarray] = []
    predictor = Predictor(_Recorder(model, keep), device="cpu")
    topdown = getattr(model.preprocessing, "view", None) == "topdown"
    with torch.inference_mode():
        for n, i in enumerate(picked):
            raw = ds.load_raw(i, ("rgb", "depth"))
            extra = {"camera": ds.camera(i),
                     "depth_is_range": bool(getattr(ds, "depth_is_range", False))} \
                if topdown else {}
            predictor.predict(raw.rgb, raw.depth, top_k=1, **extra)
            if progress:
                progress(n + 1, len(picked))
    return keep


class _Reader:
    """``onnxruntime.quantization.CalibrationDataReader`` over recorded inputs."""

    def __init__(self, inputs: Sequence[np.ndarray]) -> None:
        self._it = iter(inputs)

    def get_next(self) -> dict[str, np.ndarray] | None:
        x = next(self._it, None)
        return None if x is None else {"x": x}


def quantize_onnx(src: str | os.PathLike, out: str | os.PathLike,
                  inputs: Iterable[np.ndarray], method: str = "minmax",
                  note: str = "") -> Path:
    """Static INT8 quantisation of the egagrasp ONNX file ``src`` into ``out`` (atomic),
    activation ranges from ``inputs`` (module doc)."""
    require("onnxruntime", "onnx")  # the install hint when it is missing
    onnx = require("onnx", "onnx")
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if method not in METHODS:
        raise ValueError(f"unknown calibration method {method!r}; choose one of "
                         f"{', '.join(METHODS)}")
    inputs = list(inputs)
    if not inputs:
        raise ValueError("quantisation needs at least one calibration input")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)

    class Reader(_Reader, CalibrationDataReader):
        pass

    with tempfile.TemporaryDirectory(prefix="egagrasp-int8-") as tmp:
        pre = Path(tmp) / "pre.onnx"
        # (symbolic shape inference cannot follow the dynamic view sizes through the
        # upsampling of the U-Nets: ONNX shape inference and the graph optimisation only)
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        q = Path(tmp) / "int8.onnx"
        quantize_static(str(pre), str(q), Reader(inputs), quant_format=QuantFormat.QDQ,
                        per_channel=True, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8,
                        calibrate_method=getattr(CalibrationMethod, METHODS[method]))
        proto = onnx.load(str(q))
        meta = {p.key: p.value for p in onnx.load(str(src)).metadata_props}
        meta.update(egagrasp_precision="int8",
                    egagrasp_calibration=f"{len(inputs)} inputs, {method}; {note}".strip())
        del proto.metadata_props[:]
        for k, v in meta.items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = k, v
        tmp_out = out.with_name(f".{out.name}.tmp")
        onnx.save(proto, str(tmp_out))
        os.replace(tmp_out, out)
    return out


def quantize_model(model: Any, out: str | os.PathLike, calibrate: str | os.PathLike,
                   frames: int = 32, method: str = "minmax", dataset: str = "folder",
                   progress: Callable[[int, int], None] | None = None) -> Path:
    """``model`` → an INT8 ONNX file at ``out``, calibrated on ``frames`` frames of the folder
    ``calibrate`` (module doc)."""
    from egagrasp.models.export import export_onnx

    inputs = calibration_inputs(model, calibrate, frames, dataset=dataset, progress=progress)
    with tempfile.TemporaryDirectory(prefix="egagrasp-int8-") as tmp:
        fp32 = export_onnx(model, Path(tmp) / "fp32.onnx")
        return quantize_onnx(fp32, out, inputs, method,
                             note=f"frames of {os.fspath(calibrate)}")


def precision_of(path: str | os.PathLike) -> str:
    """``int8`` for a file :func:`quantize_onnx` wrote, else ``fp32``."""
    onnx = require("onnx", "onnx")
    meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False)
            .metadata_props}
    return meta.get("egagrasp_precision", "fp32")
