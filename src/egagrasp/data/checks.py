"""The input checks of every entry point: one camera frame, and grasps in its pixels.

``serve``, ``predict``, ``capture``, ``run --camera replay:DIR``, ``data from-runs``,
``evaluate`` and ``train`` read the same kinds of input — a depth image, a colour image,
pinhole intrinsics, image grasps — from a request, a file or a robot log.  They check them
here, so a frame one of them refuses is refused by all of them, in the same words:

* **intrinsics** (:func:`check_intrinsics`): fx, fy, cx, cy finite numbers (not booleans or
  strings); a declared ``width``/``height`` equal to the image's; the principal point inside
  the image (−0.5 … size − 0.5, pixel centres); fx and fy within :data:`FOCAL_RANGE` × the
  longer image side (0.2–5×: a horizontal field of view from about 136° down to 11°).
* **depth units** (:func:`depth_to_metres`): float depth is metres; integer depth is device
  units × a scale (metres per unit) and must be at least 16-bit — an 8-bit image holds
  0–255 units, 25.5 cm at most in millimetres: a picture of depth, not a measurement.
* **depth values** (:func:`check_depth`): at least one valid pixel (finite, > 0); the median
  of the valid pixels within the plausible range (any camera: :data:`DEPTH_RANGE_M`); a
  median above :data:`MILLIMETRE_MEDIAN` is said to look like millimetres; nothing above
  :data:`MAX_DEPTH_M`.
* **sizes** (:func:`check_frame`): colour H×W×3 uint8, depth H×W, both of one size, and the
  size the intrinsics describe.
* **grasps** (:func:`grasp_reasons`, :func:`check_grasp`): ``x, y, angle, opening, jaw``
  finite; opening and jaw > 0 and at most :data:`MAX_GRASP_DIAGONALS` image diagonals; the
  centre at most :data:`GRASP_MARGIN` of the image's width/height outside it.  The reasons
  are the dataset label reasons of :mod:`egagrasp.data.io` (``nan_label``,
  ``degenerate_label``, ``oversized_label``, ``outside_image``).
* **something to grasp** (:func:`object_above_support`): at least
  :data:`OBJECT_MIN_AREA_M2` (5 cm²: 80 pixels of the 2.5 mm top-down view) of the view more
  than :data:`OBJECT_MIN_HEIGHT_M` (1 cm) above the fitted support, after a
  :data:`OBJECT_FILTER_M` (1.5 cm) median filter so that depth-noise speckle does not count.
  A smooth table with nothing on it — flat, tilted or bent — has no grasp, whatever a network
  scores on it.  Measured (top-down view, local ground): the smallest real sample object
  (Jacquard) covers 70 cm², the tabletop scene 1131 cm², Cornell ≥ 4100 cm²; the simulator's
  smallest objects 20 cm² (a 1-cm phone 30 cm²); empty simulated tables at 0.8 m and a
  synthetic tilted plane with 2 mm noise 0 cm².

Every refusal is an :class:`InputError` (a :class:`~egagrasp.errors.DatasetError`) whose
message names the file or field and says what was expected; ``reason`` is what datasets,
``evaluate``, ``capture`` and ``data from-runs`` count a skipped frame as.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from egagrasp.camera import CameraIntrinsics
from egagrasp.errors import DatasetError

__all__ = [
    "DEPTH_RANGE_M", "FOCAL_RANGE", "GRASP_MARGIN", "GRASP_REASONS", "InputError",
    "MAX_DEPTH_M", "MAX_GRASP_DIAGONALS", "MILLIMETRE_MEDIAN", "OBJECT_FILTER_M",
    "OBJECT_MIN_AREA_M2", "OBJECT_MIN_HEIGHT_M", "SupportCheck", "check_depth", "check_frame",
    "check_grasp", "check_intrinsics", "depth_to_metres", "grasp_reasons",
    "object_above_support",
]

#: allowed fx, fy as multiples of the longer image side
FOCAL_RANGE = (0.2, 5.0)
#: where the median of a frame's valid depth pixels may lie (m) when nothing narrower is
#: known about the camera (datasets give their own: Cornell and Jacquard 0.2–3 m)
DEPTH_RANGE_M = (0.02, 20.0)
#: a median above this (in "metres") is depth in millimetres
MILLIMETRE_MEDIAN = 20.0
#: depth above this many metres is absurd whatever the camera (e.g. 1e30 fill values)
MAX_DEPTH_M = 1000.0
#: a grasp whose opening or jaw exceeds this many image diagonals is ``oversized_label``
MAX_GRASP_DIAGONALS = 2.0
#: a grasp whose centre lies further outside the image than this share of its width
#: (height) is ``outside_image`` (labels may poke out a little: objects at the border)
GRASP_MARGIN = 0.1
#: why a grasp is refused, in the order they are tested
GRASP_REASONS = ("nan_label", "degenerate_label", "oversized_label", "outside_image")
#: something stands on the support where this much of the top-down view (m²) is more than
#: :data:`OBJECT_MIN_HEIGHT_M` above it, after a :data:`OBJECT_FILTER_M` median filter
OBJECT_MIN_HEIGHT_M = 0.01
OBJECT_MIN_AREA_M2 = 5e-4
OBJECT_FILTER_M = 0.015

#: integer depth types accepted (device units): 16 bits or more
_INTEGER_DEPTH = (np.uint16, np.int16, np.uint32, np.int32, np.uint64, np.int64)


class InputError(DatasetError):
    """A frame, its intrinsics or a grasp that cannot be used.

    ``path``: the file (None for a request field or an array); ``reason``: what a skipped
    frame is counted as (``depth_without_pixels``, ``depth_implausible``,
    ``intrinsics_implausible``, ``size_mismatch``, ``unreadable_file``, or a grasp reason of
    :data:`GRASP_REASONS`); ``field``: the key or argument at fault, where there is one."""

    def __init__(self, message: str, path: str | os.PathLike | None = None,
                 reason: str = "unreadable_file", field: str | None = None) -> None:
        super().__init__(message)
        self.path = None if path is None else Path(path)
        self.reason = reason
        self.field = field


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_))


# ------------------------------------------------------------------------------ intrinsics


def check_intrinsics(values: Any, width: int, height: int, *, owner: str = "intrinsics",
                     key: str = "intrinsics.{}", path: str | os.PathLike | None = None,
                     focal_range: tuple[float, float] = FOCAL_RANGE) -> CameraIntrinsics:
    """Pinhole intrinsics of a ``width`` × ``height`` image, checked (module doc).

    Args:
        values: a mapping with ``fx, fy, cx, cy`` (pixels) and optionally ``width``,
            ``height`` (other keys, e.g. ``depth_scale``, are ignored), or a
            :class:`~egagrasp.camera.CameraIntrinsics`.
        owner: what holds them, for a refusal of the whole (``camera file cam.json``).
        key: how a refusal names one of them: ``{}`` is replaced by the key
            (``intrinsics.{}`` → ``intrinsics.cx``; ``camera file cam.json: {}``).
        path: the file they came from (:attr:`InputError.path`).

    Raises:
        InputError: reason ``intrinsics_implausible`` (``size_mismatch`` for a declared size
            that is not the image's).
    """
    def name(k: str) -> str:
        return key.replace("{}", k)

    def refuse(msg: str, k: str | None = None, reason: str = "intrinsics_implausible"):
        return InputError(msg, path, reason, k)

    if isinstance(values, CameraIntrinsics):
        values = values.to_dict()
    if not isinstance(values, Mapping):
        raise refuse(f"{owner} must be an object {{fx, fy, cx, cy[, width, height]}} (pixels), "
                     f"got {type(values).__name__}")
    vals: dict[str, float] = {}
    for k in ("fx", "fy", "cx", "cy"):
        v = values.get(k)
        if isinstance(v, np.generic):  # numbers of a NumPy array (a camera matrix)
            v = v.item()
        if not _is_number(v) or not math.isfinite(float(v)):
            raise refuse(f"{name(k)} must be a number (pixels), got {v!r}", k)
        vals[k] = float(v)
    for k, actual in (("width", width), ("height", height)):
        if k in values and values[k] is not None and (
                not _is_number(values[k]) or values[k] != actual):
            raise refuse(f"{name(k)} = {values[k]!r} but the image is {width}×{height}", k,
                         "size_mismatch")
    for k, size in (("cx", width), ("cy", height)):
        if not -0.5 <= vals[k] <= size - 0.5:
            raise refuse(f"{name(k)} = {vals[k]:g} is outside the image (the principal point "
                         f"must lie in [-0.5, {size - 0.5:g}] for {width}×{height})", k)
    lo, hi = (f * max(width, height) for f in focal_range)
    for k in ("fx", "fy"):
        if not lo <= vals[k] <= hi:
            raise refuse(f"{name(k)} = {vals[k]:g} px is implausible for a {width}×{height} "
                         f"image (allowed {lo:g}–{hi:g} px: {focal_range[0]:g}–"
                         f"{focal_range[1]:g}× the longer side)", k)
    return CameraIntrinsics(int(width), int(height), **vals)


# ----------------------------------------------------------------------------------- depth


def depth_to_metres(a: np.ndarray, scale: Any = None, name: str = "depth", *,
                    scale_name: str = "depth.scale", path: str | os.PathLike | None = None,
                    scale_range: tuple[float, float] = (0.0, 1.0)) -> np.ndarray:
    """A raw depth image (H×W) → float32 metres: float is metres already (``scale`` must be
    None or 1); integer is device units × ``scale`` (metres per unit, in
    (``scale_range``]) and must be 16-bit or wider.

    ``name`` names the image in refusals (``depth``, ``depth d.png``); ``scale_name`` the
    scale (``depth.scale``, ``depth_scale of camera file cam.json``).

    Raises:
        InputError: reason ``depth_implausible``.
    """
    a = np.asarray(a)
    if a.dtype.kind in "ui":
        if a.dtype.type not in _INTEGER_DEPTH:
            raise InputError(f"{name}: integer depth must be 16-bit (device units), got "
                             f"{a.dtype} (8 bits hold 255 units: 25.5 cm in millimetres)",
                             path, "depth_implausible")
        if scale is None:
            raise InputError(f"{name}: integer depth needs {scale_name} (metres per unit, e.g. "
                             "0.001 for millimetres)", path, "depth_implausible")
        lo, hi = scale_range
        if not (_is_number(scale) and math.isfinite(float(scale)) and lo < scale <= hi):
            raise InputError(f"{scale_name} must be metres per unit in ({lo:g}, {hi:g}], got "
                             f"{scale!r}", path, "depth_implausible")
        return (a.astype(np.float64) * float(scale)).astype(np.float32)
    if a.dtype.kind == "f":
        if scale is not None and (not _is_number(scale) or scale != 1):
            raise InputError(f"{name}: float depth is metres: leave {scale_name} out", path,
                             "depth_implausible")
        return a.astype(np.float32)
    raise InputError(f"{name} must be uint16 or float, got {a.dtype}", path,
                     "depth_implausible")


def check_depth(depth: np.ndarray, name: str = "depth", *,
                plausible: tuple[float, float] = DEPTH_RANGE_M,
                path: str | os.PathLike | None = None, negative: str = "holes",
                fix: str = "divide by 1000, or store it as a 16-bit PNG with depth_scale "
                           "0.001") -> np.ndarray:
    """``depth`` (H×W float metres) as float32 with its holes (0, NaN, ±inf and — with
    ``negative='holes'`` — negative values) set to NaN, if its values are plausible.

    ``negative='refuse'``: negative values are refused instead (a request must send holes as
    0 or NaN).  ``fix`` is what a "looks like millimetres" refusal tells the user to do.

    Raises:
        InputError: ``depth_without_pixels`` (no valid pixel) or ``depth_implausible``.
    """
    d = np.array(depth, dtype=np.float32, copy=True)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(d) & (d > 0)
        if negative == "refuse" and np.any(d[np.isfinite(d)] < 0):
            raise InputError(f"{name} has negative values (send holes as 0 or NaN)", path,
                             "depth_implausible")
    if not valid.any():
        raise InputError(f"{name} has no valid pixel (all 0/NaN)", path,
                         "depth_without_pixels")
    v = d[valid]
    median, peak = float(np.median(v)), float(v.max())
    lo, hi = plausible
    if median > MILLIMETRE_MEDIAN and peak <= 1e6:
        raise InputError(f"{name} looks like millimetres (median {median:.0f}): expected "
                         f"metres, median within {lo:g}–{hi:g} m; {fix}", path,
                         "depth_implausible")
    if not lo <= median <= hi or peak > MAX_DEPTH_M:
        raise InputError(f"{name} is implausible: median {median:.4g} m, max {peak:.4g} m "
                         f"(expected metres, median within {lo:g}–{hi:g} m, nothing above "
                         f"{MAX_DEPTH_M:g} m)", path, "depth_implausible")
    d[~valid] = np.nan
    return d


def check_frame(rgb: np.ndarray | None, depth: np.ndarray | None, intrinsics: Any = None, *,
                rgb_name: str = "rgb", depth_name: str = "depth",
                camera_name: str = "intrinsics", camera_key: str | None = None,
                path: str | os.PathLike | None = None,
                plausible: tuple[float, float] = DEPTH_RANGE_M
                ) -> tuple[np.ndarray | None, np.ndarray | None, CameraIntrinsics | None]:
    """One frame, checked as a whole: (rgb, depth float32 m with NaN holes, intrinsics).

    ``rgb`` H×W×3 uint8 or None; ``depth`` H×W float metres or None (not both None);
    ``intrinsics`` a mapping or :class:`~egagrasp.camera.CameraIntrinsics` of the frame's
    size, or None.  The names say in refusals which file or field is at fault.

    Raises:
        InputError: the first check that fails (module doc).
    """
    if rgb is None and depth is None:
        raise InputError("a frame needs rgb or depth, got neither", path, "unreadable_file")
    shape = None
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise InputError(f"{rgb_name} must be H×W×3 uint8 (0–255), got {rgb.dtype} "
                             f"{list(rgb.shape)}", path, "unreadable_file", rgb_name)
        shape = rgb.shape[:2]
    if depth is not None:
        depth = np.asarray(depth)
        if depth.ndim == 3 and depth.shape[2] == 1:
            depth = depth[:, :, 0]
        if depth.ndim != 2:
            raise InputError(f"{depth_name} must have one channel (H×W), got shape "
                             f"{list(depth.shape)}", path, "unreadable_file", depth_name)
        if depth.dtype.kind != "f":
            raise InputError(f"{depth_name} must be float metres, got {depth.dtype}", path,
                             "depth_implausible", depth_name)
        if shape is not None and depth.shape != shape:
            raise InputError(f"{rgb_name} is {shape[1]}×{shape[0]} but {depth_name} is "
                             f"{depth.shape[1]}×{depth.shape[0]}: align depth to colour",
                             path, "size_mismatch", depth_name)
        shape = depth.shape
        depth = check_depth(depth, depth_name, plausible=plausible, path=path)
    k = None
    if intrinsics is not None:
        h, w = shape
        k = check_intrinsics(intrinsics, w, h, owner=camera_name,
                             key=camera_key or f"{camera_name}.{{}}", path=path)
    return rgb, depth, k


# ---------------------------------------------------------------------------------- grasps


def grasp_reasons(grasps: Any, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Why each grasp (N, 5: ``x, y, angle, opening, jaw``, source pixels) cannot belong to
    an image of ``shape`` (H, W): an (N,) array of :data:`GRASP_REASONS` entries, ``""``
    for a good grasp.  Without ``shape`` only finiteness and positive sizes are checked."""
    g = np.asarray(grasps, dtype=np.float64)
    if g.ndim == 1:
        g = g[None]
    if g.ndim != 2 or g.shape[1] != 5:
        raise ValueError(f"grasps must have shape (N, 5), got {list(np.shape(grasps))}")
    out = np.full(len(g), "", dtype=object)
    if not len(g):
        return out
    finite = np.isfinite(g).all(axis=1)
    with np.errstate(invalid="ignore"):
        sized = (g[:, 3] > 0) & (g[:, 4] > 0)
    out[~finite] = "nan_label"
    out[finite & ~sized] = "degenerate_label"
    if shape is not None:
        h, w = shape
        limit = MAX_GRASP_DIAGONALS * math.hypot(h, w)
        with np.errstate(invalid="ignore"):
            big = (g[:, 3] > limit) | (g[:, 4] > limit)
            mx, my = GRASP_MARGIN * w, GRASP_MARGIN * h
            x, y = g[:, 0], g[:, 1]
            off = (x < -mx) | (x > w - 1 + mx) | (y < -my) | (y > h - 1 + my)
        ok = finite & sized
        out[ok & big] = "oversized_label"
        out[ok & ~big & off] = "outside_image"
    return out


_GRASP_WORDS = {
    "nan_label": "not finite",
    "degenerate_label": "no size (opening and jaw must be > 0)",
    "oversized_label": f"larger than {MAX_GRASP_DIAGONALS:g} image diagonals",
    "outside_image": f"centre more than {100 * GRASP_MARGIN:g} % of the image outside it",
}


def check_grasp(grasp: Any, shape: tuple[int, int] | None, name: str = "grasp",
                path: str | os.PathLike | None = None) -> np.ndarray:
    """One grasp (5,) ``x, y, angle, opening, jaw`` (pixels of an image of ``shape``), or
    :class:`InputError` naming it with its reason (:func:`grasp_reasons`): "NAME is not a
    valid grasp: not finite; x, y, angle, opening, jaw = …"."""
    g = np.asarray(grasp, dtype=np.float64).reshape(-1)
    if g.shape != (5,):
        raise InputError(f"{name} is not a valid grasp: need 5 numbers x, y, angle, opening, "
                         f"jaw, got {g.size}", path, "malformed_label")
    reason = grasp_reasons(g, shape)[0]
    if reason:
        size = "" if shape is None else f" (a {shape[1]}×{shape[0]} image)"
        raise InputError(f"{name} is not a valid grasp: {_GRASP_WORDS[reason]}; x, y, angle, "
                         f"opening, jaw = {', '.join(f'{v:.4g}' for v in g)}{size}", path,
                         reason)
    return g


# ---------------------------------------------------------------------- something to grasp


@dataclass(frozen=True)
class SupportCheck:
    """Whether something stands on the fitted support (:func:`object_above_support`).

    ``area_m2``: the top-down area more than ``min_height_m`` above the support;
    ``object``: ``area_m2 ≥ min_area_m2``."""

    object: bool
    area_m2: float
    min_height_m: float = OBJECT_MIN_HEIGHT_M
    min_area_m2: float = OBJECT_MIN_AREA_M2
    #: the area of the support the camera has no reading of (a hole of the depth image,
    #: :func:`object_above_support`): glass and metal show as holes, not as height
    unseen_m2: float = 0.0

    @property
    def message(self) -> str | None:
        """"no object above the support: …" (None when there is one)."""
        if self.object:
            return None
        return (f"no object above the support: {1e4 * self.area_m2:.1f} cm² of the top-down "
                f"view stands more than {100 * self.min_height_m:g} cm above the fitted "
                f"support and {1e4 * self.unseen_m2:.1f} cm² has no depth reading (need "
                f"≥ {1e4 * self.min_area_m2:g} cm² of either)")

    def to_dict(self) -> dict[str, Any]:
        return {"object": self.object, "area_cm2": round(1e4 * self.area_m2, 2),
                "unseen_cm2": round(1e4 * self.unseen_m2, 2),
                "min_height_m": self.min_height_m, "min_area_cm2": 1e4 * self.min_area_m2,
                "message": self.message}


def object_above_support(height: np.ndarray, resolution: float,
                         allowed: np.ndarray | None = None,
                         min_height: float = OBJECT_MIN_HEIGHT_M,
                         min_area: float = OBJECT_MIN_AREA_M2,
                         filter_m: float = OBJECT_FILTER_M,
                         observed: np.ndarray | None = None) -> SupportCheck:
    """Does anything stand on the support? ``height``: H×W metres above the fitted support
    (a top-down view's height map, holes filled), ``resolution`` metres per pixel,
    ``allowed``: where the camera saw and grasps may be (None = everywhere).

    The map is median-filtered over ``filter_m`` first (at least 3 pixels): an isolated
    noisy reading is no object.  (The median of an odd n×n window is above ``min_height``
    exactly where most of the window is: a box filter of the thresholded map, 50× faster.)"""
    from scipy import ndimage

    h = np.nan_to_num(np.asarray(height, dtype=np.float32), nan=0.0)
    n = max(3, int(round(filter_m / resolution)) | 1)
    share = ndimage.uniform_filter((h > min_height).astype(np.float32), size=n,
                                   mode="nearest")
    above = share > 0.5
    if allowed is not None:
        above &= np.asarray(allowed, bool)
    area = float(above.sum()) * resolution * resolution
    unseen_area = 0.0
    if observed is not None:
        # a hole of the depth image inside the seen region (``observed``: map pixels some
        # depth reading landed on) counts as something too: a depth camera sees through
        # glass and loses metal, so a transparent object rises a few mm at most where it
        # has a reading and leaves a hole where it has none (measured: the issue-24 check
        # alone refused 40 of 50 isolated glass objects in simulation).  A hole = unseen
        # pixels enclosed by seen ones (not the map's margin beyond the view), inside the
        # allowed region with its holes filled; gaps of a pixel or two between sparse
        # samples go (a morphological opening keeps larger holes at their size); then the
        # same majority filter.
        obs = np.asarray(observed, bool)
        inside = ndimage.binary_fill_holes(obs)
        if allowed is not None:
            inside &= ndimage.binary_fill_holes(np.asarray(allowed, bool))
        unseen = ndimage.binary_opening(inside & ~obs, iterations=2)
        share_u = ndimage.uniform_filter(unseen.astype(np.float32), size=n, mode="nearest")
        unseen_area = float((share_u > 0.5).sum()) * resolution * resolution
    found = area >= min_area or unseen_area >= min_area
    return SupportCheck(found, area, float(min_height), float(min_area), unseen_area)
