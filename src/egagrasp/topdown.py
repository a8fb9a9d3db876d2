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
    PlaneCache,
    SupportPlane,
    _deproject_flat,
    _fit_pixels,
    _grid_terms,
    _plane_axes,
    _z_grid,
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


def _median_valid(z: np.ndarray, valid: np.ndarray, n: int) -> float:
    """``np.nanmedian`` of the valid readings (``n`` of them) without sorting them all: a
    sample brackets the middle, only the readings inside the bracket are partitioned."""
    lo_k, hi_k = (n - 1) // 2, n // 2
    zf, vf = z.reshape(-1), valid.reshape(-1)
    s = zf[::61][vf[::61]]
    if n > 20000 and len(s) > 200:
        m = len(s)
        w = int(4 * np.sqrt(m)) + 8
        ia, ib = max(0, lo_k * m // n - w), min(m - 1, hi_k * m // n + w)
        s = np.partition(s, [ia, ib])
        a, b = float(s[ia]), float(s[ib])
        with np.errstate(invalid="ignore"):
            below = n - (int(np.count_nonzero(zf >= a)) - int(np.count_nonzero(zf >= 10.0)))
            if below <= lo_k:
                mid = zf[(zf >= a) & (zf <= b)]
                if below + len(mid) > hi_k:
                    p = np.partition(mid, [lo_k - below, hi_k - below])
                    return float(np.median(p[[lo_k - below, hi_k - below]]))
    return float(np.median(zf[vf]))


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
    ws = None if workspace is None else (workspace.box_px, workspace.box_m,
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
    axes as the map's), i.e. a rectangle on the table.
    """

    box_px: tuple[float, float, float, float] | None = None
    mask: np.ndarray | None = None
    box_m: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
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
    src = _nearest_source(known)
    hh, ww = known.shape
    return values.reshape(hh * ww, -1)[src].reshape(values.shape)


def _nearest_source(known: np.ndarray) -> np.ndarray:
    """For every pixel of an H×W map, the flat index of the nearest ``known`` pixel: scipy's
    exact Euclidean feature transform (the one the fill always used, so the same choice
    where several are equally near), asked for the indices only (no distances)."""
    from scipy import ndimage

    ri, ci = ndimage.distance_transform_edt(~known, return_distances=False,
                                            return_indices=True)
    return (ri * known.shape[1] + ci).reshape(-1)


def _project_grid(zs: np.ndarray, mask: np.ndarray, stride: int, k: CameraIntrinsics,
                  plane: SupportPlane, axes: np.ndarray,
                  terms: tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]
                  | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The points of the ``stride``-th sub-grid ``zs`` where ``mask`` that lie on or above
    the support (height above ``HEIGHT_RANGE[0]`` and below 1 m) → (x, y plane coordinates,
    height, flat sub-grid index), row-major.  A point's coordinates are z · (a per-column
    term + a per-row term), so the whole grid costs a few passes; float64 throughout (the
    map cell of a point is a rounding of x, y).  ``terms``: :func:`_grid_terms` of this
    grid, kept from an earlier frame (not modified); the same values either way."""
    own = terms is None
    hg, q, xg, yg = _grid_terms(zs.shape, stride, k, plane, axes) if own else terms
    z = zs.astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        if q is not None:
            if own:
                q *= z
                hg -= q
            else:
                hg = hg - q * z
        elif not own:
            hg = hg.copy()
        hg *= z
        hg += plane.offset - plane.curve[0]
        keep = mask & (hg > HEIGHT_RANGE[0]) & (hg < 1.0)
        idx = np.flatnonzero(keep)
        zk = z.reshape(-1)[idx]
        x = xg.reshape(-1)[idx] * zk
        y = yg.reshape(-1)[idx] * zk
    return x, y, hg.reshape(-1)[idx], idx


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
    w = sliding_window_view(p, (size, size)).reshape(a.shape[0] * a.shape[1], size * size)
    return np.partition(w, rank, axis=1)[:, rank].reshape(a.shape)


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
    z, valid = _z_grid(d, intrinsics, depth_is_range)
    n_valid = int(np.count_nonzero(valid))
    if n_valid < 100:
        raise ValueError(f"depth has only {n_valid} valid pixels: cannot build the top-down "
                         "view (is the depth in metres, registered to this camera?)")
    # a source pixel's footprint on the table; sample about two points per map pixel
    z_med = _median_valid(z, valid, n_valid)
    footprint = z_med / max(intrinsics.fx, intrinsics.fy)
    stride = max(1, int(round(resolution / (1.5 * footprint))))
    zs, vs = z[::stride, ::stride], valid[::stride, ::stride]
    src_mask = workspace.source_mask(d.shape) if workspace is not None else None
    ms = None if src_mask is None else src_mask[::stride, ::stride]
    if plane is None and table is not None:  # a fixed camera: is the kept plane still good?
        key = _cache_key(intrinsics, d.shape, depth_is_range, workspace)
        plane = table.check(z, valid, key)
    if plane is None:
        flat = np.flatnonzero(vs)  # the points, in _deproject_grid's order
        fit = flat if ms is None else flat[ms.reshape(-1)[flat]]
        plane = _fit_pixels(zs, fit if len(fit) >= 3 else flat, stride, intrinsics, rng,
                            table=table, key=key if table is not None else ())
    axes = _plane_axes(plane.normal)
    # a kept plane keeps the per-pixel projection factors of its grid too (from its first
    # reuse on: a frame that fits its plane computes them as ever)
    terms = table.grid_terms(zs.shape, stride, intrinsics, axes) if table is not None \
        and plane is table.plane and table.last.get("plane") == "kept" else None
    x, y, h, idx = _project_grid(zs, vs if ms is None else vs & ms, stride, intrinsics,
                                 plane, axes, terms)
    # the footprint: points on or above the plane (the floor beyond a table is left out)
    if workspace is not None and workspace.box_m is not None:
        x0, y0, x1, y1 = workspace.box_m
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

    x -= origin[0]  # in place: u = rint((x − origin) / resolution), as ever
    x /= resolution
    y -= origin[1]
    y /= resolution
    u = np.rint(x, out=x).astype(np.int64)
    v = np.rint(y, out=y).astype(np.int64)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    if inside.all():
        hk, cell = np.clip(h, *HEIGHT_RANGE), v * width + u
    else:
        hk = np.clip(h[inside], *HEIGHT_RANGE)
        cell = v[inside] * width + u[inside]
    # the highest point per cell wins (what a camera straight above sees); float32 rounding
    # is monotonic, so the float32 maximum is the rounded float64 maximum
    hmap = np.full(height * width, -np.inf, np.float32)
    np.maximum.at(hmap, cell, hk.astype(np.float32))
    observed = hmap > -np.inf
    src = None if observed.all() else _nearest_source(observed.reshape(height, width))
    view.height = (hmap if src is None else hmap[src]).reshape(height, width)
    if ground == "local":
        view.ground = _local_ground_fast(view.height, resolution)
        view.height = (view.height - view.ground).astype(np.float32)
    if rgb is not None:
        # the colour of the winning point; equal heights: the last point, as a stable sort
        top = np.full(height * width, -np.inf)
        np.maximum.at(top, cell, hk)
        win = np.flatnonzero(hk == top[cell])
        pick = np.full(height * width, -1, np.int64)
        np.maximum.at(pick, cell[win], win)
        seen = np.flatnonzero(observed)
        r, c = np.divmod(idx[inside][pick[seen]], zs.shape[1])
        cmap = np.zeros((height * width, 3), np.uint8)
        cmap[seen] = rgb[r * stride, c * stride]
        view.rgb = (cmap if src is None else cmap[src]).reshape(height, width, 3)
    observed = observed.reshape(height, width)
    view.observed = observed
    # allowed = near observed pixels (the camera saw there): dilate by the sampling gap
    gap = max(2, int(np.ceil(stride * footprint / resolution)) + 1)
    view.allowed = _allowed_mask(observed, gap)
    return view
