"""The labelling tool's store: a frame folder's grasps and sidecars, read and written, and
every request body checked before anything is written.  No web imports (the app wraps it).

A frame is known by its index in :func:`egagrasp.data.frames.find_frames` order (names never
come from the client).  Saving a frame writes its whole grasp list atomically to
``<prefix>_grasps.txt`` (Jacquard lines; an empty list writes an empty file: "looked at,
nothing graspable") and then its sidecar ``<prefix>_labels.json``::

    {"user": "alice", "time": "2026-01-31T12:00:00+00:00", "tool": "egagrasp label",
     "suggestions_from": "ggcnn2-dr",
     "grasps": [{"origin": "suggestion", "from": {"x": …, "y": …, "angle": …,
                 "opening": …, "jaw": …}},              # one per line of _grasps.txt
                {"origin": "drawn"}, {"origin": "adjusted", "from": {…}}],
     "rejected": [{"x": …, "y": …, "angle": …, "opening": …, "jaw": …}]}

``from`` is the suggestion a grasp came from (``adjusted``: it was moved afterwards).  Keys
of the sidecar that other tools wrote are kept.  The grasp file is written first: when the
two disagree (a crash between the two renames), the grasp file wins and the origins read as
``unknown``.
"""

from __future__ import annotations

import errno
import json
import math
import os
import tempfile
import threading
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from egagrasp.data import checks, io
from egagrasp.data.frames import (
    DEFAULT_DEPTH_SCALE,
    DEPTH_SUFFIXES,
    RGB_SUFFIX,
    FrameFiles,
    find_frames,
    read_camera_json,
)
from egagrasp.errors import DatasetError, EgaGraspError
from egagrasp.fileio import MAX_JSON_DEPTH, json_depth_error, read_bounded
from egagrasp.grasp import geometry

__all__ = ["GRASP_KEYS", "LIMITS", "LabelStore", "StoreError", "check_writable",
           "grasp_dicts", "parse_put_body"]

GRASP_KEYS = ("x", "y", "angle", "opening", "jaw")
ORIGINS = ("suggestion", "drawn", "adjusted")
#: request limits: body bytes (413 above), grasps and rejected suggestions per frame (422)
LIMITS = {"max_body_bytes": 1 << 20, "max_grasps": 500, "max_rejected": 500}
#: a grasp centre may lie at most this share of the image side outside the image
CENTRE_MARGIN = 0.25
#: smallest opening and jaw (px): what the label file's two decimals keep apart from 0
MIN_SIZE = 1.0
OWN_SIDECAR_KEYS = ("user", "time", "tool", "suggestions_from", "grasps", "rejected")
#: the largest colour image served as it is (a 4K PNG is ~25 MB)
MAX_IMAGE_BYTES = 256 << 20
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: OSError numbers of a write → the HTTP status answered: no space (507), not allowed (403)
NO_SPACE = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}
NOT_ALLOWED = {errno.EACCES, errno.EPERM, errno.EROFS}


class StoreError(EgaGraspError, ValueError):
    """A bad request or a missing frame; ``status`` is the HTTP status to answer with.

    ``file`` (the file at fault, relative to the frame folder), ``field`` (the key or
    request field at fault) and ``reason`` (what a dataset counts a skipped frame as, see
    :mod:`egagrasp.data.checks`) are answered beside the message where they are known."""

    def __init__(self, message: str, status: int = 422, *, file: str | None = None,
                 field: str | None = None, reason: str | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.file, self.field, self.reason = file, field, reason

    def to_dict(self) -> dict[str, Any]:
        """``{"detail": message[, "file", "field", "reason"]}``: the JSON of the answer."""
        out: dict[str, Any] = {"detail": str(self)}
        for k in ("file", "field", "reason"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return out


def grasp_dicts(grasps: np.ndarray) -> list[dict[str, float]]:
    """Grasps (N, 5) → ``[{"x", "y", "angle", "opening", "jaw"}, …]`` (plain floats)."""
    return [dict(zip(GRASP_KEYS, map(float, row), strict=True)) for row in
            geometry.as_grasps(grasps)]


def _reject_constant(name: str) -> Any:
    raise StoreError(f"the body is not JSON: {name} is not a JSON number (RFC 8259)", 400)


def loads_body(raw: bytes) -> Any:
    """JSON of a request body; 400 for anything that is not strict JSON (NaN, Infinity) or
    nests deeper than :data:`egagrasp.fileio.MAX_JSON_DEPTH` levels (the parser recurses)."""
    if len(raw) > LIMITS["max_body_bytes"]:
        raise StoreError(f"request body of {len(raw)} bytes exceeds the limit of "
                         f"{LIMITS['max_body_bytes']} bytes", 413)
    why = json_depth_error(raw)
    if why:
        raise StoreError(f"the body is not JSON this tool reads: {why}", 400)
    try:
        return json.loads(raw, parse_constant=_reject_constant)
    except StoreError:
        raise
    except RecursionError:  # only with a stack already deep: the bound above comes first
        raise StoreError(f"the body is not JSON this tool reads: it nests deeper than "
                         f"{MAX_JSON_DEPTH} levels", 400) from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise StoreError(f"the body is not JSON: {exc}", 400) from None


def _number(d: dict[str, Any], key: str, where: str) -> float:
    if key not in d:
        raise StoreError(f"{where}.{key} is missing (a grasp is {{{', '.join(GRASP_KEYS)}}})")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise StoreError(f"{where}.{key} must be a number, got {type(v).__name__}")
    try:
        v = float(v)
    except OverflowError:  # an integer beyond the float range
        v = math.inf
    if not math.isfinite(v):
        raise StoreError(f"{where}.{key} must be finite, got {v}")
    return v


def _grasp(d: Any, where: str, shape: tuple[int, int], extra: tuple[str, ...] = ()
           ) -> list[float]:
    """One grasp object → [x, y, angle (wrapped), opening, jaw], checked against the image."""
    if not isinstance(d, dict):
        raise StoreError(f"{where} must be an object {{{', '.join(GRASP_KEYS)}}}, got "
                         f"{type(d).__name__}")
    unknown = sorted(set(d) - set(GRASP_KEYS) - set(extra))
    if unknown:
        raise StoreError(f"{where} has unknown key(s) {unknown}")
    x, y, angle, opening, jaw = (_number(d, k, where) for k in GRASP_KEYS)
    h, w = shape
    diag = math.hypot(w, h)
    if not (-CENTRE_MARGIN * w <= x <= (1 + CENTRE_MARGIN) * w
            and -CENTRE_MARGIN * h <= y <= (1 + CENTRE_MARGIN) * h):
        raise StoreError(f"{where}: centre ({x:g}, {y:g}) is far outside the {w}×{h} image")
    for name, v in (("opening", opening), ("jaw", jaw)):
        if not MIN_SIZE <= v <= 2 * diag:
            raise StoreError(f"{where}.{name} = {v:g} px: must be in [{MIN_SIZE:g}, "
                             f"{2 * diag:.0f}] (two image diagonals)")
    if abs(angle) > 2 * math.pi:
        raise StoreError(f"{where}.angle = {angle:g}: radians in [-2π, 2π] expected")
    if not -math.pi / 2 <= angle < math.pi / 2:  # wrapped values are kept bit for bit
        angle = float(geometry.wrap_angle(angle))
    return [x, y, angle, opening, jaw]


def _list(body: dict[str, Any], key: str, limit: int) -> list[Any]:
    v = body.get(key, [])
    if not isinstance(v, list):
        raise StoreError(f"{key} must be a list, got {type(v).__name__}")
    if len(v) > limit:
        raise StoreError(f"{len(v)} {key}: at most {limit} per frame")
    return v


def parse_put_body(raw: bytes, shape: tuple[int, int]
                   ) -> tuple[np.ndarray, list[dict[str, Any]], list[dict[str, float]]]:
    """A ``PUT …/grasps`` body → (grasps (N, 5), their sidecar records, rejected).

    Body: ``{"grasps": [{"x", "y", "angle", "opening", "jaw", "origin", "from"?}, …],
    "rejected": [{"x", "y", "angle", "opening", "jaw"}, …]}`` (pixels of the frame's image
    of ``shape`` (H, W), angle in rad).  Raises :class:`StoreError` (400: not JSON, 413: too
    large, 422: anything else wrong); nothing is written by this function.  Every grasp
    also passes the grasp check the datasets apply to labels
    (:func:`egagrasp.data.checks.check_grasp`: its centre at most
    :data:`~egagrasp.data.checks.GRASP_MARGIN` of the image outside it), so what is saved
    is what training keeps; a refusal names ``grasps[i]`` (:attr:`StoreError.field`).
    """
    body = loads_body(raw)
    if not isinstance(body, dict):
        raise StoreError(f"the body must be a JSON object, got {type(body).__name__}")
    unknown = sorted(set(body) - {"grasps", "rejected"})
    if unknown:
        raise StoreError(f"unknown field(s) {unknown}; expected grasps, rejected")
    if "grasps" not in body:
        raise StoreError("grasps is missing (send [] for a frame with nothing graspable)")
    rows, records = [], []
    for i, g in enumerate(_list(body, "grasps", LIMITS["max_grasps"])):
        where = f"grasps[{i}]"
        row = _grasp(g, where, shape, ("origin", "from"))
        # the grasp check every entry point shares (what a dataset drops is never saved):
        # finite, opening and jaw > 0 and within two image diagonals, the centre at most
        # GRASP_MARGIN of the image outside it
        try:
            checks.check_grasp(row, shape, where)
        except checks.InputError as exc:
            raise StoreError(str(exc), field=where, reason=exc.reason) from None
        rows.append(row)
        origin = g.get("origin")
        if origin not in ORIGINS:
            raise StoreError(f"{where}.origin must be one of {', '.join(ORIGINS)}, got "
                             f"{origin!r}")
        record: dict[str, Any] = {"origin": origin}
        if g.get("from") is not None:
            src = _grasp(g["from"], f"{where}.from", shape)
            record["from"] = dict(zip(GRASP_KEYS, src, strict=True))
        records.append(record)
    rejected = [dict(zip(GRASP_KEYS, _grasp(r, f"rejected[{i}]", shape), strict=True))
                for i, r in enumerate(_list(body, "rejected", LIMITS["max_rejected"]))]
    return np.array(rows, dtype=np.float64).reshape(-1, 5), records, rejected


def _normalised(depth: np.ndarray) -> np.ndarray:
    """Depth (m, NaN holes) → uint8, its 2nd..98th percentile stretched to 0..255."""
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        return np.zeros(depth.shape, np.uint8)
    lo, hi = np.percentile(depth[valid], [2, 98])
    scaled = (np.nan_to_num(depth, nan=hi) - lo) / max(hi - lo, 1e-6)
    return (255 * np.clip(scaled, 0, 1)).astype(np.uint8)


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise OSError("cannot encode a PNG")
    return buf.tobytes()


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def write_error(exc: OSError, path: Path, what: str = "write", done: str = "") -> StoreError:
    """A failed write of ``path`` as a StoreError: 507 no space (full disk, quota, file-size
    limit), 403 not allowed (read-only folder or file system), else 500; the message names
    the file and says what was (not) changed."""
    status = 507 if exc.errno in NO_SPACE else 403 if exc.errno in NOT_ALLOWED else 500
    why = exc.strerror or str(exc)
    return StoreError(f"cannot {what} {path}: {why} (errno {exc.errno}); "
                      + (done or "nothing was changed"), status)


def check_writable(folders: list[Path] | Path) -> None:
    """Make sure files can be created and written in each folder (labels are saved next to
    their frames): StoreError (403 not allowed, 507 no space) naming the folder, else
    nothing.  A probe file is written, flushed to disk and removed."""
    for folder in [folders] if isinstance(folders, Path) else folders:
        try:
            fd, tmp = tempfile.mkstemp(prefix=".egagrasp-label-probe-", dir=folder)
        except OSError as exc:
            raise _folder_error(exc, folder) from None
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(b"x")  # one byte: a full disk has no block for it
                f.flush()
                os.fsync(f.fileno())
        except OSError as exc:
            raise _folder_error(exc, folder) from None
        finally:
            Path(tmp).unlink(missing_ok=True)


def _folder_error(exc: OSError, folder: Path) -> StoreError:
    status = 507 if exc.errno in NO_SPACE else 403
    return StoreError(f"cannot write to the frame folder {folder}: {exc.strerror or exc} "
                      "(labels are saved next to the frames: make it writable, free some "
                      "space, or copy the frames to a folder you can write)", status)


class LabelStore:
    """The frames of ``folder`` and their labels (module doc).

    Args:
        folder: a frame folder (:mod:`egagrasp.data.frames`).
        user: who labels (recorded in each sidecar).
        suggest: ``suggest(frame_files) -> grasps (K, 5)`` (image pixels, best first), or
            None: no suggestions.  Called once per frame, lazily; the result is cached.
        suggestions_from: what made the suggestions (e.g. the weights name), for the sidecar.
    """

    def __init__(self, folder: str | os.PathLike, user: str,
                 suggest: Callable[[FrameFiles], np.ndarray] | None = None,
                 suggestions_from: str | None = None) -> None:
        self.folder = Path(folder)
        self.frames = find_frames(self.folder)
        if not self.frames:
            raise StoreError(f"no frames in {self.folder}: expected <prefix>_RGB.png and/or "
                             "<prefix>_depth.png files (see egagrasp.data.frames)", 404)
        self.root = self.folder.resolve()
        check_writable(sorted({ff.folder for ff in self.frames}))
        self.user = str(user)
        self.suggest = suggest
        self.suggestions_from = suggestions_from
        self._lock = threading.Lock()  # one write at a time
        self._suggest_lock = threading.Lock()  # one network run at a time
        self._suggestions: dict[int, dict[str, Any]] = {}
        self._shapes: dict[int, tuple[int, int]] = {}
        self._counts: dict[int, int | None] = {}
        #: frame index → (its files' versions, the frame check's refusal or None)
        self._checked: dict[int, tuple[tuple, StoreError | None]] = {}
        #: the same of the cheap check (:meth:`screen`: image headers, depth decoded)
        self._screened: dict[int, tuple[tuple, StoreError | None]] = {}

    # -------------------------------------------------------------------------- reading

    def __len__(self) -> int:
        return len(self.frames)

    def frame(self, i: int) -> FrameFiles:
        """Frame ``i``'s files: 404 for an unknown index, 403 when one of its files resolves
        to outside the folder (a link: never read nor served, see :meth:`outside`)."""
        ff = self._known(i)
        why = self.outside(ff)
        if why:
            raise StoreError(why, 403)
        return ff

    def _known(self, i: int) -> FrameFiles:
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < len(self.frames):
            raise StoreError(f"no frame {i!r}: the folder has frames 0..{len(self.frames) - 1}",
                             404)
        return self.frames[i]

    def outside(self, ff: FrameFiles) -> str | None:
        """Why a frame's files may not be used: one of them (images, camera file, labels,
        sidecar) resolves to a path outside the folder, e.g. a link to a file elsewhere
        (None: all inside).  Checked on every request: links can appear while serving."""
        suffixes = (RGB_SUFFIX, *DEPTH_SUFFIXES, "_camera.json", "_grasps.txt", "_failed.txt",
                    "_labels.json")
        for p in (*(ff.folder / f"{ff.prefix}{s}" for s in suffixes), ff.folder / "camera.json"):
            if not os.path.lexists(p):
                continue
            try:
                inside = p.resolve().is_relative_to(self.root)
            except (OSError, RuntimeError):  # a link loop
                inside = False
            if not inside:
                rel = p.relative_to(self.folder) if p.is_relative_to(self.folder) else p
                return (f"{rel.as_posix()} resolves to a file outside the frame folder "
                        f"{self.folder} (a link?): refused, frame files must lie inside it")
        return None

    def _rel(self, path: str | os.PathLike | None) -> str | None:
        """``path`` as the answers name it: relative to the frame folder (POSIX)."""
        if path is None:
            return None
        p = Path(path)
        return p.relative_to(self.folder).as_posix() if p.is_relative_to(self.folder) \
            else str(p)

    @staticmethod
    def _versions(ff: FrameFiles) -> tuple:
        """What the frame check of ``ff`` depends on: its images' and camera file's path,
        size, mtime and inode (a replaced or rewritten file is checked again)."""
        out = []
        for p in (ff.rgb, ff.depth, ff.camera):
            try:
                st = None if p is None else p.stat()
            except OSError:
                st = None
            out.append(None if st is None else (str(p), st.st_size, st.st_mtime_ns, st.st_ino))
        return tuple(out)

    def check(self, i: int) -> None:
        """The frame check every entry point shares (:mod:`egagrasp.data.checks`) on frame
        ``i`` as it is read for display and suggestions: the camera file readable and
        holding the intrinsics; the depth in plausible metres with a valid pixel
        (:func:`~egagrasp.data.checks.check_frame`); colour and depth of one size; the
        intrinsics plausible for the image and of its size
        (:func:`~egagrasp.data.checks.check_intrinsics`).

        Raises:
            StoreError: 422 naming the file (``file``) and, where one is at fault, the key
                (``field``), with the ``reason`` a dataset would skip the frame for; 403/404
                as :meth:`frame`.
            egagrasp.data.io.FileError: a file that cannot be decoded at all (answered 500
                naming it, as every read failure).

        The result is kept until one of the frame's files changes (size, mtime, inode)."""
        ff = self.frame(i)
        versions = self._versions(ff)
        hit = self._checked.get(i)
        if hit is None or hit[0] != versions:
            hit = (versions, self._frame_problem(ff))
            self._checked[i] = hit
        problem = hit[1]
        if problem is not None:  # a fresh exception each time (the cached one keeps none)
            raise StoreError(str(problem), problem.status, file=problem.file,
                             field=problem.field, reason=problem.reason)

    def screen(self, i: int) -> StoreError | None:
        """Why frame ``i`` is not offered (None: it is), checked cheaply enough for every
        frame at start-up: a file that resolves to outside the folder (403, see
        :meth:`outside`); then :meth:`check`'s checks with the colour image's size read from
        its header (not decoded), the camera file read and the depth decoded (its values
        are checked).  A file that cannot be decoded is a refusal here (500,
        ``unreadable_file``), not an exception.  A frame :meth:`check` has seen with the
        same files gets its result; the result is kept until a file changes."""
        ff = self._known(i)
        why = self.outside(ff)
        if why:
            return StoreError(why, 403, reason="outside_folder")
        versions = self._versions(ff)
        full = self._checked.get(i)
        if full is not None and full[0] == versions:
            return full[1]
        hit = self._screened.get(i)
        if hit is None or hit[0] != versions:
            try:
                problem = self._frame_problem(ff, decode_rgb=False)
            except (EgaGraspError, OSError) as exc:  # a file that cannot be decoded
                path = getattr(exc, "path", None) or getattr(exc, "filename", None)
                problem = StoreError(str(exc), 500, file=self._rel(path),
                                     reason="unreadable_file")
            hit = (versions, problem)
            self._screened[i] = hit
        return hit[1]

    def screen_all(self) -> list[dict[str, Any]]:
        """:meth:`screen` of every frame: ``[{"index", "name", "file", "reason", "detail"},
        …]`` of the frames not offered (``file`` relative to the folder, or None)."""
        out = []
        for i in range(len(self.frames)):
            problem = self.screen(i)
            if problem is not None:
                out.append({"index": i, "name": self.name(i), "file": problem.file,
                            "reason": problem.reason, "detail": str(problem)})
        return out

    def _frame_problem(self, ff: FrameFiles, decode_rgb: bool = True) -> StoreError | None:
        """Why frame ``ff`` is refused (:meth:`check`), None when it passes; without
        ``decode_rgb`` the colour image's size comes from its header (:meth:`screen`)."""
        cam = ff.camera
        if cam is not None:
            try:  # bounded (MAX_SIDE_FILE_BYTES, MAX_JSON_DEPTH), an object, the intrinsics
                read_camera_json(cam)
            except DatasetError as exc:
                return StoreError(str(exc), file=self._rel(cam),
                                  reason=getattr(exc, "reason", "unreadable_file"))
        try:
            if decode_rgb:
                rgb, depth, intrinsics = ff.read()
                shape = (rgb if rgb is not None else depth).shape[:2]
            else:
                rgb, (depth, intrinsics, shape) = None, self._read_depth_only(ff)
        except io.FileError as exc:
            if exc.reason == "unreadable_file":
                raise  # cannot be decoded: the read error every endpoint answers (500)
            return StoreError(str(exc), file=self._rel(exc.path), reason=exc.reason)
        except DatasetError as exc:  # colour and depth of different sizes
            return StoreError(str(exc), file=self._rel(ff.depth),
                              reason=getattr(exc, "reason", "size_mismatch"))
        try:
            if rgb is not None or depth is not None:
                checks.check_frame(rgb, depth, None, rgb_name=f"colour image {ff.rgb}",
                                   depth_name=f"depth image {ff.depth}",
                                   path=ff.depth if depth is not None else ff.rgb)
            if intrinsics is not None:
                h, w = shape
                checks.check_intrinsics(intrinsics, w, h, owner=f"camera file {cam}",
                                        key=f"camera file {cam}: {{}}", path=cam)
        except checks.InputError as exc:
            return StoreError(str(exc), file=self._rel(exc.path), field=exc.field,
                              reason=exc.reason)
        return None

    @staticmethod
    def _read_depth_only(ff: FrameFiles) -> tuple[np.ndarray | None, Any, tuple[int, int]]:
        """(depth m or None, intrinsics or None, (H, W)) of ``ff`` as :meth:`FrameFiles.read`
        reads them, the colour image's size from its header only; the same errors."""
        intr, scale = ff.intrinsics()
        depth = None
        if ff.depth is not None:
            depth = io.read_depth(ff.depth, depth_scale=DEFAULT_DEPTH_SCALE if scale is None
                                  else scale)
        if ff.rgb is None:
            if depth is None:
                raise DatasetError(f"frame {ff.folder / ff.prefix}: neither {RGB_SUFFIX} nor "
                                   f"a depth file ({', '.join(DEPTH_SUFFIXES)})")
            return depth, intr, depth.shape
        shape = io.image_shape(ff.rgb)
        if depth is not None and shape != depth.shape:
            raise DatasetError(f"{ff.rgb} is {shape[1]}×{shape[0]} but {ff.depth} is "
                               f"{depth.shape[1]}×{depth.shape[0]}")
        return depth, intr, shape

    def name(self, i: int) -> str:
        ff = self._known(i)
        rel = ff.folder.relative_to(self.folder) if ff.folder != self.folder else None
        return ff.prefix if rel is None else f"{rel.as_posix()}/{ff.prefix}"

    def shape(self, i: int) -> tuple[int, int]:
        """(H, W) of frame ``i`` from its image header (cached)."""
        if i not in self._shapes:
            self._shapes[i] = tuple(int(v) for v in self.frame(i).shape())
        return self._shapes[i]

    def count(self, i: int) -> int | None:
        """Saved grasps of frame ``i`` (None: not labelled), cached."""
        if i not in self._counts:
            ff = self.frame(i)
            self._counts[i] = len(ff.read_grasps()) if ff.grasps.is_file() else None
        return self._counts[i]

    def progress(self) -> dict[str, int]:
        return {"labelled": self.labelled(), "total": len(self.frames)}

    def labelled(self) -> int:
        return sum(self._count_or_none(i) is not None for i in range(len(self.frames)))

    def _count_or_none(self, i: int) -> int | None:
        try:
            return self.count(i)
        except StoreError:  # a refused frame (a link to outside) counts as not labelled
            return None

    def summary(self) -> list[dict[str, Any]]:
        """``[{"index", "name", "labelled", "n_grasps", "refused"?, "reason"?, "file"?},
        …]`` of every frame; ``refused``: why the frame is not offered (:meth:`screen`: a
        file outside the folder, or the shared frame check's refusal, with its ``reason``
        and ``file``).  The page does not go to such a frame by itself."""
        out = []
        for i in range(len(self.frames)):
            why = self.outside(self.frames[i])
            n = None if why else self.count(i)
            row: dict[str, Any] = {"index": i, "name": self.name(i), "labelled": n is not None,
                                   "n_grasps": n or 0}
            problem = None if why else self.screen(i)
            if why:
                row["refused"] = why
            elif problem is not None:
                row.update({"refused": str(problem), "reason": problem.reason,
                            "file": problem.file})
            out.append(row)
        return out

    def info(self, i: int, check: bool = True) -> dict[str, Any]:
        """Frame ``i``: name, size, saved grasps with their origins, rejected suggestions,
        who labelled it and when; with ``check``, only for a frame that passes
        :meth:`check` (what the page loads a frame with)."""
        ff = self.frame(i)
        if check:
            self.check(i)
        h, w = self.shape(i)
        labelled = ff.grasps.is_file()
        grasps = grasp_dicts(ff.read_grasps()) if labelled else []
        side = ff.read_sidecar()
        records = side.get("grasps")
        if not (isinstance(records, list) and len(records) == len(grasps)):
            records = [{"origin": "unknown"}] * len(grasps)
        for g, r in zip(grasps, records, strict=True):
            r = r if isinstance(r, dict) else {}
            g["origin"] = r.get("origin") if r.get("origin") in ORIGINS else "unknown"
            if isinstance(r.get("from"), dict):
                g["from"] = r["from"]
        rejected = side.get("rejected")
        rejected = [r for r in rejected if isinstance(r, dict)] if isinstance(
            rejected, list) else []
        self._counts[i] = len(grasps) if labelled else None
        return {"index": i, "name": self.name(i), "width": w, "height": h,
                "labelled": labelled, "grasps": grasps, "rejected": rejected,
                "user": side.get("user"), "time": side.get("time"),
                "has_rgb": ff.rgb is not None, "has_depth": ff.depth is not None,
                "progress": self.progress()}

    def suggestions(self, i: int) -> dict[str, Any]:
        """The model's suggestions for frame ``i`` (computed once, then cached):
        ``{"enabled", "suggestions": [{"rank", "x", "y", "angle", "opening", "jaw"}],
        "error"?}``.  A frame :meth:`check` refuses gets none: ``error`` is the refusal
        (with its ``file``, ``field``, ``reason``), the model is not run on it and nothing
        is cached (a fixed file is checked again)."""
        self.frame(i)
        if self.suggest is None:
            return {"enabled": False, "suggestions": []}
        try:  # no suggestions on a frame the shared checks refuse: say why instead
            self.check(i)
        except StoreError as exc:
            if exc.status != 422:
                raise
            return {"enabled": True, "suggestions": [], "error": str(exc),
                    **{k: v for k, v in exc.to_dict().items() if k != "detail"}}
        except (EgaGraspError, ValueError, OSError) as exc:  # a file that cannot be read
            return {"enabled": True, "suggestions": [], "error": str(exc)}
        if i in self._suggestions:
            return self._suggestions[i]
        with self._suggest_lock:
            if i not in self._suggestions:  # another request may have computed it meanwhile
                try:
                    g = geometry.as_grasps(self.suggest(self.frames[i]))
                    g = g[np.isfinite(g).all(axis=1)]
                    out = {"enabled": True, "suggestions": [
                        {"rank": r, **d} for r, d in enumerate(grasp_dicts(g))]}
                except (EgaGraspError, ValueError, OSError) as exc:
                    # a frame the model cannot run on (no depth, no intrinsics): say so
                    out = {"enabled": True, "suggestions": [], "error": str(exc)}
                self._suggestions[i] = out
        return self._suggestions[i]

    def rgb_png(self, i: int) -> bytes:
        """Frame ``i``'s colour image as PNG (a grey rendering of the depth without one).
        The colour file is served as it is, without :meth:`check`: the page loads a frame
        with :meth:`info`, which refuses a frame the shared checks refuse."""
        ff = self.frame(i)
        if ff.rgb is not None:
            data = read_bounded(ff.rgb, MAX_IMAGE_BYTES, "colour image")
            if data.startswith(PNG_MAGIC):
                return data
            # not a PNG whatever its name: served only as the PNG of what it decodes to
            return _png(cv2.cvtColor(io.read_rgb(ff.rgb), cv2.COLOR_RGB2BGR))
        _, depth, _ = ff.read()
        grey = 255 - _normalised(depth)
        return _png(np.where(np.isfinite(depth), grey, 0).astype(np.uint8))

    def depth_png(self, i: int) -> bytes:
        """Frame ``i``'s depth colour-mapped (near = warm), holes transparent, as RGBA PNG;
        404 without a depth file."""
        ff = self.frame(i)
        if ff.depth is None:
            raise StoreError(f"frame {self.name(i)} has no depth file", 404)
        self.check(i)  # 422 for a refused frame, 500 for a file that cannot be decoded
        _, depth, _ = ff.read()
        bgr = cv2.applyColorMap(255 - _normalised(depth), cv2.COLORMAP_TURBO)
        alpha = np.where(np.isfinite(depth), 255, 0).astype(np.uint8)
        return _png(np.dstack([bgr, alpha]))

    # -------------------------------------------------------------------------- writing

    def save(self, i: int, raw: bytes) -> dict[str, Any]:
        """Check the ``PUT`` body ``raw`` (see :func:`parse_put_body`) and, only when it is
        valid, write the frame's grasps and sidecar; returns the new :meth:`info`."""
        ff = self.frame(i)
        self.check(i)  # no labels for a frame the shared checks refuse (nothing written)
        grasps, records, rejected = parse_put_body(raw, self.shape(i))
        with self._lock:
            side = {k: v for k, v in ff.read_sidecar().items() if k not in OWN_SIDECAR_KEYS}
            side.update({"user": self.user, "time": _now(), "tool": "egagrasp label",
                         "suggestions_from": self.suggestions_from, "grasps": records,
                         "rejected": rejected})
            try:  # the labels first: they win when the two disagree
                ff.write_grasps(grasps)
            except OSError as exc:  # atomic: the old file is untouched
                raise write_error(exc, ff.grasps) from None
            self._counts[i] = len(grasps)
            try:
                ff.write_sidecar(side)
            except OSError as exc:
                raise write_error(exc, ff.sidecar, done=f"the grasps were saved to "
                                  f"{ff.grasps}, their origins read as unknown") from None
        return self.info(i)

    def clear(self, i: int) -> dict[str, Any]:
        """Back to "not labelled" (undo of a frame's first change): removes the grasp file
        and this tool's sidecar keys (the sidecar goes when nothing else is left in it)."""
        ff = self.frame(i)
        with self._lock:
            try:
                ff.grasps.unlink(missing_ok=True)
            except OSError as exc:
                raise write_error(exc, ff.grasps, "remove") from None
            self._counts[i] = None
            done = f"{ff.grasps} was removed (the frame reads as not labelled)"
            other = {k: v for k, v in ff.read_sidecar().items() if k not in OWN_SIDECAR_KEYS}
            try:
                if other:
                    ff.write_sidecar(other)
                else:
                    ff.sidecar.unlink(missing_ok=True)
            except OSError as exc:
                raise write_error(exc, ff.sidecar, "write" if other else "remove",
                                  done) from None
        return self.info(i, check=False)  # unlabelling needs no usable frame
