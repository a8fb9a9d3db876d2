"""Where weights come from: packaged checkpoints by name, files, published state dicts, ONNX.

``open_model(spec)`` is what every command's ``--weights`` goes through:

* a packaged name (``eganet-s-sim``; see :data:`PACKAGED`) → the checkpoint shipped in
  ``egagrasp/weights/``;
* an egagrasp checkpoint file (``.pt``) → :func:`egagrasp.models.load`;
* a plain published state dict + ``model=NAME`` → the reference architecture with its
  authors' preprocessing (:func:`egagrasp.models.checkpoint.load_state_dict`); what the
  tensors tell (input channels, GR-ConvNet width, GG-CNN2 layout) is inferred and said in one
  line on stderr;
* a pickled whole model of GR-ConvNet's or GG-CNN's authors (``torch.save(model)``) → its
  weights, read by a restricted unpickler that runs nothing
  (:mod:`egagrasp.models.pickle_import`); ``egagrasp convert`` turns it into a checkpoint;
* an ``.onnx`` file, or any of the above with ``backend="onnxruntime"`` → an
  :class:`~egagrasp.models.export.OnnxGraspModel` (a checkpoint is exported once into the
  cache folder).
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from egagrasp.errors import CheckpointError

#: packaged checkpoints: name → file in egagrasp/weights/
PACKAGED: dict[str, str] = {"ggcnn2-dr": "ggcnn2_dr.pt", "eganet-s-dr": "eganet_s_dr.pt",
                            "eganet-s-sim": "eganet_s_sim.pt"}
#: the default of every command's --weights: the camera-aware GG-CNN2 trained on the
#: domain-randomised simulator, the candidate that transferred best (docs/model-card.md);
#: eganet-s-dr is the EGA-Net trained the same way, eganet-s-sim the first (crop) model
DEFAULT_WEIGHTS = "ggcnn2-dr"
BACKENDS = ("torch", "onnxruntime")
#: the views the packaged camera-aware models were trained on: the simulator's domain
#: randomisation drew camera tilts of 0–60° from straight down (docs/model-card.md).  A
#: frame tilted beyond that is outside what they have seen (measured at 75°: the default
#: grasps 99/150 in the cell, and fine-tuning from simulated labels there lowered it)
TRAINED_VIEWS: dict[str, dict[str, tuple[float, float]]] = {
    "ggcnn2-dr": {"tilt_deg": (0.0, 60.0)}, "eganet-s-dr": {"tilt_deg": (0.0, 60.0)}}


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


def _onnx_cache(path: Path, config: Any = None) -> Path:
    base = Path(os.environ.get("EGAGRASP_CACHE", Path.home() / ".cache" / "egagrasp"))
    st = path.stat()
    # the model config is part of the key: one plain state dict opened with other options
    # (e.g. another GG-CNN2 layout) is another network
    text = f"{path.resolve()}:{st.st_size}:{st.st_mtime_ns}" + (f":{config!r}" if config else "")
    key = hashlib.sha1(text.encode()).hexdigest()
    return base / "onnx" / f"{path.stem}-{key[:12]}.onnx"


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def trained_views(net: Any) -> dict[str, tuple[float, float]] | None:
    """The view ranges a model was trained on: its checkpoint's ``meta["trained_views"]``,
    else those of the packaged model it is (:data:`TRAINED_VIEWS`); None when unknown (a
    fine-tune, a published state dict, an export)."""
    meta = getattr(net, "meta", None) or {}
    views = meta.get("trained_views")
    if views is None:
        views = TRAINED_VIEWS.get(str(meta.get("packaged_name")))
    return None if views is None else {k: (float(v[0]), float(v[1])) for k, v in
                                       dict(views).items()}


def loaded_note(net: Any) -> str | None:
    """One line saying how a plain state dict or pickled model was read, or None for a
    self-describing checkpoint."""
    meta = getattr(net, "meta", None) or {}
    if not meta.get("published"):
        return None
    from .checkpoint import describe_options

    cfg = net.model_config
    inferred = meta.get("inferred") or {}
    said = (f"; inferred from its weights: {describe_options(inferred)}" if inferred
            else "")
    source = meta.get("source", "?")
    if meta.get("pickled_class"):
        return (f"egagrasp: {source}: pickled whole model {meta['pickled_class']}, read without "
                f"running it, as {cfg['name']}{said} (egagrasp convert {source} --out FILE.pt "
                "makes it a checkpoint)")
    return f"egagrasp: {source}: {cfg['name']} state dict{said}"


def open_model(spec: str | os.PathLike = DEFAULT_WEIGHTS, model: str | None = None,
               backend: str = "torch", log: Callable[[str], None] | None = _stderr,
               **options: Any):
    """Load ``spec`` for inference with ``backend`` (``torch`` or ``onnxruntime``).

    ``model`` names the architecture of a plain state dict; ``options`` are constructor
    options (``channels=16``, ``upsample="transpose"``, ``in_channels=1``) for one, where the
    tensors do not already tell.  ``log`` receives one line on how a plain state dict or a
    pickled model was read (default: stderr; None: silent).
    """
    from .checkpoint import open_weights

    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    path = resolve(spec)
    if path.suffix == ".onnx":
        from .export import OnnxGraspModel

        return OnnxGraspModel(path)
    net = open_weights(path, model=model, **options)
    note = loaded_note(net)
    if note and log is not None:
        log(note)
    if backend == "torch":
        return net
    from .export import OnnxGraspModel, export_onnx

    onnx_path = _onnx_cache(path, getattr(net, "model_config", None)
                            if note else None)
    if not onnx_path.is_file():
        export_onnx(net, onnx_path)
    return OnnxGraspModel(onnx_path)
