"""Camera-aware input: a virtual top-down height map over the fitted support plane.

A network trained on one camera sees objects at one scale and from one direction.  To make the
input independent of the camera (its resolution, field of view, distance and tilt), every RGB-D
frame is resampled into the same *metric* view before the network sees it:

1. the depth is deprojected with the camera intrinsics (range images, as Cornell's, are turned
   into z-depth first);
2. the support plane (table, bin floor) is fitted robustly (RANSAC, then least squares on the
   inliers);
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

__all__ = [
    "DEFAULT_RESOLUTION", "HEIGHT_RANGE", "SupportPlane", "TopDownView", "Workspace",
    "fit_plane", "range_to_z", "topdown_view",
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
    rows, cols = np.nonzero(np.isfinite(d) & (d > 0))
    z = d[rows, cols].astype(np.float64)
    rows, cols = rows * stride, cols * stride
    x = (cols - k.cx) / k.fx * z
    y = (rows - k.cy) / k.fy * z
    return np.column_stack([x, y, z]), rows, cols


@dataclass(frozen=True)
class SupportPlane:
    """``normal · p + offset − curve(x, y)`` = height above the support surface (m).

    ``normal`` (3,) unit, towards the camera; ``curve`` = 6 coefficients of a quadratic
    ``c0 + c1 x + c2 y + c3 x² + c4 xy + c5 y²`` in the plane coordinates (m) of
    :func:`_plane_axes`, the residual bend of the surface (a warped board, a depth camera's
    radial distortion); zeros = flat.  ``inliers`` = fraction of the fitted points within the
    threshold of the final surface.
    """

    normal: np.ndarray
    offset: float
    inliers: float = 1.0
    curve: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def bend(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The surface's height above the flat plane at plane coordinates (x, y) (m)."""
        c = self.curve
        x, y = np.asarray(x, float), np.asarray(y, float)
        return c[0] + c[1] * x + c[2] * y + c[3] * x * x + c[4] * x * y + c[5] * y * y

    def height(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        h = p @ self.normal + self.offset
        if any(self.curve):
            ax = _plane_axes(self.normal)
            h = h - self.bend(p @ ax[0], p @ ax[1])
        return h

    @property
    def tilt_deg(self) -> float:
        """Angle between the optical axis and the plane's normal (0 = camera straight above)."""
        return float(np.degrees(np.arccos(min(1.0, abs(float(self.normal[2]))))))

    @property
    def distance(self) -> float:
        """Distance of the camera centre from the plane (m)."""
        return float(self.offset)


def fit_table(depth: np.ndarray, intrinsics: CameraIntrinsics, depth_is_range: bool = False,
              stride: int = 4) -> SupportPlane:
    """The support plane of one frame (every ``stride``-th valid pixel, as
    :func:`topdown_view` filters depth), without building the view: a set-up check.

    Raises:
        ValueError: fewer than 100 valid depth pixels, or no plane.
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth must be H×W, got shape {d.shape}")
    pts, _, _ = _deproject_grid(_valid_z(d, intrinsics, depth_is_range), intrinsics,
                                max(1, int(stride)))
    if len(pts) < 100:
        raise ValueError(f"depth has only {len(pts)} valid pixels (every {stride}th): no "
                         "table to fit")
    return fit_plane(pts, bend=False)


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


def _quad_terms(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones_like(x), x, y, x * x, x * y, y * y])


def fit_plane(points: np.ndarray, rng: np.random.Generator | None = None,
              iterations: int = 256, threshold: float = 0.015, sample: int = 4000,
              bend: bool = True) -> SupportPlane:
    """Dominant plane of ``points`` (N, 3) (camera frame): RANSAC, then least squares, then
    (``bend``) a quadratic bend of the surface fitted to the points near it.

    The support surface is taken to be the plane with the most points (the table, a bin's
    floor); give ``plane=`` to :func:`topdown_view` where that is not true.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 3:
        raise ValueError("too few valid depth points to fit the support plane (need ≥ 3)")
    rng = rng if rng is not None else np.random.default_rng(0)
    sub = p[rng.choice(len(p), size=min(sample, len(p)), replace=False)]
    idx = rng.integers(len(sub), size=(iterations, 3))
    a, b, c = sub[idx[:, 0]], sub[idx[:, 1]], sub[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-9
    n, a = n[good] / norm[good, None], a[good]
    if not len(n):
        raise ValueError("the depth points are degenerate (collinear): no support plane")
    # orient towards the camera (origin): n·(0 - a) > 0
    flip = np.einsum("ij,ij->i", n, -a) < 0
    n[flip] *= -1
    off = -np.einsum("ij,ij->i", n, a)
    dist = sub @ n.T + off  # (S, I) signed heights
    count = (np.abs(dist) < threshold).sum(axis=0)
    best = int(np.argmax(count))
    inl = np.abs(sub @ n[best] + off[best]) < threshold
    for _ in range(2):  # least-squares refits on the inliers
        q = sub[inl]
        centre = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - centre, full_matrices=False)
        normal = vt[2]
        if normal @ -centre < 0:
            normal = -normal
        offset = -float(normal @ centre)
        inl = np.abs(sub @ normal + offset) < threshold
    curve = np.zeros(6)
    if bend and inl.sum() >= 50:
        ax = _plane_axes(normal)
        x, y, h = sub @ ax[0], sub @ ax[1], sub @ normal + offset
        near = np.abs(h) < 2.5 * threshold
        for tol in (2.5 * threshold, 1.5 * threshold, threshold):
            if near.sum() < 50:
                break
            curve, *_ = np.linalg.lstsq(_quad_terms(x[near], y[near]), h[near], rcond=None)
            r = h - _quad_terms(x, y) @ curve
            near = np.abs(r) < tol
        inl = near
        # a bend of more than a few cm over the view is not a table: keep it flat
        span = np.abs(_quad_terms(x[near], y[near]) @ curve) if near.any() else np.zeros(1)
        if np.percentile(span, 95) > 0.05:
            curve, inl = np.zeros(6), np.abs(h) < threshold
    return SupportPlane(normal.astype(np.float64), offset, float(inl.mean()),
                        tuple(float(c) for c in curve))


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


def _plane_axes(normal: np.ndarray) -> np.ndarray:
    """Rows x_v, y_v, n: x_v = the camera x axis projected on the plane, y_v = −n × x_v."""
    n = normal / np.linalg.norm(normal)
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(x) < 1e-6:  # camera x along the normal: use y instead
        x = np.array([0.0, 1.0, 0.0]) - n[1] * n
    x /= np.linalg.norm(x)
    y = np.cross(-n, x)  # viewing direction −n, right-handed like the camera (z × x = y)
    return np.stack([x, y, n])


def _nearest_fill(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill unknown pixels of ``values`` (H×W or H×W×C) from the nearest known pixel."""
    if known.all():
        return values
    from scipy import ndimage

    _, (ri, ci) = ndimage.distance_transform_edt(~known, return_indices=True)
    return values[ri, ci]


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


def topdown_view(depth: np.ndarray, intrinsics: CameraIntrinsics,
                 rgb: np.ndarray | None = None, resolution: float = DEFAULT_RESOLUTION,
                 depth_is_range: bool = False, workspace: Workspace | None = None,
                 plane: SupportPlane | None = None, margin: int = 8,
                 rng: np.random.Generator | None = None, ground: str = "plane"
                 ) -> TopDownView:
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
    z = _valid_z(d, intrinsics, depth_is_range)
    n_valid = int(np.isfinite(z).sum())
    if n_valid < 100:
        raise ValueError(f"depth has only {n_valid} valid pixels: cannot build the top-down "
                         "view (is the depth in metres, registered to this camera?)")
    # a source pixel's footprint on the table; sample about two points per map pixel
    z_med = float(np.nanmedian(z))
    footprint = z_med / max(intrinsics.fx, intrinsics.fy)
    stride = max(1, int(round(resolution / (1.5 * footprint))))
    pts, rows, cols = _deproject_grid(z, intrinsics, stride)
    src_mask = workspace.source_mask(d.shape) if workspace is not None else None
    if plane is None:
        fit_pts = pts if src_mask is None else pts[src_mask[rows, cols]]
        plane = fit_plane(fit_pts if len(fit_pts) >= 3 else pts, rng=rng)
    axes = _plane_axes(plane.normal)
    xy = pts @ axes[:2].T
    h = pts @ axes[2] + plane.offset - plane.bend(xy[:, 0], xy[:, 1])
    # the footprint: points on or above the plane (the floor beyond a table is left out)
    keep = (h > HEIGHT_RANGE[0]) & (h < 1.0)
    if src_mask is not None:
        keep &= src_mask[rows, cols]
    if workspace is not None and workspace.box_m is not None:
        x0, y0, x1, y1 = workspace.box_m
        keep &= (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
    if keep.sum() < 100:
        raise ValueError("fewer than 100 depth points lie on or above the support plane in "
                         "the workspace: nothing to search")
    lo = np.percentile(xy[keep], 0.2, axis=0)
    hi = np.percentile(xy[keep], 99.8, axis=0)
    span = (hi - lo) / resolution
    if span.max() > MAX_SIDE - 2 * margin:  # trim to MAX_SIDE around the centre
        c = (lo + hi) / 2
        half = np.minimum(span, MAX_SIDE - 2 * margin) * resolution / 2
        lo, hi = c - half, c + half
    origin = lo - margin * resolution
    width = int(np.ceil((hi[0] - lo[0]) / resolution)) + 2 * margin + 1
    height = int(np.ceil((hi[1] - lo[1]) / resolution)) + 2 * margin + 1
    view = TopDownView(intrinsics, plane, float(resolution), axes, origin, (height, width))

    u = np.rint((xy[:, 0] - origin[0]) / resolution).astype(np.int64)
    v = np.rint((xy[:, 1] - origin[1]) / resolution).astype(np.int64)
    inside = keep & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    u, v, hk = u[inside], v[inside], np.clip(h[inside], *HEIGHT_RANGE)
    cell = v * width + u
    # the highest point per cell wins (what a camera straight above sees)
    order = np.lexsort((hk, cell))
    cs = cell[order]
    last = np.ones(len(cs), bool)
    last[:-1] = cs[1:] != cs[:-1]
    sel = order[last]
    hmap = np.zeros(height * width, np.float32)
    hmap[cell[sel]] = hk[sel]
    observed = np.zeros(height * width, bool)
    observed[cell[sel]] = True
    observed = observed.reshape(height, width)
    view.height = _nearest_fill(hmap.reshape(height, width), observed).astype(np.float32)
    if ground == "local":
        view.ground = local_ground(view.height, resolution)
        view.height = (view.height - view.ground).astype(np.float32)
    if rgb is not None:
        cmap = np.zeros((height * width, 3), np.uint8)
        cmap[cell[sel]] = rgb[rows[inside][sel], cols[inside][sel]]
        view.rgb = _nearest_fill(cmap.reshape(height, width, 3), observed)
    view.observed = observed
    # allowed = near observed pixels (the camera saw there): dilate by the sampling gap
    from scipy import ndimage

    gap = max(2, int(np.ceil(stride * footprint / resolution)) + 1)
    view.allowed = ndimage.binary_closing(observed, iterations=gap) | observed
    view.allowed = ndimage.binary_dilation(view.allowed, iterations=2)
    return view


#: the parallel-jaw finger the free-space check of :func:`finger_clear` assumes (m): the
#: executors open 1 cm wider than planned on each side (sim.gripper's margin, the robot
#: loop's), pads 12 mm thick along the closing axis and 24 mm wide (the 2F-140's); how deep
#: below the object's top the fingertips go (never closer than ``FLOOR_GAP`` to the
#: support); clearance for depth noise
FINGER_OFFSET = 0.01
FINGER_THICKNESS = 0.012
FINGER_WIDTH = 0.024
GRASP_DEPTH = 0.02
FLOOR_GAP = 0.005
CLEARANCE = 0.008


#: opening factors :func:`widen_until_clear` tries for a grasp whose fingers land on something
WIDEN_FACTORS = (1.25, 1.5)


def widen_until_clear(view: TopDownView, grasps: np.ndarray, max_opening: float,
                      factors: tuple[float, ...] = WIDEN_FACTORS
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Grasps (N, 5, map pixels) whose fingers land on something, opened wider until they
    clear: each refused grasp tries ``opening × factor`` for the factors in order (at most
    ``max_opening`` pixels) and keeps the first that :func:`finger_clear` passes.  A parallel
    jaw closes until it touches, so a wider start only has to leave room for the fingers.
    Returns ``(grasps, clear)``: the grasps with the openings used, and which are clear now."""
    g = np.array(geometry.as_grasps(grasps) if len(grasps) else np.zeros((0, 5)), np.float64)
    ok = finger_clear(view, g)
    for f in factors:
        todo = np.flatnonzero(~ok & (g[:, 3] < max_opening))
        if not len(todo):
            break
        trial = g[todo].copy()
        trial[:, 3] = np.minimum(trial[:, 3] * f, max_opening)
        now = finger_clear(view, trial)
        g[todo[now]] = trial[now]
        ok[todo[now]] = True
    return g, ok


def finger_clear(view: TopDownView, grasps: np.ndarray, thickness: float = FINGER_THICKNESS,
                 width: float = FINGER_WIDTH, depth: float = GRASP_DEPTH,
                 clearance: float = CLEARANCE, offset: float = FINGER_OFFSET,
                 samples: int = 5) -> np.ndarray:
    """Which map-pixel grasps (N, 5) leave room for the fingers: bool (N,).

    A vertical parallel-jaw grasp lowers both open fingers beside the object until their tips
    are ``depth`` below the height at the grasp centre (but ``FLOOR_GAP`` above the support).
    A grasp is refused when the height map under either finger's footprint (``thickness`` ×
    ``width`` metres, ``offset`` outside the planned opening) rises above the tips by more than
    ``clearance``: that finger would land on the object's top, a wall or a neighbour instead of
    beside the object.  A geometric check of the gripper, the same for every camera.
    """
    g = geometry.as_grasps(grasps) if len(grasps) else np.zeros((0, 5))
    if not len(g) or view.height is None:
        return np.ones(len(g), bool)
    r = view.resolution
    h_c = view.height[np.clip(np.rint(g[:, 1]).astype(int), 0, view.shape[0] - 1),
                      np.clip(np.rint(g[:, 0]).astype(int), 0, view.shape[1] - 1)]
    tip = np.maximum(h_c - depth, FLOOR_GAP)
    axis = geometry.opening_axis(g[:, 2])  # (N, 2) unit, along the closing direction
    across = np.stack([np.sin(g[:, 2]), np.cos(g[:, 2])], -1)
    a = np.linspace(offset / r, (offset + thickness) / r, samples)  # outward from the edge
    b = np.linspace(-0.5, 0.5, samples) * (width / r)
    ok = np.ones(len(g), bool)
    for side in (-1.0, 1.0):
        edge = g[:, None, None, :2] + side * (g[:, 3, None, None, None] / 2 + a[None, :, None,
                                                                              None]) \
            * axis[:, None, None, :] + b[None, None, :, None] * across[:, None, None, :]
        u = np.clip(np.rint(edge[..., 0]).astype(int), 0, view.shape[1] - 1)
        v = np.clip(np.rint(edge[..., 1]).astype(int), 0, view.shape[0] - 1)
        under = view.height[v, u].reshape(len(g), -1).max(axis=1)
        ok &= under <= tip + clearance
    return ok
