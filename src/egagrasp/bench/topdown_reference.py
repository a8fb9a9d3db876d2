"""A frozen reference copy of the top-down view as it was before issue 26 ("the view at
memory speed"): ``topdown_view`` with its deprojection, RANSAC plane fit, lexsort splat and
EDT hole fill, exactly as :mod:`egagrasp.topdown` had them.

Kept (not used by the inference path) so that ``egagrasp bench camera`` can time the old and
the new view in the same run and tests/test_topdown_fast.py can check that the fast view gives
the same output within the stated tolerances.  Do not optimise this file.
"""

from __future__ import annotations

import numpy as np

from egagrasp.camera import CameraIntrinsics
from egagrasp.topdown import (
    HEIGHT_RANGE,
    MAX_SIDE,
    SupportPlane,
    TopDownView,
    Workspace,
    local_ground,
)

__all__ = ["fit_plane", "fit_table", "topdown_view"]

DEFAULT_RESOLUTION = 0.0025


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
