"""Recorded RGB-D frames as a :class:`~egagrasp.hardware.protocols.Camera`, and the recorder.

A replay folder is a frame folder (:mod:`egagrasp.data.frames`: ``camera.json``,
``<prefix>_RGB.png``, ``<prefix>_depth.png``; what ``egagrasp capture`` and :func:`record`
write) or an older recording (``color.png``/``depth.png``, ``color_NNNNNN.png``/
``depth_NNNNNN.png``: the layout of ``shared/data/scenes/tabletop_rgbd``), and optionally::

    workspace_mask.png     non-zero where grasps are allowed

Depth is a uint16 PNG/TIFF in ``depth_scale`` units (default 0.001: millimetres, 0 = no
reading) or a float TIFF in metres.  Files are listed, read and written by
:mod:`egagrasp.data.frames` (imported lazily: it imports torch with ``egagrasp.data``).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np

from egagrasp.camera import CameraIntrinsics
from egagrasp.errors import DatasetError

from .protocols import Camera, Frame, make_frame

__all__ = ["ReplayCamera", "find_frames", "read_workspace_mask", "record", "save_frame"]

def find_frames(folder: str | os.PathLike) -> list[tuple[Path, Path]]:
    """(colour, depth) file pairs of a replay folder, in name order
    (:func:`egagrasp.data.frames.find_rgbd_pairs`)."""
    from egagrasp.data.frames import find_rgbd_pairs

    return find_rgbd_pairs(folder, what="replay folder")


def read_workspace_mask(path: str | os.PathLike, shape: tuple[int, int] | None = None
                        ) -> np.ndarray:
    """A workspace mask image → bool H×W (True where grasps are allowed)."""
    path = Path(path)
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise DatasetError(f"cannot read workspace mask {path}")
    if shape is not None and m.shape != tuple(shape):
        raise DatasetError(f"workspace mask {path} is {m.shape[1]}×{m.shape[0]}, the frames "
                           f"are {shape[1]}×{shape[0]}")
    return m > 0


class ReplayCamera:
    """Frames from a replay folder (module doc), one per :meth:`read`.

    Args:
        folder: the replay folder.
        loop: start again after the last frame (else :meth:`read` raises ``StopIteration``).
    """

    def __init__(self, folder: str | os.PathLike, loop: bool = True) -> None:
        self.folder = Path(folder)
        self.pairs = find_frames(self.folder)
        cam_path = self.folder / "camera.json"
        if not cam_path.is_file():
            if cam_path.exists():  # a folder, or a link to a device such as /dev/zero
                raise DatasetError(f"camera file {cam_path} is not a regular file: a replay "
                                   "folder needs the intrinsics as JSON (fx, fy, cx, cy, "
                                   "width, height, depth_scale)")
            raise DatasetError(f"{cam_path} not found: a replay folder needs the intrinsics "
                               "(fx, fy, cx, cy, width, height, depth_scale)")
        self._camera_json = cam_path
        from egagrasp.data.checks import check_intrinsics
        from egagrasp.data.frames import read_camera_dict

        # a JSON object with fx, fy, cx, cy — read with the bound of every reader (at most
        # MAX_SIDE_FILE_BYTES, nesting at most MAX_JSON_DEPTH levels) — or DatasetError
        # naming the file
        raw = read_camera_dict(cam_path)
        size = (raw.get("width"), raw.get("height"))
        if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size):
            img = cv2.imread(str(self.pairs[0][0]), cv2.IMREAD_UNCHANGED)  # the first image's
            if img is None:
                raise DatasetError(f"cannot read {self.pairs[0][0]}: not an image OpenCV can "
                                   f"decode (and {cam_path} gives no width and height)")
            size = (img.shape[1], img.shape[0])
        # plausible for that size (egagrasp.data.checks, as every entry point); every frame
        # read is checked against its own size by read_frame (a frame of another size is
        # refused and counted there, not here)
        self._intrinsics = check_intrinsics(raw, *size, owner=f"camera file {cam_path}",
                                            key=f"camera file {cam_path}: {{}}", path=cam_path)
        self.loop = loop
        self.index = 0
        mask = self.folder / "workspace_mask.png"
        self.workspace_mask = read_workspace_mask(mask, self._intrinsics.shape) \
            if mask.is_file() else None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    def __len__(self) -> int:
        return len(self.pairs)

    def read(self) -> Frame:
        if self.index >= len(self.pairs):
            if not self.loop:
                raise StopIteration(f"replay {self.folder}: all {len(self.pairs)} frames read")
            self.index = 0
        color, depth_path = self.pairs[self.index]
        self.index += 1
        from egagrasp.data.frames import read_frame

        rgb, depth, _ = read_frame(color, depth_path, self._camera_json)
        return make_frame(rgb, depth, self._intrinsics, timestamp=time.time(),
                          source=str(color), depth_source=str(depth_path))

    def close(self) -> None:
        pass


def save_frame(frame: Frame, folder: str | os.PathLike, index: int | None = None,
               depth_scale: float = 0.001) -> tuple[Path | None, Path]:
    """Write a frame into the frame folder ``folder``
    (:func:`egagrasp.data.frames.write_frame`: ``frame_NNNNNN_RGB.png``, uint16
    ``frame_NNNNNN_depth.png`` in ``depth_scale`` units, 0 = hole, and ``camera.json``);
    ``index`` is its number (default: after the highest one there).  Returns the (colour,
    depth) paths (colour None for a frame without one)."""
    from egagrasp.data.frames import frame_prefix, write_frame

    ff = write_frame(folder, frame.rgb, frame.depth, frame.intrinsics,
                     prefix=None if index is None else frame_prefix(index),
                     depth_scale=depth_scale)
    return ff.rgb, ff.depth


def record(camera: Camera, folder: str | os.PathLike, count: int = 1,
           depth_scale: float = 0.001) -> Path:
    """Record ``count`` frames of ``camera`` into the frame folder ``folder``, numbered after
    the frames already there (``egagrasp capture`` does the same with the input checks)."""
    for _ in range(int(count)):
        save_frame(camera.read(), folder, depth_scale=depth_scale)
    return Path(folder)
