"""File writes and reads with guarantees: atomic writes (temp file in the target's folder +
rename), used wherever a crash must never leave a half-written file (checkpoints, cache
entries, labels, captured frames, generated datasets); bounded reads of the small label and
sidecar files (a ``_grasps.txt`` that is a symlink to ``/dev/zero`` must not fill memory);
a bound on how deeply a JSON text may nest (the parser recurses)."""

from __future__ import annotations

import json
import os
import re
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

from egagrasp.errors import DatasetError

#: the largest label or sidecar file read (grasp txt, camera.json, _labels.json, scene.json,
#: cell and calibration files): far above any real one (a 500-grasp label is ~20 kB)
MAX_SIDE_FILE_BYTES = 16 << 20
#: the deepest nesting of a JSON document read or received (real ones nest 2–4 levels)
MAX_JSON_DEPTH = 64

_umask_lock = threading.Lock()


def _size(n: int) -> str:
    return f"{n >> 20} MiB" if n % (1 << 20) == 0 else f"{n} bytes"


class FileTooLargeError(DatasetError):
    """A file above the bound of its reader; ``path`` names it, ``limit`` is the bound."""

    reason = "unreadable_file"  # what datasets count a skipped image as

    def __init__(self, path: str | os.PathLike, limit: int, what: str = "file") -> None:
        super().__init__(f"{what} {path} is too large: more than {_size(limit)} (the bound "
                         f"for {what}s); is it the right file, or a link to a device?")
        self.path, self.limit = Path(path), int(limit)


def read_bounded(path: str | os.PathLike, limit: int = MAX_SIDE_FILE_BYTES,
                 what: str = "file") -> bytes:
    """The bytes of ``path``, or :class:`FileTooLargeError` naming it when it holds more than
    ``limit`` bytes.  At most ``limit + 1`` bytes are read: ``st_size`` is not trusted
    (``/dev/zero`` reports 0, a growing file lies).  OSError as ``open`` raises it."""
    with open(path, "rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise FileTooLargeError(path, limit, what)
    return data


def read_text_bounded(path: str | os.PathLike, limit: int = MAX_SIDE_FILE_BYTES,
                      what: str = "file", errors: str = "strict") -> str:
    """:func:`read_bounded` decoded as UTF-8 (``errors`` as :meth:`bytes.decode`)."""
    return read_bounded(path, limit, what).decode("utf-8", errors)


def read_json(path: str | os.PathLike, limit: int = MAX_SIDE_FILE_BYTES,
              what: str = "file") -> Any:
    """The JSON value of a file read with :func:`read_text_bounded`; ValueError (or
    :class:`FileTooLargeError`, an OSError as ``open`` raises it) when it cannot be used,
    including a text that nests deeper than :data:`MAX_JSON_DEPTH` (checked before
    parsing, so no RecursionError)."""
    text = read_text_bounded(path, limit, what)
    why = json_depth_error(text)
    if why:
        raise ValueError(why)
    return json.loads(text)


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.S)
_JSON_BRACKET = re.compile(r"[\[\]{}]")


def json_depth_error(text: str | bytes, limit: int = MAX_JSON_DEPTH) -> str | None:
    """Why ``text`` nests too deeply to parse (``None``: it does not).  Python's parser
    recurses once per ``[``/``{`` and fails with a RecursionError near 1000 levels; this
    bound is stated and holds whatever the stack depth of the caller."""
    if isinstance(text, (bytes, bytearray)):
        text = bytes(text).decode("utf-8", "replace")
    if text.count("[") + text.count("{") <= limit:  # cannot nest deeper: the usual case
        return None
    depth = 0
    for m in _JSON_BRACKET.finditer(_JSON_STRING.sub("", text)):
        depth += 1 if m.group() in "[{" else -1
        if depth > limit:
            return (f"it nests deeper than {limit} levels of arrays/objects (at character "
                    f"{m.start()} of the text without its strings)")
    return None


def _umask() -> int:
    """The process umask (read from /proc where there is one: setting it to read it races
    with threads creating files)."""
    try:
        with open("/proc/self/status", "rb") as f:
            for line in f:
                if line.startswith(b"Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _umask_lock:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def new_file_mode(path: str | os.PathLike) -> int:
    """The permission bits a plain ``open(path, "w")`` would leave: an existing file's own
    mode, else ``0o666 & ~umask``."""
    try:
        st = os.stat(path)
        if os.path.isfile(path):
            return st.st_mode & 0o7777
    except OSError:
        pass
    return 0o666 & ~_umask()


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], object],
                 fsync: bool = False, keep_previous: str | os.PathLike | None = None) -> Path:
    """Call ``write(f)`` on a temp file next to ``path``, then rename it over ``path``.

    The file gets the mode a plain write would give it (:func:`new_file_mode`: the umask's
    ``0666 & ~umask`` for a new file, the old mode for a replaced one), not the 0600 of
    ``mkstemp``.  ``keep_previous``: once the new file is complete, the old ``path`` (if any)
    is renamed to this name first, so the previous version survives a later-damaged ``path``
    (training's ``last.prev.pt``).  Every moment, ``path`` or ``keep_previous`` is a complete
    file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = new_file_mode(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            write(f)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        if keep_previous is not None and path.exists():
            os.replace(path, keep_previous)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes, fsync: bool = False) -> Path:
    return atomic_write(path, lambda f: f.write(data), fsync=fsync)


def missing_or_empty(path: str | os.PathLike) -> tuple[str | None, int]:
    """("no such file" | "empty file (0 bytes)" | None, size in bytes): the first thing every
    "why can this file not be read" message says."""
    try:
        size = Path(path).stat().st_size
    except OSError:
        return "no such file", 0
    return ("empty file (0 bytes)" if size == 0 else None), size
