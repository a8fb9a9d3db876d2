"""A folder of your own camera's frames: what ``egagrasp capture`` writes, ``egagrasp label``
labels, ``egagrasp data from-runs`` fills, and ``predict``, ``run --camera replay:DIR`` and
``train --dataset folder`` read.

Layout (one folder, or sub-folders of such folders)::

    camera.json                 intrinsics fx, fy, cx, cy, width, height (px) and depth_scale
                                (metres per depth unit) of every frame of the folder
    <prefix>_camera.json        optional: this frame's own intrinsics (overrides camera.json)
    <prefix>_RGB.png            colour, 8-bit
    <prefix>_depth.png          depth, 16-bit in depth_scale units (0.001: mm), 0 = no reading
                                (also read: <prefix>_depth.tiff float metres, _depth.npy)
    <prefix>_grasps.txt         positive labels, Jacquard lines x;y;θ;w;h (θ degrees clockwise
                                on screen, w = opening, h = jaw, image pixels)
    <prefix>_failed.txt         optional: grasps that were tried and failed (same format),
                                negative evidence for training (``loss_negative``)
    <prefix>_labels.json        optional sidecar: who labelled, when, from what (suggestion,
                                drawn, robot), the suggestions rejected

``<prefix>`` is ``frame_NNNNNN`` for captured frames; any name without ``_`` at its end works.
A frame is known by its colour or depth file; labels are optional (an unlabelled frame is not
a training item yet).  Every write is atomic (temp file + rename).

Integer depth whose camera file gives no ``depth_scale`` (or that comes without one) is in
millimetres, :data:`DEFAULT_DEPTH_SCALE`, for every reader of frames.

Older replay folders (``shared/data/scenes/tabletop_rgbd``, and what ``hardware.replay.record``
wrote before) are read, never written::

    camera.json                 as above
    color.png, depth.png        one frame, or
    color_000000.png, depth_000000.png, …   a sequence (pairs by the name after "color";
                                colour also .jpg, depth also .tiff/.tif)

:func:`find_rgbd_pairs` lists the (colour, depth) files of either layout and
:func:`read_frame` reads any such files, with the checks every entry point shares
(``predict``, ``run --camera replay:DIR`` and ``capture`` read through it).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from egagrasp.camera import CameraIntrinsics
from egagrasp.data import checks, io
from egagrasp.errors import DatasetError
from egagrasp.fileio import (
    FileTooLargeError,
    atomic_write_bytes,
    json_depth_error,
    read_json,
    read_text_bounded,
)
from egagrasp.grasp import geometry

__all__ = ["DEFAULT_DEPTH_SCALE", "DEPTH_SUFFIXES", "WRITTEN_NAME", "FrameFiles",
           "encode_depth_png", "find_frames", "find_rgbd_pairs", "frame_prefix", "next_index",
           "next_prefix", "read_camera_dict", "read_camera_json", "read_frame", "write_frame"]

RGB_SUFFIX = "_RGB.png"
#: depth files a frame may have, in the order they are looked for
DEPTH_SUFFIXES = ("_depth.png", "_depth.tiff", "_depth.npy")
#: metres per unit of integer depth without a ``depth_scale`` (millimetres: RealSense's and the
#: tabletop frame's), wherever frames are read or written
DEFAULT_DEPTH_SCALE = 0.001
_PREFIX = re.compile(r"^frame_(\d+)$")
#: names :func:`write_frame` writes in a folder (``camera.json``, ``frame_NNNNNN_RGB.png``,
#: ``…_depth.png``, ``…_camera.json``; the other depth files a frame may have too)
WRITTEN_NAME = re.compile(r"^(camera\.json|frame_\d+(" + "|".join(
    re.escape(s) for s in (RGB_SUFFIX, *DEPTH_SUFFIXES, "_camera.json")) + "))$")
#: the older replay layout's files (read only): ``color*`` with ``depth*`` of the same tail
_LEGACY_COLOUR_EXT = (".png", ".jpg", ".jpeg")
_LEGACY_DEPTH_EXT = (".png", ".tiff", ".tif")


def read_camera_dict(path: str | os.PathLike) -> dict[str, Any]:
    """A camera JSON (``fx, fy, cx, cy`` px; optional ``width, height, depth_scale``) → dict;
    DatasetError naming the file when it cannot be read or lacks the intrinsics."""
    path = Path(path)
    try:
        data = read_json(path, what="camera file")
    except FileNotFoundError:
        raise DatasetError(f"cannot read camera file {path}: no such file") from None
    except DatasetError:
        raise
    except (OSError, ValueError) as exc:
        raise DatasetError(f"cannot read camera file {path}: {exc}") from exc
    if not isinstance(data, dict):
        raise DatasetError(f"camera file {path} must hold a JSON object, got "
                           f"{type(data).__name__}")
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
    if missing:
        raise DatasetError(f"camera file {path} lacks intrinsics {missing} (needs fx, fy, cx, "
                           "cy in pixels)")
    scale = data.get("depth_scale")
    if scale is not None and not (isinstance(scale, (int, float)) and not isinstance(
            scale, bool) and 0 < scale < 10):
        raise DatasetError(f"camera file {path}: depth_scale must be a positive number "
                           f"(metres per depth unit), got {scale!r}")
    return data


def read_camera_json(path: str | os.PathLike) -> tuple[CameraIntrinsics, float | None]:
    """(intrinsics, depth_scale or None) of a camera JSON; DatasetError naming the file."""
    data = read_camera_dict(path)
    try:
        intr = CameraIntrinsics.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"camera file {path}: {exc}") from exc
    scale = data.get("depth_scale")
    return intr, (None if scale is None else float(scale))


@dataclass(frozen=True)
class FrameFiles:
    """The files of one frame (paths that may not exist yet: labels, sidecar)."""

    folder: Path
    prefix: str

    def _p(self, suffix: str) -> Path:
        return self.folder / f"{self.prefix}{suffix}"

    @property
    def rgb(self) -> Path | None:
        p = self._p(RGB_SUFFIX)
        return p if p.is_file() else None

    @property
    def depth(self) -> Path | None:
        return next((p for p in map(self._p, DEPTH_SUFFIXES) if p.is_file()), None)

    @property
    def camera(self) -> Path | None:
        """``<prefix>_camera.json``, else the folder's ``camera.json`` (None: neither)."""
        return next((p for p in (self._p("_camera.json"), self.folder / "camera.json")
                     if p.is_file()), None)

    @property
    def grasps(self) -> Path:
        return self._p("_grasps.txt")

    @property
    def failed(self) -> Path:
        return self._p("_failed.txt")

    @property
    def sidecar(self) -> Path:
        return self._p("_labels.json")

    @property
    def name(self) -> str:
        return self.prefix

    def intrinsics(self) -> tuple[CameraIntrinsics | None, float | None]:
        cam = self.camera
        return (None, None) if cam is None else read_camera_json(cam)

    def read(self) -> tuple[np.ndarray | None, np.ndarray | None, CameraIntrinsics | None]:
        """(rgb H×W×3 uint8 or None, depth H×W float32 m with NaN holes or None,
        intrinsics or None); FileError/DatasetError naming the file."""
        intr, scale = self.intrinsics()
        rgb = io.read_rgb(self.rgb) if self.rgb is not None else None
        depth = None
        if self.depth is not None:
            depth = io.read_depth(self.depth, depth_scale=DEFAULT_DEPTH_SCALE if scale is None
                                  else scale)  # float depth is metres whatever the scale
        if rgb is None and depth is None:
            raise DatasetError(f"frame {self.folder / self.prefix}: neither {RGB_SUFFIX} nor "
                               f"a depth file ({', '.join(DEPTH_SUFFIXES)})")
        if rgb is not None and depth is not None and rgb.shape[:2] != depth.shape:
            raise DatasetError(f"{self.rgb} is {rgb.shape[1]}×{rgb.shape[0]} but "
                               f"{self.depth} is {depth.shape[1]}×{depth.shape[0]}")
        return rgb, depth, intr

    def shape(self) -> tuple[int, int]:
        """(H, W) from the image headers."""
        path = self.rgb or self.depth
        if path is None:
            raise DatasetError(f"frame {self.folder / self.prefix} has no image")
        if path.suffix == ".npy":
            try:
                return tuple(np.load(path, mmap_mode="r", allow_pickle=False).shape[:2])
            except (OSError, ValueError) as exc:
                raise io.FileError(f"cannot read depth {path}: {exc}", path) from exc
        return io.image_shape(path)

    def read_grasps(self, which: str = "grasps") -> np.ndarray:
        """Labels (N, 5) of ``grasps`` or ``failed`` (empty when the file is missing)."""
        path = self.grasps if which == "grasps" else self.failed
        if not path.is_file():
            return np.zeros((0, 5))
        grasps, _ = io.read_jacquard_grasps(path)
        return grasps

    def write_grasps(self, grasps: np.ndarray, which: str = "grasps") -> Path:
        """Write labels atomically (an empty set writes an empty file: "looked at, none")."""
        path = self.grasps if which == "grasps" else self.failed
        g = geometry.as_grasps(grasps)
        if not np.isfinite(g).all():
            raise ValueError(f"{path}: grasps must be finite")
        return atomic_write_bytes(path, geometry.format_jacquard(g).encode())

    def read_sidecar(self) -> dict[str, Any]:
        """The sidecar's object ({} when missing or damaged); DatasetError naming it when it
        is larger than :data:`egagrasp.fileio.MAX_SIDE_FILE_BYTES`."""
        if not self.sidecar.is_file():
            return {}
        try:
            text = read_text_bounded(self.sidecar, what="label sidecar")
            data = None if json_depth_error(text) else json.loads(text)
        except FileTooLargeError:
            raise
        except (OSError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}

    def write_sidecar(self, data: dict[str, Any]) -> Path:
        return atomic_write_bytes(self.sidecar, (json.dumps(data, indent=1, default=str)
                                                 + "\n").encode())


def find_frames(folder: str | os.PathLike, recursive: bool = True) -> list[FrameFiles]:
    """The frames of a frame folder (and its sub-folders), sorted by folder and prefix."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"frame folder {folder} does not exist")
    found: set[tuple[Path, str]] = set()
    for suffix in (RGB_SUFFIX, *DEPTH_SUFFIXES):
        for p in (folder.rglob if recursive else folder.glob)(f"*{suffix}"):
            if p.is_file() and not p.name.startswith("."):
                found.add((p.parent, p.name[: -len(suffix)]))
    return [FrameFiles(d, prefix) for d, prefix in sorted(found)]


def find_rgbd_pairs(folder: str | os.PathLike, what: str = "replay folder"
                    ) -> list[tuple[Path, Path]]:
    """(colour, depth) files of the frames of ``folder`` that have both, in name order: the
    older ``color*``/``depth*`` pairs where there are any (module doc), else this layout's
    frames (not those of sub-folders).  DatasetError naming ``what`` when there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{what} {folder} does not exist")
    pairs = []
    for c in sorted(folder.iterdir()):
        if not (c.name.startswith("color") and c.suffix.lower() in _LEGACY_COLOUR_EXT):
            continue
        stem = "depth" + c.stem[len("color"):]
        d = next((p for p in (folder / (stem + ext) for ext in _LEGACY_DEPTH_EXT)
                  if p.is_file()), None)
        if d is not None:
            pairs.append((c, d))
    if not pairs:
        pairs = [(f.rgb, f.depth) for f in find_frames(folder, recursive=False)
                 if f.rgb is not None and f.depth is not None]
    if not pairs:
        raise DatasetError(f"no frames in {folder}: expected <prefix>_RGB.png + "
                           "<prefix>_depth.png pairs (or an older recording's color.png + "
                           "depth.png, color_NNNNNN.png + depth_NNNNNN.png) and camera.json")
    return pairs


def frame_prefix(index: int) -> str:
    """The prefix of frame number ``index``: ``frame_NNNNNN``."""
    return f"frame_{int(index):06d}"


def next_index(folder: str | os.PathLike) -> int:
    """The number after the highest ``frame_NNNNNN`` in ``folder`` (0 when none)."""
    folder = Path(folder)
    n = -1
    if folder.is_dir():
        for f in find_frames(folder, recursive=False):
            m = _PREFIX.match(f.prefix)
            if m:
                n = max(n, int(m.group(1)))
    return n + 1


def next_prefix(folder: str | os.PathLike) -> str:
    """``frame_NNNNNN`` after the highest one in ``folder`` (``frame_000000`` when none)."""
    return frame_prefix(next_index(folder))


def read_frame(rgb_path: str | os.PathLike | None, depth_path: str | os.PathLike | None,
               camera_json: str | os.PathLike | None = None
               ) -> tuple[np.ndarray | None, np.ndarray | None, dict[str, Any] | None]:
    """Read one RGB-D frame from files → (rgb, depth_m, intrinsics), with the frame checks
    every entry point shares (``predict``, replay, ``capture``).

    Args:
        rgb_path: PNG/JPEG colour image (None: no RGB).
        depth_path: float TIFF/``.npy`` in metres, or integer (uint16) PNG/TIFF/``.npy`` in
            units of the camera file's ``depth_scale`` (without one
            :data:`DEFAULT_DEPTH_SCALE`: millimetres).  None: no depth.
        camera_json: intrinsics JSON (``fx, fy, cx, cy`` px, optional ``width``, ``height``,
            ``depth_scale``); returned as a dict, None when not given.

    Returns:
        rgb H×W×3 uint8 (RGB order) or None; depth H×W float32 metres with holes (0, negative,
        non-finite) as NaN, or None; the intrinsics dict or None.

    Raises:
        DatasetError: a file is missing or unreadable, or the sizes disagree (the message
            names the file; no ``reason``: the reader's refusal, not a check's);
            :class:`~egagrasp.data.checks.InputError` (a DatasetError) for the frame checks
            every entry point shares: 8-bit or millimetre depth, no valid depth pixel,
            intrinsics implausible for the image (principal point outside it, focal lengths
            outside 0.2–5× its longer side).
    """
    camera = read_camera_dict(camera_json) if camera_json is not None else None
    try:
        rgb = io.read_rgb(rgb_path, what="RGB image") if rgb_path is not None else None
        raw = io.read_depth_array(depth_path) if depth_path is not None else None
    except io.FileError as exc:  # the reader's refusal (a DatasetError) with its words
        raise DatasetError(str(exc)) from None
    depth = None
    if raw is not None:
        path = Path(depth_path)
        # the checks every entry point shares (egagrasp.data.checks): 16-bit or float,
        # metres, a valid pixel, a plausible median
        scale = None if raw.dtype.kind == "f" else \
            (camera or {}).get("depth_scale") or DEFAULT_DEPTH_SCALE
        where = f"depth_scale of camera file {camera_json}" if camera_json is not None else \
            f"depth_scale (default {DEFAULT_DEPTH_SCALE:g})"
        depth = checks.depth_to_metres(raw, scale, f"depth image {path}", scale_name=where,
                                       path=path, scale_range=(0.0, 10.0))
        depth = checks.check_depth(depth, f"depth image {path}", path=path, fix=(
            "write float depth in metres, or a 16-bit PNG in units of camera.json's "
            "depth_scale"))
    if rgb is not None and depth is not None and rgb.shape[:2] != depth.shape:
        raise DatasetError(f"{rgb_path} is {rgb.shape[1]}×{rgb.shape[0]} but {depth_path} is "
                           f"{depth.shape[1]}×{depth.shape[0]}: register the depth to the "
                           "colour image first")
    if camera is not None and (rgb is not None or depth is not None):  # width/height too
        h, w = rgb.shape[:2] if rgb is not None else depth.shape
        checks.check_intrinsics(camera, w, h, owner=f"camera file {camera_json}",
                                key=f"camera file {camera_json}: {{}}", path=camera_json)
    return rgb, depth, camera


def encode_png(img: np.ndarray, path: str | os.PathLike = "image") -> bytes:
    """PNG bytes of an image (OpenCV channel order), for atomic writes."""
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV failure
        raise OSError(f"cannot encode {path} as PNG")
    return buf.tobytes()


def write_frame(folder: str | os.PathLike, rgb: np.ndarray | None, depth: np.ndarray | None,
                intrinsics: CameraIntrinsics, prefix: str | None = None,
                depth_scale: float = DEFAULT_DEPTH_SCALE) -> FrameFiles:
    """Write one frame in the layout above, atomically; returns its files.

    ``depth`` is float metres (NaN/0 = no reading), stored as uint16 ``depth / depth_scale``
    (readings beyond 65535 units become holes, not a clipped false distance).  The folder's
    ``camera.json`` is written with the first frame; a frame whose intrinsics differ gets its
    own ``<prefix>_camera.json``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if rgb is None and depth is None:
        raise ValueError("write_frame needs rgb or depth")
    shape = (rgb if rgb is not None else depth).shape[:2]
    if (intrinsics.height, intrinsics.width) != tuple(shape):
        raise ValueError(f"intrinsics are for {intrinsics.width}×{intrinsics.height}, the "
                         f"frame is {shape[1]}×{shape[0]}")
    prefix = prefix or next_prefix(folder)
    ff = FrameFiles(folder, prefix)
    cam = folder / "camera.json"
    record = {**intrinsics.to_dict(), "depth_scale": depth_scale,
              "depth_units": "<prefix>_depth.png is uint16; metres = value * depth_scale; "
                             "0 = no reading"}
    if not cam.is_file():
        atomic_write_bytes(cam, (json.dumps(record, indent=2) + "\n").encode())
    else:
        have, have_scale = read_camera_json(cam)
        if have != intrinsics or (have_scale or DEFAULT_DEPTH_SCALE) != depth_scale:
            atomic_write_bytes(ff._p("_camera.json"),
                               (json.dumps(record, indent=2) + "\n").encode())
    if rgb is not None:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be H×W×3 uint8, got {rgb.shape} {rgb.dtype}")
        atomic_write_bytes(ff._p(RGB_SUFFIX), encode_png(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                                                   ff._p(RGB_SUFFIX)))
    if depth is not None:
        if np.shape(depth) != tuple(shape):
            raise ValueError(f"depth is {np.shape(depth)}, the colour image {tuple(shape)}")
        atomic_write_bytes(ff._p("_depth.png"),
                           encode_depth_png(depth, depth_scale, ff._p("_depth.png")))
    return ff


def encode_depth_png(depth: np.ndarray, depth_scale: float,
                     path: str | os.PathLike = "depth") -> bytes:
    """PNG bytes of H×W float metres (NaN/0 = no reading) as uint16 ``depth / depth_scale``.

    Readings beyond 65535 units become holes (0), not a clipped false distance; the
    rounding error is at most ``depth_scale / 2``."""
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"{path}: depth must be H×W, got shape {d.shape}")
    with np.errstate(invalid="ignore"):
        units = np.where(np.isfinite(d) & (d > 0), np.round(d / depth_scale), 0)
    units[units > 65535] = 0
    return encode_png(units.astype(np.uint16), path)
