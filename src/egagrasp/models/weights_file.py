"""Reading any weights file without running it: what kind of file it is, and one clear line
for anything that is not a weights file.

:func:`read_weights_file` accepts three kinds of file and names the file and the fix for
anything else (empty, truncated, random bytes, text, ONNX, a pickle of anything but the known
whole models):

* an egagrasp checkpoint (:mod:`egagrasp.models.checkpoint`: the format);
* a plain published state dict (GR-ConvNet, GG-CNN, GG-CNN2 …), read with ``weights_only``;
  :mod:`egagrasp.models.state_dicts` makes a model of it;
* a pickled whole model of a known class (GR-ConvNet's ``GenerativeResnet``), read by the
  restricted unpickler of :mod:`egagrasp.models.pickle_import`, which runs nothing in it.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import Any

import torch

from egagrasp.errors import CheckpointError

#: the fix for a damaged file
AGAIN = "download or copy it again"


def few(names: Any, n: int = 3) -> str:
    """At most ``n`` names, then how many more: error messages never dump a key list."""
    names = list(names)
    shown = ", ".join(str(x) for x in names[:n])
    return shown + (f" and {len(names) - n} more" if len(names) > n else "")


def _as_text(head: bytes) -> str | None:
    """``head`` decoded when it reads as text (UTF-8, printable), else None."""
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 3:  # not just a character cut at the end of the sample
            return None
        text = head[: exc.start].decode("utf-8")
    if not text:
        return None
    printable = sum(c.isprintable() or c in "\r\n\t" for c in text)
    return text if printable >= 0.95 * len(text) else None


def _sniff(path: Path) -> str:
    """``"zip"`` or ``"pickle"``; CheckpointError (naming the file and the fix) otherwise."""
    size = path.stat().st_size
    if size == 0:
        raise CheckpointError(f"{path}: file is empty (0 bytes): a partial download or an "
                              f"interrupted copy; {AGAIN}")
    with open(path, "rb") as f:
        head = f.read(512)
    if head.startswith(b"PK\x03\x04"):
        if not zipfile.is_zipfile(path):
            raise CheckpointError(
                f"{path} is truncated or damaged: a zip archive ({size:,} bytes) without its "
                f"end (the central directory): a partial download or an interrupted copy; "
                f"{AGAIN}")
        return "zip"
    if len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5:
        return "pickle"
    text = _as_text(head)
    if text is not None:
        stripped = text.strip()
        if stripped.startswith("version https://git-lfs"):
            hint = "a Git LFS pointer, not the file itself: run git lfs pull, or download it"
        elif stripped.lower().startswith(("<!doctype html", "<html")):
            hint = ("an HTML page: the download saved a web page instead of the file; "
                    "download it with the file's direct link")
        else:
            first = stripped.splitlines()[0][:40] if stripped else ""
            hint = f"it starts with {first!r}; give the .pt/.pth weights file"
        raise CheckpointError(f"{path} is a text file, not a PyTorch checkpoint ({hint})")
    if head[:1] == b"\x08" and (b"pytorch" in head[:64] or b"onnx" in head[:64].lower()):
        raise CheckpointError(f"{path} looks like an ONNX model, not a PyTorch file: name it "
                              "*.onnx so --weights runs it with ONNX Runtime")
    raise CheckpointError(
        f"{path} is not a PyTorch file: neither a zip archive nor a pickle (it starts with "
        f"bytes {head[:8].hex(' ')}); it is damaged or another kind of file; {AGAIN}")


def torch_reason(exc: BaseException) -> str:
    """The first line of torch's message, without its advice to unpickle unsafely."""
    text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    if "weights_only" in text or "weights only" in text.lower():
        text = type(exc).__name__
    return text[:160]


def _damaged(path: Path, kind: str, exc: BaseException) -> CheckpointError:
    reason = torch_reason(exc)
    if (isinstance(exc, EOFError) or "truncated" in reason or "EOF" in reason
            or "Ran out of input" in reason):
        return CheckpointError(f"{path} is truncated: its data ends early ({reason}): a partial "
                               f"download or an interrupted copy; {AGAIN}")
    what = "a zip archive" if kind == "zip" else "a pickle"
    return CheckpointError(f"{path} is damaged: {what} that torch cannot read ({reason}); "
                           f"{AGAIN}")


def _known_classes() -> str:
    from .pickle_import import KNOWN_MODELS

    return ", ".join(KNOWN_MODELS)


def read_weights_file(path: str | os.PathLike) -> Any:
    """The content of a weights file: a dict (an egagrasp checkpoint or a plain state dict,
    read with ``weights_only``) or a :class:`~egagrasp.models.pickle_import.PickledModel`.

    Nothing in the file is executed.  Every failure is a CheckpointError that names the file
    and what to do: empty, truncated, random bytes, a text file, a pickle of anything but the
    known whole-model classes (refused, never unpickled).
    """
    from .pickle_import import RefusedPickle, read_pickled_model

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"weights file not found: {path}")
    kind = _sniff(path)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - each case becomes one clear message below
        refused = "weights only load failed" in str(exc).lower()
        if not refused:
            raise _damaged(path, kind, exc) from None
    # weights_only refused a global: a pickled whole model, or something worse
    try:
        return read_pickled_model(path)
    except RefusedPickle as exc:
        cause = exc.__cause__
        if isinstance(cause, EOFError) or "truncated" in str(exc):
            raise CheckpointError(f"{path} is truncated: its pickle ends early: a partial "
                                  f"download or an interrupted copy; {AGAIN}") from None
        near = ""
        if exc.name and exc.name.startswith(("inference.models.", "models.ggcnn")):
            near = (" (a whole-model pickle of the GR-ConvNet/GG-CNN code, but of a class that "
                    "egagrasp convert does not know)")
        raise CheckpointError(
            f"{path} is not a plain state dict and is refused: {exc}{near}; egagrasp reads only "
            f"tensors and the pickled whole models {_known_classes()} with their torch.nn "
            "layers, and nothing in the file was imported or run. Give a plain state dict "
            "(torch.save(model.state_dict(), PATH)) or an egagrasp checkpoint") from None


def is_state_dict(obj: Any) -> bool:
    """A non-empty dict of name → tensor."""
    return (isinstance(obj, dict) and bool(obj) and all(isinstance(k, str) for k in obj)
            and all(isinstance(v, torch.Tensor) for v in obj.values()))


def what(obj: Any) -> str:
    if isinstance(obj, dict):
        return f"a dict with keys {few(obj)}"
    return f"a {type(obj).__name__}"
