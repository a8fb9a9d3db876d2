"""Where weights come from: packaged checkpoints by name, files, published state dicts, ONNX.

``open_model(spec)`` is what every command's ``--weights`` goes through:

* a packaged name (``eganet-s-sim``; see :data:`PACKAGED`) → the checkpoint shipped in
  ``egagrasp/weights/``;
* an egagrasp checkpoint file (``.pt``; the format: :mod:`egagrasp.models.checkpoint`) →
  :func:`load`;
* a plain published state dict + ``model=NAME`` → the reference architecture with its
  authors' preprocessing (:func:`load_state_dict`, :mod:`egagrasp.models.state_dicts`); what
  the tensors tell (input channels, GR-ConvNet width, GG-CNN2 layout) is inferred and said in
  one line on stderr;
* a pickled whole model of GR-ConvNet's or GG-CNN's authors (``torch.save(model)``) → its
  weights, read by a restricted unpickler that runs nothing
  (:mod:`egagrasp.models.pickle_import`); :func:`convert` (``egagrasp convert``) turns it,
  or a plain state dict, into a checkpoint;
* an ``.onnx`` file, or any of the above with ``backend="onnxruntime"`` → an
  :class:`~egagrasp.models.export.OnnxGraspModel` (a checkpoint is exported once into the
  cache folder);
* ``backend="auto"``: both of the above, timed once on a typical input as the predictor runs
  them, and the faster kept (:func:`choose_backend`).

Importing this module loads no torch (the CLI's ``--weights`` defaults come from here): what
reads files is imported inside the functions.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from egagrasp.errors import CheckpointError

if TYPE_CHECKING:
    from torch import nn

#: packaged checkpoints: name → file in egagrasp/weights/
PACKAGED: dict[str, str] = {"ggcnn2-dr": "ggcnn2_dr.pt", "eganet-s-dr": "eganet_s_dr.pt",
                            "eganet-s-sim": "eganet_s_sim.pt"}
#: the default of every command's --weights: the camera-aware GG-CNN2 trained on the
#: domain-randomised simulator, the candidate that transferred best (docs/model-card.md);
#: eganet-s-dr is the EGA-Net trained the same way, eganet-s-sim the first (crop) model
DEFAULT_WEIGHTS = "ggcnn2-dr"
BACKENDS = ("torch", "onnxruntime", "auto")
#: ``backend="auto"`` times a camera-aware model on a view of this size (H, W: the 1280×720
#: RealSense frame's, padded); a crop model on its input size
AUTO_VIEW = (256, 416)
#: … this many interleaved runs of each backend after two warm-up runs (the median counts)
AUTO_REPEATS = 5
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
    from .state_dicts import describe_options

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


def load(spec: str | os.PathLike, map_location: Any = "cpu") -> nn.Module:
    """Rebuild a model from a checkpoint file or a packaged name (``"eganet-s-sim"``).

    The result is in eval mode and has ``.preprocessing`` and ``.meta``
    (:func:`egagrasp.models.checkpoint.load`).
    """
    from .checkpoint import load as load_checkpoint

    if str(spec) in PACKAGED:
        spec = resolve(spec)
    return load_checkpoint(spec, map_location)


def open_weights(path: str | os.PathLike, model: str | None = None,
                 in_channels: int | None = None, **options: Any) -> nn.Module:
    """Any weights file → a model in eval mode with ``.preprocessing`` and ``.meta``.

    An egagrasp checkpoint rebuilds itself (``model``/``options``, if given, must agree with
    it); a plain state dict needs ``model`` (the other options are inferred from its tensors
    where not given); a pickled whole model of a known class is read without running it.
    """
    from .checkpoint import from_checkpoint, is_checkpoint
    from .state_dicts import from_published
    from .weights_file import read_weights_file

    path = Path(path)
    content = read_weights_file(path)
    if is_checkpoint(content):
        return from_checkpoint(content, path, model, in_channels, **options)
    return from_published(content, path, model, in_channels,
                          "holds neither an egagrasp checkpoint nor a plain state dict",
                          **options)


def load_state_dict(path: str | os.PathLike, model: str, in_channels: int | None = None,
                    **options: Any) -> nn.Module:
    """Load a *published* plain state dict (GR-ConvNet, GG-CNN, GG-CNN2) into ``model``.

    Only state dicts (``weights_only``) and the known pickled whole models (restricted
    unpickler) are read.  Options not given are inferred from the tensors
    (:func:`~egagrasp.models.state_dicts.infer_options`); the model gets the preprocessing
    its authors trained with (REFERENCE.md §3) as ``.preprocessing``.
    """
    return open_weights(path, model, in_channels, **options)


def convert(src: str | os.PathLike, out: str | os.PathLike, model: str | None = None,
            in_channels: int | None = None, **options: Any) -> nn.Module:
    """Write the weights of a pickled whole model or a plain state dict at ``src`` as an
    egagrasp checkpoint ``out`` (self-describing: model, options, preprocessing); returns the
    model.  Nothing in ``src`` is executed."""
    from .checkpoint import is_checkpoint, save
    from .state_dicts import from_published
    from .weights_file import read_weights_file

    src, out = Path(src), Path(out)
    content = read_weights_file(src)
    if is_checkpoint(content):
        raise CheckpointError(f"{src} is already an egagrasp checkpoint: nothing to convert")
    if out.exists() and out.resolve() == src.resolve():
        raise CheckpointError(f"--out {out} is the file being converted; write to another file")
    net = from_published(content, src, model, in_channels, "holds no model weights", **options)
    meta = {"converted_from": src.name, "inferred": net.meta.get("inferred", {})}
    if "pickled_class" in net.meta:
        meta["pickled_class"] = net.meta["pickled_class"]
    save(net, out, preprocessing=net.preprocessing, meta=meta)
    net.meta = {**net.meta, **meta}
    return net


def open_model(spec: str | os.PathLike = DEFAULT_WEIGHTS, model: str | None = None,
               backend: str = "torch", log: Callable[[str], None] | None = _stderr,
               **options: Any):
    """Load ``spec`` for inference with ``backend`` (``torch``, ``onnxruntime`` or ``auto``:
    the faster of the two, timed once now, :func:`choose_backend`; torch where ONNX Runtime
    is not installed).

    ``model`` names the architecture of a plain state dict; ``options`` are constructor
    options (``channels=16``, ``upsample="transpose"``, ``in_channels=1``) for one, where the
    tensors do not already tell.  ``log`` receives one line on how a plain state dict or a
    pickled model was read (default: stderr; None: silent).
    """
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
    if backend == "auto":
        try:
            import onnx  # noqa: F401  (the export needs it)
            import onnxruntime  # noqa: F401
        except ImportError:  # the onnx extra is not installed: torch is the only choice
            net.backend_choice = {"backend": "torch", "why": "onnxruntime not installed"}
            return net
    from .export import OnnxGraspModel, export_onnx

    onnx_path = _onnx_cache(path, getattr(net, "model_config", None)
                            if note else None)
    if not onnx_path.is_file():
        export_onnx(net, onnx_path)
    if backend == "onnxruntime":
        return OnnxGraspModel(onnx_path)
    runtimes = {"onnxruntime": OnnxGraspModel(onnx_path)}
    if (os.cpu_count() or 1) > 1:  # one thread: on a busy machine it can beat all cores
        runtimes["onnxruntime, 1 thread"] = OnnxGraspModel(onnx_path, threads=1)
    return choose_backend(net, runtimes, log)


def time_backends(runs: dict[str, Callable[[Any], Any]], x: Any,
                  repeats: int = AUTO_REPEATS) -> dict[str, float]:
    """Median wall time (ms) of each ``runs[name](x)``: two warm-up runs each, then
    ``repeats`` rounds, the order reversed every other round (so a slower spell of the
    machine falls on all of them)."""
    import statistics
    import time

    for run in runs.values():
        run(x)
        run(x)
    times: dict[str, list[float]] = {name: [] for name in runs}
    names = list(runs)
    for i in range(max(1, int(repeats))):
        for name in names if i % 2 == 0 else names[::-1]:
            t0 = time.perf_counter()
            runs[name](x)
            times[name].append(1000 * (time.perf_counter() - t0))
    return {name: statistics.median(t) for name, t in times.items()}


def choose_backend(net: nn.Module, runtimes: dict[str, Any],
                   log: Callable[[str], None] | None = _stderr) -> Any:
    """``backend="auto"``: the fastest of the torch model ``net`` (run as the predictor runs
    it: :func:`~egagrasp.models.optimize_for_inference`, inference mode, torch's threads)
    and its ONNX Runtime sessions ``runtimes`` (name → session: all cores, one thread),
    timed once (:func:`time_backends`) on a zero input of the model's channels and
    :data:`AUTO_VIEW` (camera-aware models) or its input size (crop models).  The winner
    carries ``backend_choice`` (its name and every timing) and the choice is said in one
    line to ``log``.  All compute the same float32 network (the maps agree to ~1e-5), so the
    choice changes the time, not the grasps.  On an idle 2-core machine the runtimes are
    close; on a busy one torch's two threads wait on each other (measured: 124 ms against
    30–36 ms for ONNX Runtime on the 1280×720 frame's view) — the choice is the machine's
    state at start."""
    import numpy as np
    import torch

    from .optimize import optimize_for_inference

    prep = getattr(net, "preprocessing", None)
    channels = int(net.model_config["in_channels"])
    size = AUTO_VIEW if prep is not None and prep.view == "topdown" else \
        (int(getattr(prep, "input_size", 224)),) * 2
    x = np.zeros((1, channels, *size), np.float32)
    fast = optimize_for_inference(net)

    def run_torch(a: np.ndarray) -> Any:
        with torch.inference_mode():
            return [o.numpy() for o in fast(torch.from_numpy(a))]

    times = time_backends({"torch": run_torch, **runtimes}, x)
    pick = min(times, key=times.get)
    chosen = net if pick == "torch" else runtimes[pick]
    chosen.backend_choice = {"backend": "torch" if pick == "torch" else "onnxruntime",
                             "choice": pick, "input": list(x.shape),
                             "ms": {k: round(v, 2) for k, v in times.items()}}
    if log is not None:
        timed = ", ".join(f"{v:.1f} ms {k}" for k, v in times.items())
        log(f"backend auto: {pick} ({timed} on a {'×'.join(map(str, x.shape))} input, "
            "timed now)")
    return chosen
