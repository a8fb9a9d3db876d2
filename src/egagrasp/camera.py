"""Pinhole camera model and image grasp → 3-D gripper pose (no simulator, no camera driver).

Shared by the simulation (:mod:`egagrasp.sim`) and the real RealSense path: only where the
depth image and ``T_base_camera`` come from differs.

Frames and conventions
----------------------
* Camera frame: OpenCV's — x right, y down, z forward (along the optical axis), metres.
* Pixels: ``u`` = column, ``v`` = row, the *centre* of pixel (i, j) is at integer (u=j, v=i)
  (OpenCV); ``u = fx·x/z + cx``, ``v = fy·y/z + cy``.
* Depth images hold z (distance along the optical axis, metres), not the range along the ray;
  holes are NaN or 0.
* Transforms are 4×4 homogeneous matrices named ``T_<to>_<from>``: ``p_base = T_base_camera @
  p_camera``.
* Gripper frame (``R_base_gripper`` columns): x = closing direction (the line through both
  fingers), z = approach direction (from the palm towards the fingertips), y = z × x.
* Image grasps follow :mod:`egagrasp.grasp.geometry`: ``x, y, angle, opening, jaw`` in pixels,
  angle counter-clockwise as seen in the image, opening axis ``(cos a, -sin a)`` in (u, v).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from egagrasp.errors import DatasetError, EgaGraspError
from egagrasp.fileio import FileTooLargeError, json_depth_error, read_text_bounded
from egagrasp.grasp import geometry

Approach = Literal["camera", "vertical"]

__all__ = [
    "CameraIntrinsics", "GraspPose", "NoDepthError", "deproject", "project", "robust_depth",
    "grasp_to_pose", "pose_to_pixel", "look_at", "camera_pose", "transform_points",
    "invert_transform",
]


class NoDepthError(EgaGraspError, ValueError):
    """No valid depth reading at (or around) a grasp's pixel."""


# ------------------------------------------------------------------------------ intrinsics


def _json_kind(value: object) -> str:
    """The JSON name of a parsed value's type (list → array)."""
    return {list: "array", str: "string", bool: "boolean", type(None): "null"}.get(
        type(value), "number")


def _finite_number(value: object) -> bool:
    """A JSON number (not a boolean) that is finite as a float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:  # an integer beyond the float range
        return False


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an image of ``width`` × ``height`` pixels (focal lengths and
    principal point in pixels, OpenCV pixel-centre convention)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}×{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    @property
    def K(self) -> np.ndarray:
        """3×3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the images these intrinsics describe."""
        return (self.height, self.width)

    def fov_y(self) -> float:
        """Vertical field of view (rad)."""
        return 2.0 * float(np.arctan2(self.height / 2.0, self.fy))

    @classmethod
    def from_fov(cls, width: int, height: int, fov_y_deg: float) -> CameraIntrinsics:
        """Square pixels, principal point at the image centre, vertical FOV in degrees."""
        f = (height / 2.0) / np.tan(np.deg2rad(fov_y_deg) / 2.0)
        return cls(int(width), int(height), float(f), float(f), (width - 1) / 2.0,
                   (height - 1) / 2.0)

    @classmethod
    def from_dict(cls, d: dict) -> CameraIntrinsics:
        missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in d]
        if missing:
            raise ValueError(f"camera intrinsics lack {missing} (need width, height, fx, fy, "
                             "cx, cy in pixels)")
        return cls(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]),
                   float(d["cx"]), float(d["cy"]))

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> CameraIntrinsics:
        """Read a camera JSON (``width, height, fx, fy, cx, cy``; other keys such as
        ``depth_scale`` are ignored), the format of ``scenes/tabletop_rgbd/camera.json``.

        The file is read with the bound of every sidecar reader
        (:data:`egagrasp.fileio.MAX_SIDE_FILE_BYTES`, nesting at most
        :data:`egagrasp.fileio.MAX_JSON_DEPTH` levels); it must hold one JSON object whose
        six values are finite numbers (``width``/``height`` positive integers).  Whether
        the values are plausible for the image is :func:`egagrasp.data.checks.
        check_intrinsics`'s to say (this low module knows no image).

        Raises:
            DatasetError: (a ValueError) naming the file and, where one is at fault, the
                key; :class:`~egagrasp.fileio.FileTooLargeError` for a file over the bound.
        """
        path = Path(path)
        try:
            text = read_text_bounded(path, what="camera file")
        except FileTooLargeError:
            raise
        except FileNotFoundError:
            raise DatasetError(f"cannot read camera file {path}: no such file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise DatasetError(f"cannot read camera file {path}: {exc}") from None
        why = json_depth_error(text)
        if why:
            raise DatasetError(f"cannot read camera file {path}: {why}")
        try:
            data = json.loads(text)
        except (ValueError, RecursionError) as exc:
            raise DatasetError(f"cannot read camera file {path}: not JSON ({exc})") from None
        if not isinstance(data, dict):
            raise DatasetError(f"camera file {path} must hold a JSON object {{width, height, "
                               f"fx, fy, cx, cy}} (pixels), got a JSON {_json_kind(data)}: it "
                               "lacks the intrinsics")
        missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in data]
        if missing:
            raise DatasetError(f"camera file {path} lacks intrinsics {missing} (needs width, "
                               "height, fx, fy, cx, cy in pixels)")
        for k in ("width", "height", "fx", "fy", "cx", "cy"):
            v = data[k]
            if not _finite_number(v):
                raise DatasetError(f"camera file {path}: {k} must be a finite number "
                                   f"(pixels), got {v!r}")
            if k in ("width", "height") and not (v > 0 and float(v).is_integer()):
                raise DatasetError(f"camera file {path}: {k} must be a positive whole number "
                                   f"of pixels, got {v!r}")
        try:
            return cls.from_dict(data)
        except (TypeError, ValueError, OverflowError) as exc:
            raise DatasetError(f"camera file {path}: {exc}") from None

    def to_json(self, path: str | os.PathLike, **extra) -> Path:
        """Write the intrinsics (plus ``extra`` keys, e.g. ``depth_scale=0.001``) as JSON."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({**self.to_dict(), **extra}, indent=2) + "\n")
        return path

    def scaled(self, sx: float, sy: float | None = None) -> CameraIntrinsics:
        """Intrinsics of the image resized by ``sx`` (and ``sy``, default ``sx``); the image
        size becomes round(width·sx) × round(height·sy)."""
        sy = sx if sy is None else sy
        # pixel centres: u' + 0.5 = (u + 0.5)·s
        return CameraIntrinsics(int(round(self.width * sx)), int(round(self.height * sy)),
                                self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                                (self.cy + 0.5) * sy - 0.5)

    def resized(self, width: int, height: int) -> CameraIntrinsics:
        """Intrinsics of the image resized to exactly ``width`` × ``height``."""
        out = self.scaled(width / self.width, height / self.height)
        return CameraIntrinsics(int(width), int(height), out.fx, out.fy, out.cx, out.cy)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> CameraIntrinsics:
        """Intrinsics of the crop ``image[y0:y0+height, x0:x0+width]``."""
        return CameraIntrinsics(int(width), int(height), self.fx, self.fy, self.cx - x0,
                                self.cy - y0)


# ----------------------------------------------------------------------- projection, frames


def deproject(u, v, depth, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Pixels (u, v) with z-depth (m) → points in the camera frame, shape (…, 3)."""
    u, v, z = np.broadcast_arrays(np.asarray(u, dtype=np.float64),
                                  np.asarray(v, dtype=np.float64),
                                  np.asarray(depth, dtype=np.float64))
    k = intrinsics
    return np.stack([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z], axis=-1)


def project(p_camera, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Points (…, 3) in the camera frame → pixels (u, v), each of shape (…)."""
    p = np.asarray(p_camera, dtype=np.float64)
    if p.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {p.shape}")
    k = intrinsics
    with np.errstate(divide="ignore", invalid="ignore"):
        return k.fx * p[..., 0] / p[..., 2] + k.cx, k.fy * p[..., 1] / p[..., 2] + k.cy


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply a 4×4 transform to points (…, 3)."""
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 transform."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """``T_world_camera`` of a camera at ``eye`` looking at ``target`` (OpenCV frame: z
    forward, image up ≈ ``up``)."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: the up vector is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def camera_pose(distance: float = 0.8, tilt_deg: float = 0.0, azimuth_deg: float = 0.0,
                target=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``T_world_camera`` of a camera ``distance`` m from ``target``, tilted ``tilt_deg`` from
    the vertical (0 = straight down, as in the paper: a RealSense 0.8 m above the table).

    ``azimuth_deg`` = 0 puts a tilted camera on the −y side looking towards +y; the image's up
    direction points away from the camera along the table (+y for an untilted camera, so the
    image shows world +x to the right and +y up).
    """
    t, a = np.deg2rad(tilt_deg), np.deg2rad(azimuth_deg)
    target = np.asarray(target, dtype=np.float64)
    eye = target + distance * np.array([np.sin(t) * np.sin(a), -np.sin(t) * np.cos(a),
                                        np.cos(t)])
    return look_at(eye, target, up=(-np.sin(a), np.cos(a), 0.0))


# -------------------------------------------------------------------------------- depth


def robust_depth(depth: np.ndarray, u: float, v: float, radius: int = 3) -> float | None:
    """Depth (m) at pixel (u, v) (rounded to the nearest pixel); when that pixel is a hole (NaN,
    ≤ 0 or outside the image) the median of the valid pixels within ``radius`` (a square
    window); None when none is valid."""
    d = np.asarray(depth)
    h, w = d.shape[:2]
    c, r = int(round(float(u))), int(round(float(v)))
    if 0 <= r < h and 0 <= c < w:
        z = float(d[r, c])
        if np.isfinite(z) and z > 0:
            return z
    r0, r1 = max(r - radius, 0), min(r + radius + 1, h)
    c0, c1 = max(c - radius, 0), min(c + radius + 1, w)
    if r0 >= r1 or c0 >= c1:
        return None
    win = np.asarray(d[r0:r1, c0:c1], dtype=np.float64)
    ok = np.isfinite(win) & (win > 0)
    if not ok.any():
        return None
    return float(np.median(win[ok]))


# ---------------------------------------------------------------------------- grasp poses


@dataclass(frozen=True)
class GraspPose:
    """A parallel-jaw grasp in 3-D.

    Attributes:
        p_base: (3,) grasp centre in the base frame (m): the deprojected grasp pixel, i.e. the
            visible surface at the grasp centre (an executor decides how deep to go from it).
        R_base_gripper: (3, 3) gripper orientation (x closing, z approach; module doc).
        yaw: rotation (rad) about the base z axis of the closing direction projected onto the
            base xy-plane, in [-π/2, π/2).
        width_m: metric opening (m): the distance between the deprojected ends of the opening
            axis.
        p_camera: (3,) grasp centre in the camera frame.
        pixel: (2,) grasp centre (u, v) in pixels.
        depth: z-depth (m) used for the grasp.
        grasp: (5,) the image grasp it came from.
    """

    p_base: np.ndarray
    R_base_gripper: np.ndarray
    yaw: float
    width_m: float
    p_camera: np.ndarray
    pixel: np.ndarray
    depth: float
    grasp: np.ndarray

    @property
    def T_base_gripper(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R_base_gripper
        T[:3, 3] = self.p_base
        return T

    @property
    def closing(self) -> np.ndarray:
        """(3,) closing direction in the base frame."""
        return self.R_base_gripper[:, 0]

    @property
    def approach(self) -> np.ndarray:
        """(3,) approach direction in the base frame (palm → fingertips)."""
        return self.R_base_gripper[:, 2]

    def to_dict(self) -> dict:
        return {"p_base": self.p_base.tolist(), "R_base_gripper": self.R_base_gripper.tolist(),
                "yaw": self.yaw, "width_m": self.width_m, "p_camera": self.p_camera.tolist(),
                "pixel": self.pixel.tolist(), "depth": self.depth, "grasp": self.grasp.tolist()}


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise ValueError("degenerate direction (zero length)")
    return v / n


def gripper_rotation(closing: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """``R_base_gripper`` from a closing and an approach direction: the closing direction is
    made orthogonal to the approach (Gram–Schmidt) and y = z × x."""
    z = _unit(np.asarray(approach, dtype=np.float64))
    c = np.asarray(closing, dtype=np.float64)
    x = c - (c @ z) * z
    if np.linalg.norm(x) < 1e-9:  # closing along the approach: pick any perpendicular
        x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x = _unit(x)
    return np.column_stack([x, np.cross(z, x), z])


def _closing_axis(p: np.ndarray, ends: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, float]:
    """Closing direction and width (camera frame) of a grasp at ``p`` approached along ``a``.

    The image opening axis and the camera centre span a plane Π; the fingers must lie in Π to
    appear on that axis, so the closing direction is Π ∩ (plane ⟂ ``a``): x = n_Π × a.  The
    fingers sit where the rays through the two axis ends meet the line p + t·x, so the grasp
    projects back onto exactly the same pixels.  With the camera looking straight down at a
    horizontal grasp this is the two ends deprojected at the grasp depth; with ``vertical``
    approach it is exact for a horizontal grasp seen by a tilted camera.  Degenerate views
    fall back to the ends deprojected at the grasp depth.
    """
    chord = ends[1] - ends[0]
    width0 = float(np.linalg.norm(chord))
    n = np.cross(ends[0], ends[1])
    x = np.cross(n, a)
    if width0 < 1e-12 or np.linalg.norm(n) < 1e-12 * max(width0, 1e-12) \
            or np.linalg.norm(x) < 1e-9 * np.linalg.norm(n):
        x = chord - (chord @ a) * a if width0 > 1e-12 else np.cross(a, [0.0, 1.0, 0.0])
        return _unit(x), width0
    x = _unit(x)
    if x @ chord < 0:
        x = -x
    ts = []
    for e in ends:  # solve s·e = p + t·x (coplanar lines) in least squares
        A = np.column_stack([e, -x])
        (s, t), *_ = np.linalg.lstsq(A, p, rcond=None)
        if not (s > 0 and np.isfinite(t)):
            return _unit(chord - (chord @ a) * a), width0
        ts.append(t)
    width = float(ts[1] - ts[0])
    if not (0 < width < 10 * width0 + 1e-9):  # grazing rays: keep the plain estimate
        return x, width0
    return x, width


def grasp_to_pose(grasp, depth, intrinsics: CameraIntrinsics, T_base_camera=None,
                  approach: Approach = "camera", radius: int = 3) -> GraspPose:
    """An image grasp (5,) ``x, y, angle, opening, jaw`` (pixels) → a 3-D :class:`GraspPose`.

    Args:
        grasp: (5,) grasp in the pixels of the image ``intrinsics`` describe.
        depth: H×W z-depth map (m; holes NaN/0, read with :func:`robust_depth`) or the grasp's
            depth as a number.
        intrinsics: the image's intrinsics.
        T_base_camera: 4×4 camera pose in the base (robot or world) frame; default identity.
        approach: ``camera`` = the gripper approaches along the camera ray through the grasp
            pixel; ``vertical`` = straight down the base −z axis.
        radius: hole-filling window of :func:`robust_depth` (px).

    Both ends of the opening axis are deprojected at the grasp depth, so the metric width and
    the 3-D closing direction are right for any camera orientation (the camera need not look
    straight down).

    Raises:
        NoDepthError: no valid depth at or around the grasp pixel.
    """
    g = geometry.as_grasps(grasp)[0]
    T = np.eye(4) if T_base_camera is None else np.asarray(T_base_camera, dtype=np.float64)
    u, v = float(g[geometry.X]), float(g[geometry.Y])
    if np.ndim(depth) == 0:
        z = float(depth)
        z = z if np.isfinite(z) and z > 0 else None
    else:
        z = robust_depth(depth, u, v, radius)
    if z is None:
        raise NoDepthError(f"no valid depth at or within {radius} px of pixel ({u:.1f}, {v:.1f})")
    axis = geometry.opening_axis(g[geometry.ANGLE])
    half = g[geometry.OPENING] / 2.0
    ends = deproject(np.array([u - half * axis[0], u + half * axis[0]]),
                     np.array([v - half * axis[1], v + half * axis[1]]), z, intrinsics)
    p_camera = deproject(u, v, z, intrinsics)
    R = T[:3, :3]
    p_base = R @ p_camera + T[:3, 3]
    if approach == "camera":
        a_camera = _unit(p_camera)
    elif approach == "vertical":
        a_camera = R.T @ np.array([0.0, 0.0, -1.0])
    else:
        raise ValueError(f"approach must be 'camera' or 'vertical', got {approach!r}")
    x_camera, width = _closing_axis(p_camera, ends, a_camera)
    Rg = gripper_rotation(R @ x_camera, R @ a_camera)
    x = Rg[:, 0]
    yaw = float(geometry.wrap_angle(np.arctan2(x[1], x[0]))) if np.hypot(x[0], x[1]) > 1e-9 \
        else 0.0
    return GraspPose(p_base=p_base, R_base_gripper=Rg, yaw=yaw, width_m=width,
                     p_camera=p_camera, pixel=np.array([u, v]), depth=z, grasp=g.copy())


def pose_to_pixel(p_base, R_base_gripper, width_m: float, intrinsics: CameraIntrinsics,
                  T_base_camera=None, jaw: float | None = None) -> np.ndarray:
    """A 3-D grasp → image grasp (5,) ``x, y, angle, opening, jaw`` (the inverse of
    :func:`grasp_to_pose`): the centre and both finger positions (centre ± closing·width/2)
    are projected into the image.  ``jaw`` (px) defaults to half the opening."""
    T = np.eye(4) if T_base_camera is None else np.asarray(T_base_camera, dtype=np.float64)
    T_camera_base = invert_transform(T)
    p = np.asarray(p_base, dtype=np.float64)
    x = np.asarray(R_base_gripper, dtype=np.float64)[:, 0]
    pts = transform_points(T_camera_base, np.stack([p, p - x * width_m / 2, p + x * width_m / 2]))
    u, v = project(pts, intrinsics)
    du, dv = u[2] - u[1], v[2] - v[1]
    opening = float(np.hypot(du, dv))
    angle = float(geometry.wrap_angle(np.arctan2(-dv, du)))
    return np.array([u[0], v[0], angle, opening, opening / 2 if jaw is None else float(jaw)])
