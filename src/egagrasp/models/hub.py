"""Where weights come from: packaged checkpoints by name, files, published state dicts, ONNX.

``open_model(spec)`` is what every command's ``--weights`` goes through:

* a packaged name (``eganet-s-sim``; see :data:`PACKAGED`) → the checkpoint shipped in
  ``egagrasp/weights/``;
* an egagrasp checkpoint file (``.pt``) → :func:`egagrasp.models.load`;
* a plain published state dict + ``model=NAME`` → the reference architecture with its
  authors' preprocessing (:func:`egagrasp.models.checkpoint.load_state_dict`);
* an ``.onnx`` file, or any of the above with ``backend="onnxruntime"`` → an
  :class:`~egagrasp.models.export.OnnxGraspModel` (a checkpoint is exported once into the
  cache folder).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any

from egagrasp.errors import CheckpointError

#: packaged checkpoints: name → file in egagrasp/weights/
PACKAGED: dict[str, str] = {"eganet-s-sim": "eganet_s_sim.pt"}
#: the default of every command's --weights
DEFAULT_WEIGHTS = "eganet-s-sim"
BACKENDS = ("torch", "onnxruntime")


def weights_dir() -> Path:
    return Path(__file__).resolve().parent.parent / "weights"


def resolve(spec: str | os.PathLike) -> Path:
    """A packaged name or a path → an existing file path (CheckpointError otherwise)."""
    s = str(spec)
    if s in PACKAGED:
        path = weights_dir() / PACKAGED[s]
        if not path.is_file():
            raise CheckpointError(
                f"packaged weights {s!r} are not in this installation (expected {path}); "
                "pass --weights FILE")
        return path
    path = Path(s).expanduser()
    if not path.is_file():
        known = ", ".join(PACKAGED)
        raise CheckpointError(f"weights not found: {s} (not a file, nor a packaged name: {known})")
    return path


def _onnx_cache(path: Path) -> Path:
    base = Path(os.environ.get("EGAGRASP_CACHE", Path.home() / ".cache" / "egagrasp"))
    st = path.stat()
    key = hashlib.sha1(f"{path.resolve()}:{st.st_size}:{st.st_mtime_ns}".encode()).hexdigest()
    return base / "onnx" / f"{path.stem}-{key[:12]}.onnx"


def open_model(spec: str | os.PathLike = DEFAULT_WEIGHTS, model: str | None = None,
               backend: str = "torch", **options: Any):
    """Load ``spec`` for inference with ``backend`` (``torch`` or ``onnxruntime``)."""
    from .checkpoint import load, load_state_dict, read

    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    path = resolve(spec)
    if path.suffix == ".onnx":
        from .export import OnnxGraspModel

        return OnnxGraspModel(path)
    try:
        read(path)
        net = load(path)
    except CheckpointError as exc:
        if "not an egagrasp checkpoint" not in str(exc):
            raise
        if not model:
            raise CheckpointError(
                f"{path} is a plain state dict: say which architecture it is with --model "
                "(grconvnet, ggcnn, ggcnn2)") from exc
        net = load_state_dict(path, model, **options)
    if backend == "torch":
        return net
    from .export import OnnxGraspModel, export_onnx

    onnx_path = _onnx_cache(path)
    if not onnx_path.is_file():
        export_onnx(net, onnx_path)
    return OnnxGraspModel(onnx_path)
