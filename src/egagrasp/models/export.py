"""ONNX export and an ONNX Runtime backend that behaves like a grasp network.

``export_onnx`` writes the eval-mode model as it is (ONNX Runtime folds BatchNorm and fuses
activations itself at session start; the oneDNN post-ops of :func:`optimize_for_inference`
have no ONNX form) with a dynamic batch axis; the checkpoint's config and preprocessing travel in the ONNX metadata, so
:class:`OnnxGraspModel` rebuilds the same input pipeline from the ``.onnx`` file alone.
Opset: 17 (ONNX Runtime ≥ 1.14 runs it; every op the models use exists there).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import torch
from torch import nn

from egagrasp.errors import CheckpointError, require
from egagrasp.preprocessing import Preprocessing

from .base import GraspMaps

OPSET = 17
OUTPUTS = ("quality", "cos", "sin", "width")


def export_onnx(model: nn.Module, path: str | os.PathLike, input_size: int | None = None,
                opset: int = OPSET) -> Path:
    """Export ``model`` (an egagrasp model with ``model_config``) to ONNX, atomically."""
    import copy

    prep: Preprocessing = getattr(model, "preprocessing", None) or Preprocessing()
    size = input_size or prep.input_size
    in_ch = model.model_config["in_channels"]
    net = copy.deepcopy(model).eval().to("cpu", memory_format=torch.contiguous_format)
    x = torch.zeros(1, in_ch, size, size)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    # camera-aware (top-down) models run on whole views of any size: height/width dynamic too
    axes = {0: "batch", 2: "height", 3: "width"} if prep.view == "topdown" else {0: "batch"}
    with torch.inference_mode(False), torch.no_grad():
        torch.onnx.export(
            net, (x,), str(tmp), input_names=["x"], output_names=list(OUTPUTS),
            dynamic_axes={"x": axes, **{o: axes for o in OUTPUTS}},
            opset_version=opset, dynamo=False,
        )
    onnx = require("onnx", "onnx")
    proto = onnx.load(str(tmp))
    meta = {"egagrasp_model": json.dumps(model.model_config),
            "egagrasp_preprocessing": json.dumps(prep.to_dict())}
    for k, v in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(proto, str(tmp))
    os.replace(tmp, path)
    return path


class OnnxGraspModel:
    """An ONNX Runtime session with the model interface the predictors use.

    ``model(x)`` takes a B×C×H×W tensor or array and returns :class:`GraspMaps` of tensors;
    ``.preprocessing`` and ``.model_config`` come from the file's metadata.
    """

    #: the runtime, as commands report it (``--backend`` choices)
    name = "onnxruntime"

    def __init__(self, path: str | os.PathLike, threads: int | None = None,
                 spinning: bool = False):
        ort = require("onnxruntime", "onnx")
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"ONNX model not found: {path}")
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = threads
        if not spinning:
            # idle worker threads sleep instead of spinning after each run: a spinning pool
            # takes the cores from the view of the next frame and, on a busy machine, from
            # its own run (issue 26: ggcnn2-dr's 1280×720 predict 97–118 ms spinning, 59–65
            # without, the same network alone ~28 ms either way on an idle machine)
            opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.session = ort.InferenceSession(str(path), opts,
                                                providers=["CPUExecutionProvider"])
        except Exception as exc:
            raise CheckpointError(f"cannot load ONNX model {path}: {exc}") from exc
        meta = self.session.get_modelmeta().custom_metadata_map
        if "egagrasp_model" not in meta:
            raise CheckpointError(f"{path} was not exported by egagrasp (no metadata)")
        self.model_config = json.loads(meta["egagrasp_model"])
        self.preprocessing = Preprocessing.from_dict(json.loads(meta["egagrasp_preprocessing"]))
        self.in_channels = int(self.model_config["in_channels"])
        self.path = path

    def eval(self) -> OnnxGraspModel:
        return self

    def __call__(self, x: torch.Tensor | np.ndarray) -> GraspMaps:
        arr = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
        if arr.ndim != 4 or arr.shape[1] != self.in_channels:
            raise ValueError(f"{self.path.name} expects B×{self.in_channels}×H×W input, "
                             f"got {arr.shape}")
        outs = self.session.run(None, {"x": np.ascontiguousarray(arr, dtype=np.float32)})
        return GraspMaps(*(torch.from_numpy(o) for o in outs))
