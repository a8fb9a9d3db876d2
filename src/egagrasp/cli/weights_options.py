"""The weights options every command that runs a network shares, and how they are opened.

    --weights W          packaged name (default), egagrasp checkpoint, .onnx, published state
                         dict, or a pickled whole model of the GR-ConvNet/GG-CNN authors
    --model NAME         architecture of a plain state dict (grconvnet, ggcnn, ggcnn2, ...)
    --model-option K=V   constructor option of that architecture (repeatable), for what the
                         tensors do not already tell: e.g. upsample=transpose, dropout=false
    --backend B          torch | onnxruntime | auto (commands that offer a runtime; auto
                         times both once at start and keeps the faster)

``add_weights_arguments(parser)`` adds them; ``open_weights(args)`` opens the model through
:func:`egagrasp.models.open_model`, which infers the input channels, GR-ConvNet width and
GG-CNN2 layout from a plain state dict and says so in one line on stderr.
"""

from __future__ import annotations

import argparse
from typing import Any


def parse_key_value(text: str, expected: str = "key=value") -> tuple[str, Any]:
    """``key=value`` → (key with ``-`` as ``_``, the value read as YAML: 16 → int, true →
    bool, [1, 2] → list, text YAML cannot read stays text); the options of every command
    that takes ``KEY=VALUE`` (``--model-option``, ``--dataset-option``, ``--set``)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    import yaml

    try:
        parsed = yaml.safe_load(value) if value != "" else ""
    except yaml.YAMLError:
        parsed = value
    return key.strip().replace("-", "_"), parsed


def parse_model_option(text: str) -> tuple[str, Any]:
    """``key=value``, the value read as YAML (16 → int, true → bool, [1, 2] → list)."""
    return parse_key_value(text, "KEY=VALUE (e.g. channels=16)")


def add_weights_arguments(p: Any, backend: bool = True) -> None:
    """``--weights`` (default: the packaged EGA-Net), ``--model``, ``--model-option`` and,
    with ``backend``, ``--backend``; ``p`` is a parser or an argument group."""
    from egagrasp.models.hub import BACKENDS, DEFAULT_WEIGHTS, PACKAGED

    p.add_argument("--weights", default=DEFAULT_WEIGHTS,
                   help=f"packaged weights ({', '.join(PACKAGED)}), an egagrasp checkpoint "
                   "(.pt), an exported .onnx, a published state dict (with --model), or a "
                   "pickled GR-ConvNet/GG-CNN whole model (read without running it) "
                   f"(default {DEFAULT_WEIGHTS})")
    p.add_argument("--model", default=None,
                   help="architecture of a plain published state dict (grconvnet, ggcnn, "
                   "ggcnn2, ...); its width and input channels are read from the weights")
    p.add_argument("--model-option", action="append", type=parse_model_option, default=[],
                   metavar="KEY=VALUE",
                   help="constructor option of --model where the weights do not tell, e.g. "
                   "in_channels=1, upsample=transpose (GG-CNN2), dropout=false (repeatable)")
    if backend:
        p.add_argument("--backend", choices=BACKENDS, default="torch",
                       help="inference runtime (default torch; onnxruntime exports a "
                       "checkpoint once into ~/.cache/egagrasp or $EGAGRASP_CACHE; auto "
                       "times both once at start on a typical input and keeps the faster)")


def chosen_backend(requested: str, predictor: Any) -> str:
    """What ``--backend`` ran: as asked, or for ``auto`` the runtime it chose
    (``auto: onnxruntime``)."""
    if requested != "auto":
        return requested
    from egagrasp.cli.predict_cmd import backend_name

    return f"auto: {backend_name(predictor)}"


def model_options(args: argparse.Namespace) -> dict[str, Any]:
    """The ``--model-option`` pairs as a dict (later ones win)."""
    return dict(getattr(args, "model_option", None) or [])


def open_weights(args: argparse.Namespace, backend: str | None = None):
    """``egagrasp.models.open_model`` of ``--weights/--model/--model-option/--backend``."""
    from egagrasp.models import open_model

    return open_model(args.weights, model=args.model,
                      backend=backend or getattr(args, "backend", None) or "torch",
                      **model_options(args))
