"""Recorded RGB-D frames as a :class:`~egagrasp.hardware.protocols.Camera`, and the recorder.

A replay folder (the layout of ``shared/data/scenes/tabletop_rgbd``)::

    camera.json            intrinsics: width, height, fx, fy, cx, cy; depth_scale (m/unit)
    color.png, depth.png   one frame, or
    color_000000.png, depth_000000.png, …   a sequence (pairs by the name after "color")
    workspace_mask.png     optional: non-zero where grasps are allowed

Depth is a uint16 PNG/TIFF in ``depth_scale`` units (default 0.001: millimetres, 0 = no
reading) or a float TIFF in metres.  :func:`record` writes this layout from any camera.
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

_COLOR_EXT = (".png", ".jpg", ".jpeg")
_DEPTH_EXT = (".png", ".tiff", ".tif")


def find_frames(folder: str | os.PathLike) -> list[tuple[Path, Path]]:
    """(colour, depth) file pairs of a replay folder, in name order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"replay folder {folder} does not exist")
    pairs = []
    for c in sorted(folder.iterdir()):
        if not (c.name.startswith("color") and c.suffix.lower() in _COLOR_EXT):
            continue
        stem = "depth" + c.stem[len("color"):]
        for ext in _DEPTH_EXT:
            d = folder / (stem + ext)
            if d.is_file():
                pairs.append((c, d))
                break
    if not pairs:  # a frame folder (egagrasp capture): <prefix>_RGB.png + <prefix>_depth.*
        from egagrasp.data.frames import find_frames as find_frame_files

        pairs = [(f.rgb, f.depth) for f in find_frame_files(folder, recursive=False)
                 if f.rgb is not None and f.depth is not None]
    if not pairs:
        raise DatasetError(f"no frames in {folder}: expected color.png + depth.png (or "
                           "color_NNNNNN.png + depth_NNNNNN.png pairs, or a captured folder's "
                           "<prefix>_RGB.png + <prefix>_depth.png) and camera.json")
    return pairs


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
        from egagrasp.engine.predict import read_frame  # (engine imports torch: lazily)

        rgb, depth, _ = read_frame(color, depth_path, self._camera_json)
        return make_frame(rgb, depth, self._intrinsics, timestamp=time.time(),
                          source=str(color), depth_source=str(depth_path))

    def close(self) -> None:
        pass


def save_frame(frame: Frame, folder: str | os.PathLike, index: int | None = None,
               depth_scale: float = 0.001) -> tuple[Path, Path]:
    """Write a frame in the replay layout (uint16 depth in ``depth_scale`` units, 0 = hole);
    writes ``camera.json`` when missing.  Returns the (colour, depth) paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    suffix = "" if index is None else f"_{index:06d}"
    if not (folder / "camera.json").is_file():
        frame.intrinsics.to_json(folder / "camera.json", depth_scale=depth_scale,
                                 depth_units="depth*.png is uint16; metres = value * "
                                             "depth_scale; 0 = no reading")
    c, d = folder / f"color{suffix}.png", folder / f"depth{suffix}.png"
    if frame.rgb is not None:
        cv2.imwrite(str(c), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    units = np.nan_to_num(frame.depth / depth_scale, nan=0.0)
    cv2.imwrite(str(d), np.clip(np.round(units), 0, 65535).astype(np.uint16))
    return c, d


def record(camera: Camera, folder: str | os.PathLike, count: int = 1,
           depth_scale: float = 0.001) -> Path:
    """Record ``count`` frames of ``camera`` into a replay folder."""
    for i in range(int(count)):
        save_frame(camera.read(), folder, i if count > 1 else None, depth_scale)
    return Path(folder)
