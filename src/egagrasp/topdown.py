"""Camera-aware input: a virtual top-down height map over the fitted support plane.

A network trained on one camera sees objects at one scale and from one direction.  To make the
input independent of the camera (its resolution, field of view, distance and tilt), every RGB-D
frame is resampled into the same *metric* view before the network sees it:

1. the depth is deprojected with the camera intrinsics (range images, as Cornell's, are turned
   into z-depth first);
2. the support plane (table, bin floor) is fitted robustly (RANSAC, then least squares on the
   inliers) — or, for a fixed camera (``table=``, :class:`PlaneCache`), the plane kept from
   an earlier frame is reused while the frame passes a cheap check against it;
3. the points are splatted orthographically onto that plane at a fixed resolution (metres per
   pixel, :data:`DEFAULT_RESOLUTION`): each map pixel keeps the *highest* point that falls in
   it (what a camera straight above would see), its height above the plane and its colour;
4. pixels no point fell into (occlusion shadows of an oblique view, depth holes) are filled
   from the nearest observed pixel — the same function at training and at run time.

A grasp found in the map (x, y, angle, opening, jaw in map pixels) is mapped back to the
original image: its rectangle, lifted to the height of the map at its centre, is projected
into the camera and converted back to the grasp convention (:meth:`TopDownView.grasps_to_source`:
the centre and the two finger points are projected, the jaw is scaled by the local
magnification across the finger axis).  Labels in source pixels (Cornell's rectangles, the simulator's) go the other way
by intersecting the rays of their centre and finger points with the plane raised to the height at their centre
(:meth:`TopDownView.grasps_from_source`).  For a given height centre and jaw round-trip
exactly; opening and angle to a second-order perspective error (the centre's projection is
not the midpoint of the projected fingers): < 1 % and < 0.5° at 55° tilt (tests/test_topdown.py).

Frames: ``p_camera`` points in the OpenCV camera frame (x right, y down, z forward), the plane
``n·p + offset = height`` with ``n`` pointing towards the camera, and plane axes ``x_v`` (the
camera's x projected onto the plane) and ``y_v = n_down × x_v`` so the map looks like the image
of a camera straight above the table with the same "up".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from egagrasp.camera import CameraIntrinsics
from egagrasp.grasp import geometry
from egagrasp.grasp.gripper import finger_clear, widen_until_clear  # re-exported
from egagrasp.table_plane import (  # the plane fit and the kept plane; public names re-exported
    PLANE_THRESHOLD,
    REUSE_MAX_DRIFT,
    REUSE_MIN_SHARE,
    REUSE_MIN_VALID,
    REUSE_SAMPLE,
    SCRATCH,
    PlaneCache,
    SupportPlane,
    _deproject_flat,
    _fit_pixels,
    _frame_z,
    _grid_terms,
    _plane_axes,
    fit_plane,
    fit_table,
)

__all__ = [
    "DEFAULT_RESOLUTION", "HEIGHT_RANGE", "PLANE_THRESHOLD", "PlaneCache", "REUSE_MAX_DRIFT",
    "REUSE_MIN_SHARE", "REUSE_MIN_VALID", "REUSE_SAMPLE", "SupportPlane", "TopDownView",
    "Workspace",
    "finger_clear", "fit_plane", "fit_table", "range_to_z", "topdown_view", "widen_until_clear",
]

#: metres per map pixel (2.5 mm: a 14 cm gripper opening is 56 px)
DEFAULT_RESOLUTION = 0.0025
#: heights kept (m above the plane); higher points (walls, the robot) are clipped to the top
HEIGHT_RANGE = (-0.05, 0.35)
#: the largest map side (px); a larger footprint is trimmed to the points nearest the centre
MAX_SIDE = 640


def range_to_z(range_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Euclidean distance from the camera centre (Cornell's ``d.tiff``) → z-depth (m)."""
    r = np.asarray(range_m, dtype=np.float64)
    h, w = r.shape
    u = (np.arange(w) - intrinsics.cx) / intrinsics.fx
    v = (np.arange(h) - intrinsics.cy) / intrinsics.fy
    norm = np.sqrt(u[None, :] ** 2 + v[:, None] ** 2 + 1.0)
    return (r / norm).astype(np.float32)


def _valid_z(depth: np.ndarray, intrinsics: CameraIntrinsics, depth_is_range: bool
             ) -> np.ndarray:
    """z-depth (float32 m) with every reading outside 5 cm–10 m (holes, 0, NaN) set to NaN."""
    z = range_to_z(depth, intrinsics) if depth_is_range else depth
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(z) & (z > 0.05) & (z < 10.0), z, np.nan).astype(np.float32)


def _deproject_grid(depth: np.ndarray, k: CameraIntrinsics, stride: int = 1
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Valid pixels of a z-depth image (every ``stride``-th) → (points (N, 3), rows, cols)."""
    d = depth[::stride, ::stride]
    with np.errstate(invalid="ignore"):
        flat = np.flatnonzero((d > 0) & (d < np.inf))  # finite and positive, row-major
    return _deproject_flat(d, flat, stride, k)


def _median_valid(z: np.ndarray, valid: np.ndarray | None, n: int) -> float:
    """``np.nanmedian`` of the valid readings (``n`` of them; ``valid`` None = a reading
    inside 5 cm–10 m) without sorting them all: a sample brackets the middle, only the
    readings inside the bracket are partitioned."""
    a, b = _median_bracket(z, valid, n)
    return a if a == b else _median_inside(z, n, a, b)


def _median_bracket(z: np.ndarray, valid: np.ndarray | None, n: int, far: int | None = None
                    ) -> tuple[float, float]:
    """Bounds ``(a, b)`` of the median of the ``n`` valid readings of ``z`` (``valid`` None =
    inside 5 cm–10 m; ``far``: how many readings are ≥ 10 m, where known): two values of a
    sample around its middle, confirmed by counting the frame's readings below and above
    them (comparisons into a work array, no copy); ``(m, m)`` with the exact median ``m``
    where the sample cannot bracket it (small frames, an unlucky draw)."""
    lo_k, hi_k = (n - 1) // 2, n // 2
    zf = z.reshape(-1)
    s = zf[::61]
    with np.errstate(invalid="ignore"):
        s = s[valid.reshape(-1)[::61]] if valid is not None else s[(s > 0.05) & (s < 10.0)]
    if n > 20000 and len(s) > 200:
        m = len(s)
        w = int(4 * np.sqrt(m)) + 8
        ia, ib = max(0, lo_k * m // n - w), min(m - 1, hi_k * m // n + w)
        s = np.partition(s, [ia, ib])
        a, b = float(s[ia]), float(s[ib])
        buf = SCRATCH.get("frame_mask", zf.shape, bool)
        with np.errstate(invalid="ignore"):
            if far is None:
                far = int(np.count_nonzero(np.greater_equal(zf, 10.0, out=buf)))
            below = n - (int(np.count_nonzero(np.greater_equal(zf, a, out=buf))) - far)
            if below <= lo_k:
                upto = n - (int(np.count_nonzero(np.greater(zf, b, out=buf))) - far)
                if upto > hi_k:  # readings ≤ b: the two middle ones lie in [a, b]
                    return a, b
    if valid is None:
        with np.errstate(invalid="ignore"):
            valid = (z > 0.05) & (z < 10.0)
    m = float(np.median(zf[valid.reshape(-1)]))
    return m, m


def _median_inside(z: np.ndarray, n: int, a: float, b: float) -> float:
    """The median of the ``n`` valid readings of ``z``, known to lie in [a, b]
    (:func:`_median_bracket`): only the readings inside are partitioned."""
    lo_k, hi_k = (n - 1) // 2, n // 2
    zf = z.reshape(-1)
    with np.errstate(invalid="ignore"):
        below = n - (int(np.count_nonzero(zf >= a)) - int(np.count_nonzero(zf >= 10.0)))
        mid = zf[(zf >= a) & (zf <= b)]
    p = np.partition(mid, [lo_k - below, hi_k - below])
    return float(np.median(p[[lo_k - below, hi_k - below]]))


def _sampling(footprint: float, resolution: float) -> tuple[int, int]:
    """(stride, gap) of a frame whose source pixel covers ``footprint`` metres of the table:
    every ``stride``-th pixel is splatted (about two points per map pixel) and the allowed
    region closes gaps of ``gap`` map pixels.  Both are monotonic in the footprint."""
    stride = max(1, int(round(resolution / (1.5 * footprint))))
    return stride, max(2, int(np.ceil(stride * footprint / resolution)) + 1)


def _frame_sampling(z: np.ndarray, n: int, far: int, k: CameraIntrinsics,
                    resolution: float) -> tuple[int, int]:
    """:func:`_sampling` at the median of the ``n`` valid depth readings of the frame
    (``far`` readings lie at 10 m or more): from the bounds of :func:`_median_bracket` where
    both give the same (almost always: the exact median is not needed then), else at the
    exact median."""
    f = max(k.fx, k.fy)
    a, b = _median_bracket(z, None, n, far)
    lo, hi = _sampling(a / f, resolution), _sampling(b / f, resolution)
    if lo == hi:
        return lo
    return _sampling(_median_inside(z, n, a, b) / f, resolution)


def _valid_count(z: np.ndarray) -> tuple[int, int]:
    """How many readings of ``z`` lie inside 5 cm–10 m, and how many at 10 m or more (two
    comparisons into a work array, no mask kept)."""
    zf = z.reshape(-1)
    buf = SCRATCH.get("frame_mask", zf.shape, bool)
    with np.errstate(invalid="ignore"):
        n = int(np.count_nonzero(np.greater(zf, 0.05, out=buf)))
        far = int(np.count_nonzero(np.greater_equal(zf, 10.0, out=buf)))
    return n - far, far


def _percentile_exact(v: np.ndarray, q: float) -> float:
    """``np.percentile(v, q)`` (linear, 1-D float64) for a ``q`` near 0 or 100: only the
    values beyond a threshold taken from a sample are partitioned; numpy's interpolation."""
    n = len(v)
    qq = np.true_divide(q, 100)
    vi = (n - 1) * qq  # numpy's virtual index for method='linear'
    prev = int(np.floor(vi))
    if n < 2000 or not (0 <= vi < n - 1) or min(prev, n - 2 - prev) > n // 20:
        return float(np.percentile(v, q))
    top = prev > n // 2
    r0 = n - 2 - prev if top else prev  # rank of the outer of the two values from its end
    s = v[::16]
    j = min(len(s) - 1, (r0 + 2) * len(s) // n * 2 + 8)
    t = np.partition(s, len(s) - 1 - j if top else j)[len(s) - 1 - j if top else j]
    cand = v[v >= t] if top else v[v <= t]
    if len(cand) < r0 + 2:
        return float(np.percentile(v, q))
    if top:
        i0 = len(cand) - 1 - (n - 1 - prev)
        p = np.partition(cand, [i0, i0 + 1])
    else:
        i0 = prev
        p = np.partition(cand, [i0, i0 + 1])
    a, b = p[i0], p[i0 + 1]
    gamma = vi - prev
    diff = b - a
    return float(b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma)


def _cache_key(k: CameraIntrinsics, shape: tuple[int, ...], depth_is_range: bool,
               workspace: Workspace | None) -> tuple:
    """What a kept plane belongs to: the camera, the image size, the depth's kind and the
    workspace (its boxes, and its mask by identity: the planner passes the same array)."""
    ws = None if workspace is None else (workspace.box_px, workspace.box_m, workspace.reach_m,
                                         None if workspace.mask is None else id(workspace.mask))
    return ((k.fx, k.fy, k.cx, k.cy, k.width, k.height), tuple(shape), bool(depth_is_range), ws)


def table_summary(plane: SupportPlane, views: dict[str, tuple[float, float]] | None
                  ) -> dict[str, Any]:
    """The JSON form of a fitted table as the camera sees it: ``distance_m`` (camera centre
    to the plane), ``tilt_deg`` (optical axis to its normal) and ``warning``
    (:func:`view_outside` against ``views``, else None)."""
    return {"distance_m": round(float(plane.distance), 4),
            "tilt_deg": round(float(plane.tilt_deg), 2),
            "warning": view_outside(plane, views)}


def view_outside(plane: SupportPlane, views: dict[str, tuple[float, float]] | None
                 ) -> str | None:
    """Why the view of ``plane`` lies outside the ranges a model was trained on (``views``,
    e.g. ``{"tilt_deg": (0, 60)}``: :func:`egagrasp.models.hub.trained_views`), or None."""
    if not views or "tilt_deg" not in views:
        return None
    lo, hi = views["tilt_deg"]
    tilt = plane.tilt_deg
    if lo <= tilt <= hi:
        return None
    return (f"the camera looks at the table {tilt:.0f}° from straight down, outside the "
            f"{lo:g}–{hi:g}° this model was trained on: expect worse grasps, and read a "
            "rectangle accuracy at such tilts with care (docs/model-card.md)")


@dataclass(frozen=True)
class Workspace:
    """Where grasps may be searched, as the user gives it (all optional, combined with AND).

    ``box_px``: (x0, y0, x1, y1) source pixels; ``mask``: H×W bool in source pixels;
    ``box_m``: (x0, y0, x1, y1) metres in the *plane* frame (origin below the camera centre,
    axes as the map's), i.e. a rectangle on the table; ``reach_m``: metres, the square of
    ±``reach_m`` on the table (axes as the map's) around the point where the ray through the
    image centre meets the fitted plane (flat part) — the view of an oblique camera stops
    there instead of running out to the far floor (Cornell: 0.4 m keeps every label of the
    shared images and cuts the 641×591 view to 337×336).
    """

    box_px: tuple[float, float, float, float] | None = None
    mask: np.ndarray | None = None
    box_m: tuple[float, float, float, float] | None = None
    reach_m: float | None = None

    def __post_init__(self) -> None:
        if self.reach_m is not None and not (np.isfinite(self.reach_m) and self.reach_m > 0):
            raise ValueError(f"workspace reach_m must be a positive number of metres, got "
                             f"{self.reach_m!r}")
        for name in ("box_px", "box_m"):
            box = getattr(self, name)
            if box is None:
                continue
            b = np.asarray(box, dtype=np.float64)
            if b.shape != (4,) or not np.isfinite(b).all() or b[2] <= b[0] or b[3] <= b[1]:
                raise ValueError(f"workspace {name} must be x0, y0, x1, y1 with x1 > x0 and "
                                 f"y1 > y0, got {box!r}")

    def source_mask(self, shape: tuple[int, int]) -> np.ndarray | None:
        """The pixel part as an H×W bool mask of the source image (None = everywhere)."""
        m = None
        if self.mask is not None:
            mk = np.asarray(self.mask)
            if mk.shape[:2] != tuple(shape):
                raise ValueError(f"workspace mask is {mk.shape[1]}×{mk.shape[0]} but the frame "
                                 f"is {shape[1]}×{shape[0]}")
            m = mk.astype(bool) if mk.ndim == 2 else mk[..., 0].astype(bool)
        if self.box_px is not None:
            x0, y0, x1, y1 = self.box_px
            b = np.zeros(shape, bool)
            b[max(0, int(np.floor(y0))):max(0, int(np.ceil(y1))),
              max(0, int(np.floor(x0))):max(0, int(np.ceil(x1)))] = True
            m = b if m is None else (m & b)
        return m


@dataclass
class TopDownView:
    """The metric top-down view of one frame (see the module doc).

    Attributes:
        intrinsics: the source camera.
        plane: the fitted support plane.
        resolution: metres per map pixel.
        axes: 3×3, rows x_v, y_v (plane axes) and the plane normal, in the camera frame.
        origin: plane coordinates (m) of map pixel (0, 0)'s centre.
        shape: (H, W) of the map.
        height: H×W float32 height above the plane (m), holes filled.
        rgb: H×W×3 uint8 colour of the highest point (None without RGB).
        observed: H×W bool, pixels a depth point fell into (before filling).
        allowed: H×W bool, inside the camera's view and the workspace (grasps only there).
        ground: H×W local support height above the plane (m) when built with
            ``ground='local'`` (``height`` is then relative to it), else None.
    """

    intrinsics: CameraIntrinsics
    plane: SupportPlane
    resolution: float
    axes: np.ndarray
    origin: np.ndarray
    shape: tuple[int, int]
    height: np.ndarray | None = None
    rgb: np.ndarray | None = None
    observed: np.ndarray | None = None
    allowed: np.ndarray | None = None
    ground: np.ndarray | None = None

    # ----------------------------------------------------------- point ↔ map pixel

    def to_map(self, p_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera points (N, 3) → (u, v) map pixel coordinates (pixel centres at integers)
        and height above the plane (m)."""
        p = np.asarray(p_camera, dtype=np.float64)
        xy = p @ self.axes[:2].T
        h = p @ self.axes[2] + self.plane.offset - self.plane.bend(xy[:, 0], xy[:, 1])
        u = (xy[:, 0] - self.origin[0]) / self.resolution
        v = (xy[:, 1] - self.origin[1]) / self.resolution
        return u, v, h

    def to_camera(self, u: np.ndarray, v: np.ndarray, h: np.ndarray) -> np.ndarray:
        """Map pixel coordinates + heights (m) → camera points (N, 3)."""
        u, v, h = (np.asarray(a, dtype=np.float64).ravel() for a in (u, v, h))
        x = self.origin[0] + u * self.resolution
        y = self.origin[1] + v * self.resolution
        h = h + self.plane.bend(x, y)  # height above the flat plane
        return (x[:, None] * self.axes[0] + y[:, None] * self.axes[1]
                + (h - self.plane.offset)[:, None] * self.axes[2])

    def source_to_map(self, x: np.ndarray, y: np.ndarray, h: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Source pixels whose rays meet the plane raised by ``h`` (m) → map (u, v)."""
        k = self.intrinsics
        rays = np.column_stack([(np.asarray(x, float).ravel() - k.cx) / k.fx,
                                (np.asarray(y, float).ravel() - k.cy) / k.fy,
                                np.ones(np.size(x))])
        denom = rays @ self.axes[2]
        h = np.broadcast_to(np.asarray(h, float).ravel(), (len(rays),))
        lift = np.zeros(len(rays))
        for _ in range(3 if any(self.plane.curve) else 1):  # fixed point on the bent surface
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (h + lift - self.plane.offset) / denom
            t[~(t > 0)] = np.nan  # rays that never meet the plane (parallel, behind)
            p = rays * t[:, None]
            lift = self.plane.bend(p @ self.axes[0], p @ self.axes[1])
        u, v, _ = self.to_map(p)
        return u, v

    def map_to_source(self, u: np.ndarray, v: np.ndarray, h: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Map pixels at heights ``h`` (m) → source pixels (x, y)."""
        p = self.to_camera(u, v, h)
        k = self.intrinsics
        with np.errstate(divide="ignore", invalid="ignore"):
            return k.fx * p[:, 0] / p[:, 2] + k.cx, k.fy * p[:, 1] / p[:, 2] + k.cy

    def height_at(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Filled map height (m) at map pixels (nearest pixel, clamped to the map)."""
        if self.height is None:
            raise ValueError("this view has no rendered height map")
        hh, ww = self.shape
        c = np.clip(np.rint(np.asarray(u, float)).astype(int), 0, ww - 1)
        r = np.clip(np.rint(np.asarray(v, float)).astype(int), 0, hh - 1)
        h = self.height[r, c].astype(np.float64)
        if self.ground is not None:  # the grasp's height above the fitted plane
            h = h + self.ground[r, c]
        return h

    # ------------------------------------------------------------------- grasps

    def _s2m_jacobian(self, x: np.ndarray, y: np.ndarray, h: np.ndarray) -> np.ndarray:
        """(N, 2, 2) derivative of source px → map px at (x, y) on the surface raised by h."""
        e = 0.5
        xs = np.concatenate([x - e, x + e, x, x])
        ys = np.concatenate([y, y, y - e, y + e])
        u, v = self.source_to_map(xs, ys, np.tile(h, 4))
        n = len(x)
        du = np.stack([(u[n:2 * n] - u[:n]), (v[n:2 * n] - v[:n])], -1) / (2 * e)
        dv = np.stack([(u[3 * n:] - u[2 * n:3 * n]), (v[3 * n:] - v[2 * n:3 * n])], -1) / (2 * e)
        return np.stack([du, dv], -1)  # columns: d(map)/dx, d(map)/dy

    def grasps_to_source(self, grasps: np.ndarray, heights: np.ndarray | None = None
                         ) -> np.ndarray:
        """Grasps (N, 5) in map pixels → source-image pixels, each lifted to ``heights`` (m;
        default the map's height at its centre): the centre and the two finger points are
        projected; the jaw is scaled by the local magnification across the finger axis (so
        :meth:`grasps_from_source` gives it back exactly)."""
        g = geometry.as_grasps(grasps) if len(grasps) else np.zeros((0, 5))
        if not len(g):
            return np.zeros((0, 5))
        h = self.height_at(g[:, 0], g[:, 1]) if heights is None else \
            np.asarray(heights, float).ravel()
        d = geometry.opening_axis(g[:, 2]) * (g[:, 3:4] / 2)
        pts = np.concatenate([g[:, :2], g[:, :2] - d, g[:, :2] + d])
        x, y = self.map_to_source(pts[:, 0], pts[:, 1], np.tile(h, 3))
        n = len(g)
        ds = np.stack([x[2 * n:] - x[n:2 * n], y[2 * n:] - y[n:2 * n]], -1)
        opening = np.hypot(ds[:, 0], ds[:, 1])
        angle = geometry.wrap_angle(np.arctan2(-ds[:, 1], ds[:, 0]))
        jaw = g[:, 4] / self._jaw_gain(x[:n], y[:n], h, angle)
        return np.column_stack([x[:n], y[:n], angle, opening, jaw])

    def grasps_from_source(self, grasps: np.ndarray, heights: np.ndarray) -> np.ndarray:
        """Grasps (N, 5) in source pixels → map pixels, each on the surface raised by its
        height (m): centre and finger points through their rays, the jaw by the local
        magnification across the finger axis."""
        g = geometry.as_grasps(grasps) if len(grasps) else np.zeros((0, 5))
        if not len(g):
            return np.zeros((0, 5))
        h = np.asarray(heights, dtype=np.float64).ravel()
        d = geometry.opening_axis(g[:, 2]) * (g[:, 3:4] / 2)
        pts = np.concatenate([g[:, :2], g[:, :2] - d, g[:, :2] + d])
        u, v = self.source_to_map(pts[:, 0], pts[:, 1], np.tile(h, 3))
        n = len(g)
        dm = np.stack([u[2 * n:] - u[n:2 * n], v[2 * n:] - v[n:2 * n]], -1)
        opening = np.hypot(dm[:, 0], dm[:, 1])
        angle = geometry.wrap_angle(np.arctan2(-dm[:, 1], dm[:, 0]))
        jaw = g[:, 4] * self._jaw_gain(g[:, 0], g[:, 1], h, g[:, 2])
        return np.column_stack([u[:n], v[:n], angle, opening, jaw])

    def _jaw_gain(self, x: np.ndarray, y: np.ndarray, h: np.ndarray, angle_src: np.ndarray
                  ) -> np.ndarray:
        """Map px per source px across a source finger axis at (x, y)."""
        across = np.stack([np.sin(angle_src), np.cos(angle_src)], -1)  # ⟂ (cos a, −sin a)
        J = self._s2m_jacobian(np.asarray(x, float), np.asarray(y, float), h)
        return np.linalg.norm(np.einsum("nij,nj->ni", J, across), axis=1)

    def label_heights(self, grasps: np.ndarray, depth_z: np.ndarray, radius: int = 3
                      ) -> np.ndarray:
        """Height above the plane (m) of source-pixel grasps' centres: the median valid
        depth within ``radius`` px, deprojected (0 = on the plane where there is none)."""
        g = geometry.as_grasps(grasps) if len(grasps) else np.zeros((0, 5))
        out = np.zeros(len(g))
        hh, ww = depth_z.shape
        k = self.intrinsics
        for i, (x, y) in enumerate(g[:, :2]):
            if not (np.isfinite(x) and np.isfinite(y)):
                continue
            c, r = int(round(x)), int(round(y))
            win = depth_z[max(0, r - radius):min(hh, r + radius + 1),
                          max(0, c - radius):min(ww, c + radius + 1)]
            vals = win[np.isfinite(win) & (win > 0)]
            if not len(vals):
                continue
            z = float(np.median(vals))
            p = np.array([(x - k.cx) / k.fx * z, (y - k.cy) / k.fy * z, z])
            out[i] = float(self.plane.height(p))
        return np.clip(out, *HEIGHT_RANGE)

    @property
    def metres_per_px(self) -> float:
        return self.resolution


def _nearest_fill(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill unknown pixels of ``values`` (H×W or H×W×C) from the nearest known pixel."""
    if known.all():
        return values
    ri, ci = _nearest_indices(known)
    return values[ri, ci]


def _nearest_flat(known: np.ndarray) -> np.ndarray:
    """For every pixel of an H×W map, the flat index of the nearest ``known`` pixel
    (:func:`_nearest_indices`), an H×W int32 work array (:data:`SCRATCH`)."""
    ri, ci = _nearest_indices(known)
    flat = SCRATCH.get("fill_flat", known.shape, np.int32)
    np.multiply(ri, known.shape[1], out=flat)
    flat += ci
    return flat


def _nearest_indices(known: np.ndarray) -> np.ndarray:
    """For every pixel of an H×W map, the (row, column) of the nearest ``known`` pixel
    (2×H×W int32, a work array: :data:`SCRATCH`): scipy's exact Euclidean feature
    transform (the one the fill always used, so the same choice where several are equally
    near), asked for the indices only (no distances)."""
    from scipy import ndimage

    ft = SCRATCH.get("fill_indices", (2, *known.shape), np.int32)
    ndimage.distance_transform_edt(~known, return_distances=False, return_indices=True,
                                   indices=ft)
    return ft


def _project_grid(zs: np.ndarray, mask: np.ndarray, stride: int, k: CameraIntrinsics,
                  plane: SupportPlane, axes: np.ndarray,
                  terms: tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]
                  | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The points of the ``stride``-th sub-grid ``zs`` where ``mask`` that lie on or above
    the support (height above ``HEIGHT_RANGE[0]`` and below 1 m) → (x, y plane coordinates,
    height, flat sub-grid index), row-major.  A point's coordinates are z · (a per-column
    term + a per-row term), so the whole grid costs a few passes; float64 throughout (the
    map cell of a point is a rounding of x, y).  ``terms``: :func:`_grid_terms` of this
    grid, kept from an earlier frame (not modified); the same values either way.  x, y, the
    height and the index are work arrays or new (:data:`SCRATCH`)."""
    hg, q, xg, yg = _grid_terms(zs.shape, stride, k, plane, axes, scratch=True) \
        if terms is None else terms
    shape = zs.shape
    z = SCRATCH.get("proj_z", shape, np.float64)
    np.copyto(z, zs)
    h = SCRATCH.get("proj_h", shape, np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        if q is not None:  # h = (L − Q·z)·z + offset − c0
            np.multiply(q, z, out=h)
            np.subtract(hg, h, out=h)
            h *= z
        else:
            np.multiply(hg, z, out=h)
        h += plane.offset - plane.curve[0]
        keep = SCRATCH.get("proj_keep", shape, bool)
        np.greater(h, HEIGHT_RANGE[0], out=keep)
        keep &= mask
        keep &= np.less(h, 1.0, out=SCRATCH.get("proj_below", shape, bool))
        idx = np.flatnonzero(keep)
        n = len(idx)
        zk = np.take(z.reshape(-1), idx, out=SCRATCH.get("proj_zk", (n,), np.float64),
                     mode="clip")  # "clip": the indices are valid; no buffered copy
        x = np.take(xg.reshape(-1), idx, out=SCRATCH.get("proj_x", (n,), np.float64),
                    mode="clip")
        x *= zk
        y = np.take(yg.reshape(-1), idx, out=SCRATCH.get("proj_y", (n,), np.float64),
                    mode="clip")
        y *= zk
        hk = np.take(h.reshape(-1), idx, out=SCRATCH.get("proj_hk", (n,), np.float64),
                     mode="clip")
    return x, y, hk, idx


def _diamond(radius: int) -> np.ndarray:
    """The structuring element of ``radius`` iterations of scipy's default 4-connected cross:
    the L1 ball (uint8)."""
    r = np.arange(-radius, radius + 1)
    return (np.abs(r[:, None]) + np.abs(r[None, :]) <= radius).astype(np.uint8)


def _allowed_mask(observed: np.ndarray, gap: int) -> np.ndarray:
    """``binary_dilation(binary_closing(observed, iterations=gap) | observed, iterations=2)``
    (scipy, the cross element, zero border) as three OpenCV passes with the equivalent single
    diamond element: identical, since ``k`` cross dilations are one L1-ball dilation."""
    import cv2

    o = np.ascontiguousarray(observed).view(np.uint8)
    k = _diamond(gap)
    closed = cv2.erode(cv2.dilate(o, k), k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    closed |= o
    return cv2.dilate(closed, _diamond(2)).view(bool)


#: ``ground='local'``: the support under each pixel = this percentile of the heights within
#: :data:`GROUND_WINDOW` metres (computed on a :data:`GROUND_CELL` grid)
GROUND_PERCENTILE = 20
GROUND_WINDOW = 0.30
GROUND_CELL = 0.02


def local_ground(height: np.ndarray, resolution: float, window: float = GROUND_WINDOW,
                 percentile: float = GROUND_PERCENTILE, cell: float = GROUND_CELL
                 ) -> np.ndarray:
    """A smooth estimate of the support surface under every map pixel: the ``percentile``-th
    height within a ``window``-metre square, on a coarse ``cell`` grid, bilinearly upsampled.
    Objects narrower than about 80 % of the window keep their height above it; the slow bends
    and ramps of a real table (Cornell's board rises by up to 5 cm at one side) go."""
    import cv2
    from scipy import ndimage

    hh, ww = height.shape
    f = max(1, int(round(cell / resolution)))
    small = cv2.resize(height.astype(np.float32), (max(1, ww // f), max(1, hh // f)),
                       interpolation=cv2.INTER_AREA)
    k = max(3, int(round(window / (f * resolution))) | 1)
    g = ndimage.percentile_filter(small, percentile, size=k, mode="nearest")
    g = ndimage.uniform_filter(g, size=3, mode="nearest")
    return cv2.resize(g, (ww, hh), interpolation=cv2.INTER_LINEAR)


def _percentile_window(a: np.ndarray, percentile: float, size: int) -> np.ndarray:
    """``scipy.ndimage.percentile_filter(a, percentile, size=size, mode="nearest")`` of a
    small 2-D map: every window gathered at once (edge padding) and partitioned; scipy's
    rank (``int(size² · percentile / 100)``), so the same values."""
    from numpy.lib.stride_tricks import sliding_window_view

    rank = int(float(size * size) * percentile / 100.0)
    p = np.pad(a, size // 2, mode="edge")
    w = SCRATCH.get("ground_windows", (*a.shape, size, size), a.dtype)
    np.copyto(w, sliding_window_view(p, (size, size)))
    w = w.reshape(a.shape[0] * a.shape[1], size * size)
    w.partition(rank, axis=1)  # in place: the rank-th value is the same whichever way
    return w[:, rank].reshape(a.shape).copy()


def _local_ground_fast(height: np.ndarray, resolution: float) -> np.ndarray:
    """:func:`local_ground` with its default window, percentile and cell, the percentile
    filter done by :func:`_percentile_window` (scipy's rank filter is the slow part)."""
    import cv2
    from scipy import ndimage

    hh, ww = height.shape
    f = max(1, int(round(GROUND_CELL / resolution)))
    small = cv2.resize(height.astype(np.float32), (max(1, ww // f), max(1, hh // f)),
                       interpolation=cv2.INTER_AREA)
    k = max(3, int(round(GROUND_WINDOW / (f * resolution))) | 1)
    g = _percentile_window(small, GROUND_PERCENTILE, k)
    g = ndimage.uniform_filter(g, size=3, mode="nearest")
    return cv2.resize(g, (ww, hh), interpolation=cv2.INTER_LINEAR)


def topdown_view(depth: np.ndarray, intrinsics: CameraIntrinsics,
                 rgb: np.ndarray | None = None, resolution: float = DEFAULT_RESOLUTION,
                 depth_is_range: bool = False, workspace: Workspace | None = None,
                 plane: SupportPlane | None = None, margin: int = 8,
                 rng: np.random.Generator | None = None, ground: str = "plane",
                 table: PlaneCache | None = None) -> TopDownView:
    """Render the metric top-down view of one RGB-D frame (module doc).

    Args:
        depth: H×W float metres (z-depth, or range with ``depth_is_range``); holes NaN/0.
        intrinsics: the camera of ``depth`` (and ``rgb``, registered to it).
        rgb: H×W×3 uint8 or None.
        resolution: metres per map pixel.
        workspace: restrict the map and the allowed grasp region.
        plane: a known support plane (e.g. from calibration) instead of fitting one.
        margin: map pixels added around the observed footprint.
        ground: ``plane`` = heights above the fitted (bent) plane; ``local`` = above the
            :func:`local_ground` under each pixel (``view.ground`` keeps it).
        table: a :class:`PlaneCache` of a fixed camera: its kept plane is used where the
            frame passes its cheap check, else the frame is fitted and the new plane kept
            (``plane=`` takes precedence).  None = fit every frame (datasets, evaluation).

    Raises:
        ValueError: wrong shapes, too few valid depth pixels, or no support plane.
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth must be H×W, got shape {d.shape}")
    if (d.shape[0], d.shape[1]) != (intrinsics.height, intrinsics.width):
        intrinsics = intrinsics.resized(d.shape[1], d.shape[0]) \
            if intrinsics.width and intrinsics.height else intrinsics
    if rgb is not None and rgb.shape[:2] != d.shape:
        raise ValueError(f"rgb is {rgb.shape[1]}×{rgb.shape[0]} but depth is "
                         f"{d.shape[1]}×{d.shape[0]}")
    if not resolution > 0:
        raise ValueError(f"resolution must be positive (metres per pixel), got {resolution}")
    if ground not in ("plane", "local"):
        raise ValueError(f"ground must be 'plane' or 'local', got {ground!r}")
    with SCRATCH.lend():  # work arrays reused from the last view: no page faults
        return _build_view(d, intrinsics, rgb, resolution, depth_is_range, workspace, plane,
                           margin, rng, ground, table)


def _build_view(d: np.ndarray, intrinsics: CameraIntrinsics, rgb: np.ndarray | None,
                resolution: float, depth_is_range: bool, workspace: Workspace | None,
                plane: SupportPlane | None, margin: int, rng: np.random.Generator | None,
                ground: str, table: PlaneCache | None) -> TopDownView:
    """:func:`topdown_view` of checked arguments; work arrays from :data:`SCRATCH` (lent by
    the caller), nothing of them in the view returned."""
    z = _frame_z(d, intrinsics, depth_is_range)  # no mask of the whole frame is kept
    n_valid, n_far = _valid_count(z)
    if n_valid < 100:
        raise ValueError(f"depth has only {n_valid} valid pixels: cannot build the top-down "
                         "view (is the depth in metres, registered to this camera?)")
    # a source pixel's footprint on the table; sample about two points per map pixel
    stride, gap = _frame_sampling(z, n_valid, n_far, intrinsics, resolution)
    zs = z[::stride, ::stride]
    vs = SCRATCH.get("grid_valid", zs.shape, bool)
    with np.errstate(invalid="ignore"):
        np.greater(zs, 0.05, out=vs)
        vs &= np.less(zs, 10.0, out=SCRATCH.get("grid_below", zs.shape, bool))
    src_mask = workspace.source_mask(d.shape) if workspace is not None else None
    ms = None if src_mask is None else src_mask[::stride, ::stride]
    if plane is None and table is not None:  # a fixed camera: is the kept plane still good?
        key = _cache_key(intrinsics, d.shape, depth_is_range, workspace)
        plane = table.check(z, None, key)
    if plane is None:
        flat = np.flatnonzero(vs)  # the points, in _deproject_grid's order
        fit = flat if ms is None else flat[ms.reshape(-1)[flat]]
        plane = _fit_pixels(zs, fit if len(fit) >= 3 else flat, stride, intrinsics, rng,
                            table=table, key=key if table is not None else ())
    kept = table is not None and plane is table.plane and table.last.get("plane") == "kept"
    # a kept plane keeps its axes and the per-pixel projection factors of its grid too (from
    # its first reuse on: a frame that fits its plane computes them as ever)
    axes = table.axes() if kept else _plane_axes(plane.normal)
    terms = table.grid_terms(zs.shape, stride, intrinsics, axes) if kept else None
    if ms is not None:
        vs &= ms
    x, y, h, idx = _project_grid(zs, vs, stride, intrinsics, plane, axes, terms)
    # the footprint: points on or above the plane (the floor beyond a table is left out)
    boxes = []  # rectangles on the table (plane frame, m) the points must lie in
    if workspace is not None and workspace.box_m is not None:
        boxes.append(workspace.box_m)
    if workspace is not None and workspace.reach_m is not None:
        xc, yc = _centre_on_plane(intrinsics, d.shape, plane, axes)
        r = float(workspace.reach_m)
        boxes.append((xc - r, yc - r, xc + r, yc + r))
    for x0, y0, x1, y1 in boxes:
        inbox = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        x, y, h, idx = x[inbox], y[inbox], h[inbox], idx[inbox]
    if len(h) < 100:
        raise ValueError("fewer than 100 depth points lie on or above the support plane in "
                         "the workspace: nothing to search")
    lo = np.array([_percentile_exact(x, 0.2), _percentile_exact(y, 0.2)])
    hi = np.array([_percentile_exact(x, 99.8), _percentile_exact(y, 99.8)])
    span = (hi - lo) / resolution
    if span.max() > MAX_SIDE - 2 * margin:  # trim to MAX_SIDE around the centre
        c = (lo + hi) / 2
        half = np.minimum(span, MAX_SIDE - 2 * margin) * resolution / 2
        lo, hi = c - half, c + half
    origin = lo - margin * resolution
    width = int(np.ceil((hi[0] - lo[0]) / resolution)) + 2 * margin + 1
    height = int(np.ceil((hi[1] - lo[1]) / resolution)) + 2 * margin + 1
    view = TopDownView(intrinsics, plane, float(resolution), axes, origin, (height, width))

    cell = _map_cells(x, y, origin, resolution, width, height)
    # the highest point per cell wins (what a camera straight above sees); float32 rounding
    # is monotonic, so the float32 maximum is the rounded float64 maximum, and clipping in
    # float32 (bounds rounded the same way) clips the rounded height.  Points outside the
    # map go to one extra cell past its end.
    hk = SCRATCH.get("splat_h32", h.shape, np.float32)
    np.copyto(hk, h, casting="same_kind")
    np.clip(hk, *HEIGHT_RANGE, out=hk)
    size = height * width
    hmap = SCRATCH.get("splat_height", (size + 1,), np.float32)
    hmap.fill(-np.inf)
    np.maximum.at(hmap, cell, hk)
    observed = hmap[:size] > -np.inf
    obs2 = observed.reshape(height, width)
    src = None if observed.all() else _nearest_flat(obs2)
    view.height = hmap[:size].reshape(height, width).copy() if src is None \
        else np.take(hmap, src)
    if ground == "local":
        view.ground = _local_ground_fast(view.height, resolution)
        np.subtract(view.height, view.ground, out=view.height)
    if rgb is not None:
        # the colour of the winning point; equal heights: the last point, as a stable sort
        hk64 = np.clip(h, *HEIGHT_RANGE)
        top = np.full(size + 1, -np.inf)
        np.maximum.at(top, cell, hk64)
        win = np.flatnonzero(hk64 == top[cell])
        pick = np.full(size + 1, -1, np.int64)
        np.maximum.at(pick, cell[win], win)
        seen = np.flatnonzero(observed)
        r, c = np.divmod(idx[pick[seen]], zs.shape[1])
        cmap = np.zeros((size, 3), np.uint8)
        cmap[seen] = rgb[r * stride, c * stride]
        view.rgb = cmap.reshape(height, width, 3) if src is None \
            else cmap[src.reshape(-1)].reshape(height, width, 3)
    view.observed = obs2
    # allowed = near observed pixels (the camera saw there): dilate by the sampling gap
    view.allowed = _allowed_mask(obs2, gap)
    return view


def _centre_on_plane(k: CameraIntrinsics, shape: tuple[int, int], plane: SupportPlane,
                     axes: np.ndarray) -> tuple[float, float]:
    """Plane coordinates (m) of the point where the ray through the image centre meets the
    flat part of ``plane`` (:attr:`Workspace.reach_m`'s centre)."""
    ray = np.array([((shape[1] - 1) / 2 - k.cx) / k.fx, ((shape[0] - 1) / 2 - k.cy) / k.fy, 1.0])
    denom = float(ray @ plane.normal)
    t = -plane.offset / denom if denom else -1.0
    if not t > 0:
        raise ValueError("workspace reach_m: the ray through the image centre does not meet "
                         "the table (the camera looks past it); give box_m instead")
    p = t * ray
    return float(p @ axes[0]), float(p @ axes[1])


def _map_cells(x: np.ndarray, y: np.ndarray, origin: np.ndarray, resolution: float,
               width: int, height: int) -> np.ndarray:
    """Flat map cells (int64, a work array) of the points at plane (x, y) (work arrays,
    overwritten); a point outside the map gets the cell ``width · height`` (one past the
    end).  u = rint((x − origin) / resolution) as ever; the cell v·width + u is formed in
    float64 (whole numbers far below 2⁵³: exact) and converted once."""
    with np.errstate(invalid="ignore"):
        x -= origin[0]
        x /= resolution
        np.rint(x, out=x)
        y -= origin[1]
        y /= resolution
        np.rint(y, out=y)
        n = len(x)
        out = SCRATCH.get("cells_out", (n,), bool)
        tmp = SCRATCH.get("cells_tmp", (n,), bool)
        np.less(x, 0, out=out)
        out |= np.greater_equal(x, width, out=tmp)
        out |= np.less(y, 0, out=tmp)
        out |= np.greater_equal(y, height, out=tmp)
        y *= width
        y += x
        np.copyto(y, float(width * height), where=out)
        cell = SCRATCH.get("cells", (n,), np.int64)
        np.copyto(cell, y, casting="unsafe")
    return cell
