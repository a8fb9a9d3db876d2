"""Readers for the datasets' files: images, depth TIFFs, point clouds and grasp label files.

Every reader raises :class:`FileError` (a :class:`~egagrasp.errors.DatasetError`) naming the
file it could not read and why (``reason``: missing/empty/truncated file, implausible depth...),
so datasets can skip and count a bad image instead of stopping a run.  Label parsers never
raise on bad *content*: they drop the bad rectangles and report how many and why, so that one
broken line never stops a training run (see :class:`LabelReport`); given the image size they
also drop labels that cannot belong to the image (:func:`check_labels`).

Conventions: RGB images are returned as H×W×3 uint8 in **RGB** order (OpenCV reads BGR);
depth as H×W float32 metres with holes (missing measurements: NaN, 0 or negative values, e.g.
Jacquard's stereo ``-1``) set to NaN by :func:`depth_holes_to_nan`.
"""

from __future__ import annotations

import os
import re
import struct
import tempfile
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from egagrasp.data import checks
from egagrasp.errors import DatasetError
from egagrasp.grasp import geometry

#: reasons a single label (one rectangle / one grasp line) is dropped
LABEL_REASONS = ("nan_label", "malformed_label", "partial_label", "degenerate_label",
                 "angle_label", "oversized_label", "outside_image")
#: reasons a whole image is dropped because one of its files cannot be used (FileError.reason)
FILE_REASONS = ("unreadable_file", "size_mismatch", "depth_implausible", "depth_without_pixels")

#: a label whose opening or jaw exceeds this many image diagonals is ``oversized_label``
#: (the grasp check every entry point shares: :mod:`egagrasp.data.checks`)
MAX_LABEL_DIAGONALS = checks.MAX_GRASP_DIAGONALS
#: a label whose centre lies further outside the image than this share of the image's width
#: (height) is ``outside_image`` (labels may poke out a little: objects at the border)
LABEL_MARGIN = checks.GRASP_MARGIN
#: a Jacquard-format angle beyond ±this many degrees is ``angle_label`` (files hold [-90, 90])
MAX_ANGLE_DEG = 360.0
#: depth above this many metres is absurd whatever the camera (e.g. 1e30 fill values)
MAX_DEPTH_M = checks.MAX_DEPTH_M


class FileError(checks.InputError):
    """A dataset file that cannot be used; ``path`` names it, ``reason`` (one of
    :data:`FILE_REASONS`) is what datasets count it as when they skip its image (an
    :class:`~egagrasp.data.checks.InputError`, as every refused input)."""

    def __init__(self, message: str, path: str | os.PathLike | None = None,
                 reason: str = "unreadable_file") -> None:
        super().__init__(message)
        self.path = None if path is None else Path(path)
        self.reason = reason


class LabelWarning(UserWarning):
    """A label file had rectangles that were skipped (the message names the file and counts)."""


class SkippedImageWarning(LabelWarning):
    """An image was skipped because one of its files cannot be used (the message names it)."""


# ----------------------------------------------------------------------------------- images


def find_files(root: str | os.PathLike, suffix: str) -> list[Path]:
    """Every file under ``root`` whose name ends in ``suffix``, following symbolic links to
    folders (a dataset put together from linked folders is one dataset; ``Path.rglob`` does
    not follow them before Python 3.13), each real folder visited once (a link back up the
    tree is not followed round).  Paths are under ``root`` as linked, unsorted."""
    out: list[Path] = []
    seen: set[str] = set()
    for folder, dirs, files in os.walk(root, followlinks=True):
        real = os.path.realpath(folder)
        if real in seen:
            dirs[:] = []
            continue
        seen.add(real)
        out.extend(Path(folder) / f for f in files if f.endswith(suffix))
    return out


def _why_unreadable(path: Path) -> str:
    """Why a file that a decoder rejected is unusable: missing, empty or damaged."""
    from egagrasp.fileio import missing_or_empty

    why, size = missing_or_empty(path)
    return why or f"truncated or corrupt ({size} bytes), or not an image"


def read_rgb(path: str | os.PathLike, what: str = "image") -> np.ndarray:
    """Read a colour image as H×W×3 uint8 RGB (grey images are expanded, alpha dropped);
    ``what`` names it in the refusal ("cannot read RGB image …")."""
    path = Path(path)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileError(f"cannot read {what} {path}: {_why_unreadable(path)}", path)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_mask(path: str | os.PathLike) -> np.ndarray:
    """Read a mask image as H×W bool (any non-zero pixel is foreground)."""
    path = Path(path)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileError(f"cannot read mask {path}: {_why_unreadable(path)}", path)
    return img > 0


def _tiff_truncated(path: Path) -> str | None:
    """Why a TIFF is cut short (its first image directory lies past the end), else None.

    Jacquard's TIFFs keep the directory at the end, so a truncated one decodes to nothing."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError:
        return None
    if size == 0:
        return "empty file (0 bytes)"
    if head[:4] not in (b"II*\x00", b"MM\x00*"):
        return None  # not classic TIFF: the decoder says what it is
    offset = struct.unpack("<I" if head[:2] == b"II" else ">I", head[4:8])[0]
    if offset + 2 > size:
        return (f"truncated: the file ends at byte {size} but its image directory starts at "
                f"byte {offset}")
    return None


def read_depth(path: str | os.PathLike, depth_scale: float | None = None) -> np.ndarray:
    """Read a single-channel depth image as H×W float32 metres, holes as NaN.

    Float TIFF (or ``.npy``) in metres; with ``depth_scale`` (metres per unit, from the
    folder's ``camera.json``) also integer depth: a 16-bit PNG/TIFF or ``.npy`` (0 = no
    reading).  The file is decoded by :func:`read_depth_array`.
    """
    path = Path(path)
    arr = read_depth_array(path)
    if path.suffix.lower() == ".png" and arr.dtype != np.uint16:
        raise FileError(f"depth {path} is an {arr.dtype} PNG: depth PNGs must be 16-bit "
                        "(units of camera.json's depth_scale, e.g. millimetres)", path,
                        "depth_implausible")
    return _scaled_depth(arr, path, depth_scale)


def read_depth_array(path: str | os.PathLike) -> np.ndarray:
    """A depth file decoded as it is stored: H×W integer device units or float metres.

    ``.npy``; TIFF through ``tifffile`` (LZW-compressed files, Jacquard's, need the optional
    ``imagecodecs`` package there, so when it is absent OpenCV's libtiff decodes them); any
    other image (16-bit PNG) through OpenCV.  :class:`FileError` naming the file when it is
    missing, cannot be decoded or has more than one channel; the units are the caller's
    (:func:`read_depth`, :func:`egagrasp.data.frames.read_frame`)."""
    path = Path(path)
    if not path.is_file():
        raise FileError(f"cannot read depth {path}: no such file", path)
    suffix = path.suffix.lower()
    if suffix in (".tif", ".tiff"):
        arr = _read_tiff(path)
        if arr.size == 0:
            raise FileError(f"cannot read depth {path}: no pixels decoded (truncated or "
                            "corrupt file)", path)
    elif suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise FileError(f"cannot read depth {path}: not a NumPy .npy array ({exc})",
                            path) from exc
    else:
        arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if arr is None:
            raise FileError(f"cannot read depth {path}: {_why_unreadable(path)}", path)
    arr = np.squeeze(np.asarray(arr))
    if arr.ndim != 2 or arr.size == 0:
        raise FileError(f"depth {path} must be a single-channel image, got shape {arr.shape}",
                        path)
    return arr


def _read_tiff(path: Path) -> np.ndarray:
    cut = _tiff_truncated(path)
    if cut is not None:
        raise FileError(f"cannot read depth {path}: {cut}", path)
    try:
        import tifffile

        return np.asarray(tifffile.imread(str(path)))
    except ValueError as exc:  # compression codec missing (imagecodecs not installed)
        if "imagecodecs" not in str(exc):
            raise FileError(f"cannot read depth {path}: truncated or corrupt ({exc})",
                            path) from exc
    except Exception as exc:  # corrupt / not a TIFF
        raise FileError(f"cannot read depth {path}: truncated or corrupt ({exc})",
                        path) from exc
    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise FileError(f"cannot read depth {path}: unsupported or corrupt TIFF", path)
    return arr


def _scaled_depth(arr: np.ndarray, path: Path, depth_scale: float | None) -> np.ndarray:
    if arr.dtype.kind in "ui":
        if depth_scale is None:
            raise FileError(
                f"depth {path} is {arr.dtype}, expected float metres (integer depth needs a "
                "depth_scale, metres per unit, in the folder's camera.json)", path,
                "depth_implausible")
        arr = arr.astype(np.float64) * float(depth_scale)
    elif arr.dtype.kind != "f":
        raise FileError(f"depth {path} has unsupported type {arr.dtype}", path)
    return depth_holes_to_nan(arr)


def check_depth(depth: np.ndarray, path: str | os.PathLike,
                plausible: tuple[float, float]) -> np.ndarray:
    """``depth`` (H×W float32 metres, holes NaN) if its values are plausible, else
    :class:`FileError` naming ``path``: no valid pixel (``depth_without_pixels``), a median
    outside ``plausible`` (min, max) metres or any value above :data:`MAX_DEPTH_M`
    (``depth_implausible``; a median above 20 says it looks like millimetres): the depth
    check every entry point shares (:func:`egagrasp.data.checks.check_depth`)."""
    try:
        checks.check_depth(depth, f"depth {path}", plausible=plausible, fix="divide by 1000")
    except checks.InputError as exc:
        raise FileError(str(exc), path, exc.reason) from None
    return depth


def depth_holes_to_nan(depth: np.ndarray) -> np.ndarray:
    """float32 copy of ``depth`` with holes (non-finite, 0 or negative) set to NaN."""
    d = np.array(depth, dtype=np.float32, copy=True)
    with np.errstate(invalid="ignore"):
        d[~(d > 0)] = np.nan
    return d


def write_depth(path: str | os.PathLike, depth: np.ndarray) -> Path:
    """Write H×W float32 metres as an uncompressed TIFF, atomically (temp file + rename)."""
    import tifffile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from egagrasp.fileio import new_file_mode

    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp, new_file_mode(path))  # mkstemp's 0600 would hide it from colleagues
        tifffile.imwrite(tmp, np.asarray(depth, dtype=np.float32))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def image_shape(path: str | os.PathLike) -> tuple[int, int]:
    """(height, width) of a PNG or TIFF without decoding its pixels (decodes other formats)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError as exc:
        raise FileError(f"cannot read image {path}: {exc}", path) from exc
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        w, h = struct.unpack(">II", head[16:24])
        return int(h), int(w)
    if head[:4] in (b"II*\x00", b"MM\x00*"):
        import tifffile

        cut = _tiff_truncated(path)
        if cut is not None:
            raise FileError(f"cannot read image {path}: {cut}", path)
        try:
            with tifffile.TiffFile(str(path)) as tif:
                shape = tif.pages[0].shape
            return int(shape[0]), int(shape[1])
        except Exception as exc:
            raise FileError(f"cannot read image {path}: truncated or corrupt ({exc})",
                            path) from exc
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FileError(f"cannot read image {path}: {_why_unreadable(path)}", path)
    return int(img.shape[0]), int(img.shape[1])


# --------------------------------------------------------------------------- point clouds

#: Cornell's camera resolution (its point clouds index pixels of a 640×480 image)
CORNELL_SHAPE = (480, 640)


def read_pcd_depth(path: str | os.PathLike, shape: tuple[int, int] = CORNELL_SHAPE) -> np.ndarray:
    """Depth image (H×W float32 metres, holes NaN) from a Cornell ASCII PCD file.

    The file has a PCD text header (``FIELDS x y z rgb index`` … ``DATA ascii``) then one
    point per line.  The point's pixel is row = index // width, col = index % width, and its
    depth is the Euclidean range √(x²+y²+z²) / 1000 (mm → m), as the reference tools compute.
    Pixels without a point are holes.
    """
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        raise DatasetError(f"cannot read point cloud {path}: {exc}") from exc
    fields: list[str] = []
    body_at = None
    pos = 0
    for line in text.splitlines(keepends=True):
        pos += len(line)
        s = line.strip()
        if s.upper().startswith("FIELDS"):
            fields = s.split()[1:]
        elif s.upper().startswith("DATA"):
            if s.split()[1:2] != ["ascii"]:
                raise DatasetError(f"point cloud {path}: only 'DATA ascii' PCD files are supported")
            body_at = pos
            break
    if body_at is None or not fields:
        raise DatasetError(f"point cloud {path}: no PCD header (FIELDS … DATA ascii) found")
    for name in ("x", "y", "z", "index"):
        if name not in fields:
            raise DatasetError(f"point cloud {path}: field {name!r} missing from FIELDS {fields}")
    try:
        values = np.array(text[body_at:].split(), dtype=np.float64)
        pts = values.reshape(-1, len(fields))
    except ValueError as exc:
        raise DatasetError(f"point cloud {path}: malformed point lines ({exc})") from exc
    h, w = shape
    xyz = pts[:, [fields.index("x"), fields.index("y"), fields.index("z")]]
    index = pts[:, fields.index("index")].astype(np.int64)
    ok = (index >= 0) & (index < h * w) & np.isfinite(xyz).all(axis=1)
    depth = np.full(h * w, np.nan, dtype=np.float32)
    depth[index[ok]] = (np.sqrt((xyz[ok] ** 2).sum(axis=1)) / 1000.0).astype(np.float32)
    return depth_holes_to_nan(depth.reshape(h, w))


# -------------------------------------------------------------------------------- labels


@dataclass
class LabelReport:
    """What a label parser kept and dropped for one file."""

    path: Path
    total: int = 0  # labels (rectangles / lines) found, valid or not
    skipped: Counter = field(default_factory=Counter)  # reason → count, see LABEL_REASONS

    @property
    def n_skipped(self) -> int:
        return sum(self.skipped.values())

    def warn(self, kept: int | None = None) -> None:
        """Issue ONE :class:`LabelWarning` for this file if anything was dropped (``kept`` =
        labels kept; 0 adds that the image is skipped)."""
        if self.skipped.get("empty_file"):
            warnings.warn(f"{self.path}: empty label file (no grasps), image skipped",
                          LabelWarning, stacklevel=3)
        elif self.n_skipped:
            why = ", ".join(f"{k}: {v}" for k, v in sorted(self.skipped.items()))
            tail = ", image skipped" if kept == 0 else ""
            warnings.warn(f"{self.path}: skipped {self.n_skipped} of {self.total} grasp "
                          f"labels ({why}){tail}", LabelWarning, stacklevel=3)


_NUMBER = re.compile(r"^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?$|^[+-]?(?:nan|inf)$", re.I)


def _floats(tokens: list[str]) -> list[float] | None:
    if not all(_NUMBER.match(t) for t in tokens):
        return None
    return [float(t) for t in tokens]


def _count(report: LabelReport, reason: str, dropped: np.ndarray) -> None:
    n = int(dropped.sum())
    if n:
        report.skipped[reason] += n


def _drop_degenerate(grasps: np.ndarray, report: LabelReport) -> np.ndarray:
    finite = np.isfinite(grasps).all(axis=1)  # overflow in the conversion (e.g. 1e300)
    with np.errstate(invalid="ignore"):
        sized = (grasps[:, geometry.OPENING] > 0) & (grasps[:, geometry.JAW] > 0)
    _count(report, "nan_label", ~finite)
    _count(report, "degenerate_label", finite & ~sized)
    return grasps[finite & sized]


def check_labels(grasps: np.ndarray, shape: tuple[int, int], report: LabelReport
                 ) -> np.ndarray:
    """The grasps (N, 5, source pixels) that can belong to an image of ``shape`` (H, W).

    Dropped and counted in ``report``: an opening or jaw above :data:`MAX_LABEL_DIAGONALS`
    image diagonals (``oversized_label``), a centre further than :data:`LABEL_MARGIN` of the
    image's width/height outside it (``outside_image``).  A finite label such as a corner at
    ``1e30 1e30`` would otherwise be kept, give an empty target and be scored.
    """
    if len(grasps) == 0:
        return grasps
    why = checks.grasp_reasons(grasps, shape)  # the grasp check every entry point shares
    for reason in checks.GRASP_REASONS:
        _count(report, reason, why == reason)
    return grasps[why == ""]


def _labels_to_grasps(convert, n_labels: int, report: LabelReport,
                      shape: tuple[int, int] | None) -> tuple[np.ndarray, LabelReport]:
    """The end every label parser shares: ``convert()`` the ``n_labels`` well-formed labels
    to grasps (N, 5), drop and count the degenerate ones and, with the image ``shape``
    (H, W), those that cannot belong to it (:func:`check_labels`)."""
    if not n_labels:
        return np.zeros((0, 5)), report
    with np.errstate(over="ignore", invalid="ignore"):  # 1e300 corners: dropped as nan_label
        grasps = convert()
    grasps = _drop_degenerate(grasps, report)
    if shape is not None:
        grasps = check_labels(grasps, shape, report)
    return grasps, report


def parse_cornell_rectangles(text: str, path: str | os.PathLike = "<text>",
                             shape: tuple[int, int] | None = None
                             ) -> tuple[np.ndarray, LabelReport]:
    """Cornell ``cpos.txt`` text → (grasps (N, 5) float64 in source pixels, report).

    Each non-blank line is one corner ``x y`` (x = column, y = row, floats); four consecutive
    lines are one rectangle (p0→p1 along the opening).  A rectangle is dropped when a corner is
    NaN/inf (``nan_label``), a line does not hold exactly two numbers (``malformed_label``),
    the file ends inside it (``partial_label``) or it has zero size (``degenerate_label``);
    with the image ``shape`` (H, W) also when it cannot belong to the image
    (:func:`check_labels`).  A file without lines reports ``empty_file``.
    """
    report = LabelReport(Path(path))
    lines = [ln.split() for ln in text.splitlines() if ln.strip()]
    if not lines:
        report.skipped["empty_file"] += 1
        return np.zeros((0, 5)), report
    corners = []
    for start in range(0, len(lines), 4):
        group = lines[start:start + 4]
        report.total += 1
        if len(group) < 4:
            report.skipped["partial_label"] += 1
            continue
        values = [_floats(tok) if len(tok) == 2 else None for tok in group]
        if any(v is None for v in values):
            report.skipped["malformed_label"] += 1
            continue
        pts = np.array(values, dtype=np.float64)
        if not np.isfinite(pts).all():
            report.skipped["nan_label"] += 1
            continue
        corners.append(pts)
    return _labels_to_grasps(lambda: geometry.from_polygons(np.stack(corners)), len(corners),
                             report, shape)


def parse_jacquard_grasps(text: str, path: str | os.PathLike = "<text>",
                          shape: tuple[int, int] | None = None
                          ) -> tuple[np.ndarray, LabelReport]:
    """Jacquard ``_grasps.txt`` text (lines ``x;y;θ;w;h``, CRLF) → (grasps (N, 5), report).

    θ in degrees, w = opening, h = jaw, pixels of the full image; converted with
    :func:`egagrasp.grasp.geometry.from_jacquard`.  Lines with NaN/inf (``nan_label``), not
    exactly five numbers (``malformed_label``), zero size (``degenerate_label``) or an angle
    beyond ±:data:`MAX_ANGLE_DEG` (``angle_label``) are dropped; with the image ``shape``
    (H, W) also labels that cannot belong to the image (:func:`check_labels`).
    """
    report = LabelReport(Path(path))
    rows = []
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        report.skipped["empty_file"] += 1
        return np.zeros((0, 5)), report
    for ln in lines:
        report.total += 1
        tokens = [t.strip() for t in ln.split(";")]
        values = _floats(tokens) if len(tokens) == 5 else None
        if values is None:
            report.skipped["malformed_label"] += 1
        elif not np.isfinite(values).all():
            report.skipped["nan_label"] += 1
        elif abs(values[2]) > MAX_ANGLE_DEG:
            report.skipped["angle_label"] += 1
        else:
            rows.append(values)
    return _labels_to_grasps(lambda: geometry.from_jacquard(np.array(rows)), len(rows),
                             report, shape)


def read_text(path: str | os.PathLike) -> str:
    """A label file's text (undecodable bytes replaced), or DatasetError naming the file
    (also when it holds more than :data:`egagrasp.fileio.MAX_SIDE_FILE_BYTES`)."""
    from egagrasp.fileio import read_text_bounded

    path = Path(path)
    try:
        return read_text_bounded(path, what="label file", errors="replace")
    except OSError as exc:
        raise DatasetError(f"cannot read label file {path}: {exc}") from exc


def read_cornell_rectangles(path: str | os.PathLike, shape: tuple[int, int] | None = None
                            ) -> tuple[np.ndarray, LabelReport]:
    """Parse a Cornell ``pcdNNNNcpos.txt`` file (see :func:`parse_cornell_rectangles`)."""
    return parse_cornell_rectangles(read_text(path), path, shape)


def read_jacquard_grasps(path: str | os.PathLike, shape: tuple[int, int] | None = None
                         ) -> tuple[np.ndarray, LabelReport]:
    """Parse a Jacquard ``_grasps.txt`` file (see :func:`parse_jacquard_grasps`)."""
    return parse_jacquard_grasps(read_text(path), path, shape)
