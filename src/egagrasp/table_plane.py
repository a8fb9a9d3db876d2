"""The support plane of a depth frame: the robust fit and the plane kept for a fixed camera.

:func:`fit_table` / :func:`fit_plane` fit the dominant plane (the table, a bin's floor) of a
frame's points — RANSAC, then least squares on the inliers, then a quadratic bend — and return
a :class:`SupportPlane`.  :class:`PlaneCache` keeps a fixed camera's plane between frames and
checks each new frame against it cheaply (thresholds :data:`REUSE_SAMPLE`,
:data:`REUSE_MIN_SHARE`, :data:`REUSE_MAX_DRIFT`, :data:`REUSE_MIN_VALID`,
:data:`PLANE_THRESHOLD`).  Also here, because the fit and the cache need them: the sub-grid
reading of a frame (:func:`_z_grid`, :func:`_deproject_flat`), the plane's axes
(:func:`_plane_axes`) and the per-pixel projection factors of a sub-grid onto the plane
(:func:`_grid_terms`).  :mod:`egagrasp.topdown` builds the view on top of this module and
re-exports its public names (``egagrasp.topdown.fit_table``, ``topdown.PlaneCache``, …).

Frames as in :mod:`egagrasp.topdown`: ``p_camera`` in the OpenCV camera frame, the plane
``n·p + offset = height`` with ``n`` pointing towards the camera.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from egagrasp.camera import CameraIntrinsics

__all__ = [
    "PLANE_THRESHOLD", "REUSE_MAX_DRIFT", "REUSE_MIN_SHARE", "REUSE_MIN_VALID", "REUSE_SAMPLE",
    "PlaneCache", "SupportPlane", "fit_plane", "fit_table",
]


class _Scratch:
    """Work arrays of the view, reused across calls (issue 26).

    A fresh multi-megabyte temporary costs its page faults on every frame (measured on the
    1280×720 frame: ~4,600 faults, about as long as the arithmetic, on a busy 2-core machine);
    one reused from the last frame costs none.  :meth:`lend` lends the calling thread a set
    of named buffers for the duration of a ``with`` block (a view); :meth:`get` inside it
    hands out a view of the named buffer, grown to the largest size asked for so far, valid
    until the block ends or the same name is asked for again.  Outside a block :meth:`get`
    is ``np.empty``.  Sets are kept for reuse in a small pool, so the memory follows how many
    views run at the same time (one in a planner or the service), not how many threads ever
    built one.
    """

    #: sets kept for reuse (more views at once than this allocate their own)
    KEEP = 4

    def __init__(self) -> None:
        self._local = threading.local()
        self._lock = threading.Lock()
        self._free: list[dict[str, np.ndarray]] = []

    @contextmanager
    def lend(self) -> Iterator[None]:
        if getattr(self._local, "arrays", None) is not None:  # already inside one
            yield
            return
        with self._lock:
            arrays = self._free.pop() if self._free else {}
        self._local.arrays = arrays
        try:
            yield
        finally:
            self._local.arrays = None
            with self._lock:
                if len(self._free) < self.KEEP:
                    self._free.append(arrays)

    def get(self, name: str, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        arrays = getattr(self._local, "arrays", None)
        if arrays is None:
            return np.empty(shape, dtype)
        n = int(np.prod(shape))
        a = arrays.get(name)
        if a is None or a.dtype != dtype or a.size < n:
            a = arrays[name] = np.empty(n, dtype)
        return a[:n].reshape(shape)


#: the view's work arrays (:class:`_Scratch`)
SCRATCH = _Scratch()

#: ``range_to_z``'s per-pixel norm of the last few cameras: (intrinsics, shape) → H×W float64
_RANGE_NORMS: dict[tuple, np.ndarray] = {}
_RANGE_NORMS_LOCK = threading.Lock()


def _range_norm(k: CameraIntrinsics, shape: tuple[int, int]) -> np.ndarray:
    """sqrt(u² + v² + 1) of every pixel (:func:`~egagrasp.topdown.range_to_z`'s arithmetic),
    computed once per camera and image size."""
    key = ((k.fx, k.fy, k.cx, k.cy), tuple(shape))
    norm = _RANGE_NORMS.get(key)
    if norm is None:
        u = (np.arange(shape[1]) - k.cx) / k.fx
        v = (np.arange(shape[0]) - k.cy) / k.fy
        norm = np.sqrt(u[None, :] ** 2 + v[:, None] ** 2 + 1.0)
        norm.flags.writeable = False
        with _RANGE_NORMS_LOCK:
            while len(_RANGE_NORMS) >= 4:
                _RANGE_NORMS.pop(next(iter(_RANGE_NORMS)))
            _RANGE_NORMS[key] = norm
    return norm


def _frame_z(depth: np.ndarray, k: CameraIntrinsics, depth_is_range: bool) -> np.ndarray:
    """A float32 frame as full-resolution z-depth (m): ``depth`` itself, or a range image
    converted with :func:`~egagrasp.topdown.range_to_z`'s arithmetic into a work array
    (:data:`SCRATCH`: valid inside the caller's ``SCRATCH.lend()``)."""
    if not depth_is_range:
        return depth
    d64 = SCRATCH.get("range_z64", depth.shape, np.float64)
    np.divide(depth, _range_norm(k, depth.shape), out=d64)
    z = SCRATCH.get("range_z", depth.shape, np.float32)
    np.copyto(z, d64, casting="same_kind")
    return z


def _deproject_flat(d: np.ndarray, flat: np.ndarray, stride: int, k: CameraIntrinsics
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels ``flat`` (row-major indices into the ``stride``-th sub-grid ``d``) → (points
    (N, 3) float64, rows, cols of the full image): the same arithmetic as ever, so a point
    deprojected here is bit-identical wherever it is deprojected."""
    rows, cols = np.divmod(flat, d.shape[1])
    z = d[rows, cols].astype(np.float64)
    rows, cols = rows * stride, cols * stride
    x = (cols - k.cx) / k.fx * z
    y = (rows - k.cy) / k.fy * z
    return np.column_stack([x, y, z]), rows, cols


def _z_grid(depth: np.ndarray, k: CameraIntrinsics, depth_is_range: bool, stride: int = 1
            ) -> tuple[np.ndarray, np.ndarray]:
    """The ``stride``-th sub-grid of a frame as (z-depth float32 m, valid mask): valid = a
    reading inside 5 cm–10 m (as :func:`~egagrasp.topdown._valid_z`, without writing NaNs).
    A range image is converted on the sub-grid only, with
    :func:`~egagrasp.topdown.range_to_z`'s arithmetic."""
    d = depth[::stride, ::stride]
    if depth_is_range:
        u = ((np.arange(depth.shape[1]) - k.cx) / k.fx)[::stride]
        v = ((np.arange(depth.shape[0]) - k.cy) / k.fy)[::stride]
        norm = np.sqrt(u[None, :] ** 2 + v[:, None] ** 2 + 1.0)
        d = (d.astype(np.float64) / norm).astype(np.float32)
    with np.errstate(invalid="ignore"):
        return d, (d > 0.05) & (d < 10.0)


def _plane_axes(normal: np.ndarray) -> np.ndarray:
    """Rows x_v, y_v, n: x_v = the camera x axis projected on the plane, y_v = −n × x_v."""
    n = normal / np.linalg.norm(normal)
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(x) < 1e-6:  # camera x along the normal: use y instead
        x = np.array([0.0, 1.0, 0.0]) - n[1] * n
    x /= np.linalg.norm(x)
    y = np.cross(-n, x)  # viewing direction −n, right-handed like the camera (z × x = y)
    return np.stack([x, y, n])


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
    :func:`~egagrasp.topdown.topdown_view` filters depth), without building the view: a
    set-up check.

    Raises:
        ValueError: fewer than 100 valid depth pixels, or no plane.
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth must be H×W, got shape {d.shape}")
    s = max(1, int(stride))
    zs, valid = _z_grid(d, intrinsics, depth_is_range, s)
    flat = np.flatnonzero(valid)
    if len(flat) < 100:
        raise ValueError(f"depth has only {len(flat)} valid pixels (every {stride}th): no "
                         "table to fit")
    return _fit_pixels(zs, flat, s, intrinsics, None, bend=False)


def _fit_pixels(zs: np.ndarray, flat: np.ndarray, stride: int, k: CameraIntrinsics,
                rng: np.random.Generator | None, bend: bool = True, sample: int = 4000,
                table: PlaneCache | None = None, key: tuple = ()) -> SupportPlane:
    """:func:`fit_plane` of the points of sub-grid pixels ``flat`` (as
    :func:`_deproject_flat`), deprojecting only the ``sample`` it draws: the same random
    draws, so the same plane as fitting all the deprojected points.  ``table``: keep the
    plane and the table pixels of its sample there (under ``key``) for the next frames."""
    if len(flat) < 3:
        raise ValueError("too few valid depth points to fit the support plane (need ≥ 3)")
    rng = rng if rng is not None else np.random.default_rng(0)
    pick = rng.choice(len(flat), size=min(sample, len(flat)), replace=False)
    sub, rows, cols = _deproject_flat(zs, flat[pick], stride, k)
    plane = _fit_sample(sub, rng, bend=bend)
    if table is not None:
        table.keep(plane, sub, rows, cols, k, key)
    return plane


#: :class:`PlaneCache`'s check: at most this many table pixels of the fit's sample are kept
REUSE_SAMPLE = 1024
#: keep the plane while at least this share of the kept table pixels that have depth in the
#: new frame still lie within the RANSAC band (:data:`PLANE_THRESHOLD`) of it (1.0 at fit)
REUSE_MIN_SHARE = 0.8
#: … and the table under them moved by at most this (m): a plane fitted to their residuals,
#: at the farthest of them
REUSE_MAX_DRIFT = 0.003
#: … and at least this share of them has a valid depth reading
REUSE_MIN_VALID = 0.5
#: the RANSAC inlier band of the plane fit (m)
PLANE_THRESHOLD = 0.015


class PlaneCache:
    """The support plane of one fixed camera, kept between frames:
    :func:`~egagrasp.topdown.topdown_view` (``table=``) checks each new frame against it
    cheaply and fits a new one only where the check fails.  The planner
    (:class:`egagrasp.plan.GraspPlanner`, hence ``run`` and ``serve``) holds one; datasets
    and evaluation, whose frames are unrelated, pass none and fit every frame.

    The check (:meth:`check`): at fit time the first ``sample`` (:data:`REUSE_SAMPLE`) points
    of the fit's random sample that lie within the RANSAC band (:data:`PLANE_THRESHOLD`,
    1.5 cm) of the fitted surface are kept as pixels (the table's pixels: their share within
    the band is 1 at fit time).  A new frame's depth is read at those pixels only and their
    heights above the kept (bent) surface computed.  The plane is kept when

    1. at least ``min_valid`` (:data:`REUSE_MIN_VALID`, 50 %) of them have a valid depth,
    2. at least ``min_share`` (:data:`REUSE_MIN_SHARE`, 80 %) of those still lie within the
       band (objects put on the table cover a few of them; a moved table takes them all out
       of it), and
    3. the *drift* — a least-squares plane ``a + b·x + c·y`` through the heights of those
       inliers, minus the same fit at fit time (the bend leaves ~0.5 mm), evaluated at the
       farthest of them — is at most ``max_drift``
       (:data:`REUSE_MAX_DRIFT`, 3 mm): a table raised or lowered by ≥ 3 mm, or tilted by
       ≥ about 0.5° over a 40 cm view, is refitted.

    Otherwise the frame is fitted as without a cache (the same random draws, so the same
    plane as a fresh fit) and the new plane and its pixels are kept.  A kept plane is also
    dropped for a frame of another camera (intrinsics, image size, range vs z-depth) or
    workspace.  Where the plane is kept the map's heights differ from a fresh fit's by about
    the drift the check allows (≤ 3 mm + the fit's own frame-to-frame noise).  The check
    reads ``sample`` depth values and solves one 3×3 system; a fit deprojects 4,000 points
    and scores each against 256 hypotheses.  The kept plane also keeps the per-pixel
    projection factors of its sub-grid (:meth:`grid_terms`; the same values).

    Attributes:
        plane: the kept :class:`SupportPlane` (None before the first fit).
        fitted, kept: how many frames fitted a plane / reused the kept one.
        last: what the last frame did: ``plane`` (``"fitted"`` or ``"kept"``), ``why`` (the
            failed condition of a refit), ``points`` (depth readings the check took),
            ``share`` and ``drift_m`` where measured.
    """

    def __init__(self, sample: int = REUSE_SAMPLE, min_share: float = REUSE_MIN_SHARE,
                 max_drift: float = REUSE_MAX_DRIFT, min_valid: float = REUSE_MIN_VALID,
                 threshold: float = PLANE_THRESHOLD) -> None:
        if int(sample) < 16:
            raise ValueError(f"sample must be ≥ 16 table pixels, got {sample}")
        if not (0 < min_share <= 1 and 0 < min_valid <= 1):
            raise ValueError(f"min_share and min_valid are shares in (0, 1], got {min_share}, "
                             f"{min_valid}")
        if not (max_drift > 0 and threshold > 0):
            raise ValueError(f"max_drift and threshold must be positive metres, got "
                             f"{max_drift}, {threshold}")
        self.sample, self.min_share, self.min_valid = int(sample), min_share, min_valid
        self.max_drift, self.threshold = float(max_drift), float(threshold)
        self.plane: SupportPlane | None = None
        self.fitted = self.kept = 0
        self.last: dict[str, Any] = {}
        self._key: tuple = ()
        self._rows = self._cols = np.zeros(0, np.int64)
        self._coef = np.zeros((0, 3))
        self._tilt0 = np.zeros(3)
        self._terms: tuple | None = None
        self._axes: np.ndarray | None = None

    def clear(self) -> None:
        """Forget the kept plane (the next frame is fitted)."""
        self.plane, self._key, self._terms, self._axes = None, (), None, None
        self._rows = self._cols = np.zeros(0, np.int64)
        self._coef = np.zeros((0, 3))

    def keep(self, plane: SupportPlane, p_camera: np.ndarray, rows: np.ndarray,
             cols: np.ndarray, k: CameraIntrinsics, key: tuple = ()) -> None:
        """Keep ``plane``, fitted to the points ``p_camera`` (N, 3) of pixels (``rows``,
        ``cols``, full-image), and the first :attr:`sample` of them within the band."""
        self.fitted += 1
        self.last = {**self.last, "plane": "fitted"}
        inl = np.flatnonzero(np.abs(plane.height(p_camera)) < self.threshold)[:self.sample]
        if len(inl) < 16:  # nothing to check a next frame against: fit every frame
            self.clear()
            return
        r, c = rows[inl], cols[inl]
        rays = np.column_stack([(c - k.cx) / k.fx, (r - k.cy) / k.fy, np.ones(len(r))])
        # per pixel: plane x, plane y and n·p of its point, per metre of z
        self._axes = _plane_axes(plane.normal)
        self._axes.flags.writeable = False  # shared by the views of the kept plane
        self._coef = rays @ self._axes.T
        self._rows, self._cols = r, c
        self.plane, self._key, self._terms = plane, key, None
        # the residual tilt of these pixels at fit time (the bend's fit leaves ~0.5 mm):
        # the drift is measured from it, so the fitted frame itself has none
        z = p_camera[inl, 2]
        self._tilt0 = self._residual_tilt(z * self._coef[:, 0], z * self._coef[:, 1],
                                          plane.height(p_camera[inl]))[1]

    def _residual_tilt(self, x: np.ndarray, y: np.ndarray, h: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) terms [1, x, y] and the least-squares ``a, b, c`` of ``h ≈ a + b·x + c·y``
        (3×3 normal equations)."""
        a = np.column_stack([np.ones(len(x)), x, y])
        return a, _lstsq_small(a, h)

    def axes(self) -> np.ndarray:
        """:func:`_plane_axes` of the kept plane (computed when it was kept)."""
        if self._axes is None:
            self._axes = _plane_axes(self.plane.normal)
            self._axes.flags.writeable = False
        return self._axes

    def grid_terms(self, shape: tuple[int, int], stride: int, k: CameraIntrinsics,
                   axes: np.ndarray) -> tuple:
        """:func:`_grid_terms` of the kept plane for a ``stride``-th sub-grid of ``shape``,
        computed once per plane, grid and camera (the last one only)."""
        key = (tuple(shape), int(stride), (k.fx, k.fy, k.cx, k.cy))
        if self._terms is None or self._terms[0] != key:
            self._terms = (key, _grid_terms(shape, stride, k, self.plane, axes))
        return self._terms[1]

    def check(self, z: np.ndarray, valid: np.ndarray | None, key: tuple = ()
              ) -> SupportPlane | None:
        """The kept plane if the frame (full-resolution z-depth ``z`` m and its ``valid``
        mask, as :func:`~egagrasp.topdown.topdown_view` reads them; None = a reading inside
        5 cm–10 m, tested at the kept pixels only) still fits it (class doc), else None (and
        ``last["why"]`` says which condition failed)."""
        self.last = {"plane": "fitted", "points": 0}
        if self.plane is None:
            self.last["why"] = "no plane kept yet"
            return None
        if key != self._key:
            self.last["why"] = "another camera or workspace"
            return None
        n = len(self._rows)
        zz = z[self._rows, self._cols]
        if valid is None:
            with np.errstate(invalid="ignore"):
                ok = (zz > 0.05) & (zz < 10.0)
        else:
            ok = valid[self._rows, self._cols]
        zz = zz[ok].astype(np.float64)
        self.last["points"] = n
        if len(zz) < self.min_valid * n:
            self.last["why"] = (f"{len(zz)} of the {n} table pixels have depth (< "
                                f"{self.min_valid:.0%})")
            return None
        cf = self._coef[ok]
        x, y = zz * cf[:, 0], zz * cf[:, 1]
        h = zz * cf[:, 2] + self.plane.offset - self.plane.bend(x, y)
        inl = np.abs(h) < self.threshold
        share = float(inl.mean())
        self.last["share"] = round(share, 4)
        if share < self.min_share:
            self.last["why"] = (f"{share:.0%} of the table pixels lie within "
                                f"{1000 * self.threshold:g} mm of the kept plane (< "
                                f"{self.min_share:.0%})")
            return None
        a, tilt = self._residual_tilt(x[inl], y[inl], h[inl])
        drift = float(np.abs(a @ (tilt - self._tilt0)).max())
        self.last["drift_m"] = round(drift, 5)
        if drift > self.max_drift:
            self.last["why"] = (f"the table moved by {1000 * drift:.1f} mm under the kept "
                                f"plane (> {1000 * self.max_drift:g} mm)")
            return None
        self.kept += 1
        self.last["plane"] = "kept"
        return self.plane


def _quad_terms(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones_like(x), x, y, x * x, x * y, y * y])


def fit_plane(points: np.ndarray, rng: np.random.Generator | None = None,
              iterations: int = 256, threshold: float = 0.015, sample: int = 4000,
              bend: bool = True) -> SupportPlane:
    """Dominant plane of ``points`` (N, 3) (camera frame): RANSAC, then least squares, then
    (``bend``) a quadratic bend of the surface fitted to the points near it.

    The support surface is taken to be the plane with the most points (the table, a bin's
    floor); give ``plane=`` to :func:`~egagrasp.topdown.topdown_view` where that is not true.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 3:
        raise ValueError("too few valid depth points to fit the support plane (need ≥ 3)")
    rng = rng if rng is not None else np.random.default_rng(0)
    sub = p[rng.choice(len(p), size=min(sample, len(p)), replace=False)]
    return _fit_sample(sub, rng, iterations, threshold, bend)


def _dot3(p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """``p @ n`` for (N, 3) points and one 3-vector, element-wise (no threaded BLAS call:
    on a busy machine OpenBLAS's threads cost more than the product)."""
    return p[:, 0] * n[0] + p[:, 1] * n[1] + p[:, 2] * n[2]


def _quad_eval(c: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``_quad_terms(x, y) @ c`` element-wise."""
    return c[0] + c[1] * x + c[2] * y + c[3] * x * x + c[4] * x * y + c[5] * y * y


def _lstsq_small(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least squares of a tall (N, k) system through its k×k normal equations (k ≤ 6; the
    terms are metres, well conditioned): LAPACK's gelsd on the tall matrix is threaded."""
    ata = a.T @ a
    atb = a.T @ b
    return np.linalg.lstsq(ata, atb, rcond=None)[0]


def _ransac_best(sub: np.ndarray, n: np.ndarray, off: np.ndarray, threshold: float,
                 block: int = 128) -> int:
    """``argmax((|sub @ n.T + off| < threshold).sum(axis=0))`` (the hypothesis with the most
    inliers) in blocks of points: each block's product (homogeneous points × [n; off]) is
    small enough for a single-threaded BLAS call and stays in cache."""
    nb = -(-len(sub) // block)
    s4 = np.full((nb * block, 4), np.nan)  # padding rows: NaN is never an inlier
    s4[:len(sub), :3], s4[:len(sub), 3] = sub, 1.0
    n4 = np.empty((4, len(n)))
    n4[:3], n4[3] = n.T, off
    d = np.empty((block, len(n)))
    hit = np.empty((block, len(n)), bool)
    acc = np.zeros((block, len(n)), np.int32)  # per-row tallies, summed once at the end
    for s in range(0, nb * block, block):
        np.matmul(s4[s:s + block], n4, out=d)
        np.abs(d, out=d)
        np.less(d, threshold, out=hit)
        acc += hit
    return int(np.argmax(acc.sum(axis=0)))


def _fit_sample(sub: np.ndarray, rng: np.random.Generator, iterations: int = 256,
                threshold: float = 0.015, bend: bool = True) -> SupportPlane:
    """:func:`fit_plane` on its drawn sample ``sub`` (S, 3), ``rng`` after the draw."""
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
    best = _ransac_best(sub, n, off, threshold)  # the hypothesis with the most inliers
    inl = np.abs(_dot3(sub, n[best]) + off[best]) < threshold
    for _ in range(2):  # least-squares refits on the inliers
        q = sub[inl]
        centre = q.mean(axis=0)
        qc = q - centre
        # the smallest principal axis (= the last right singular vector of q − centre)
        _, vecs = np.linalg.eigh(qc.T @ qc)
        normal = vecs[:, 0]
        if normal @ -centre < 0:
            normal = -normal
        offset = -float(normal @ centre)
        inl = np.abs(_dot3(sub, normal) + offset) < threshold
    curve = np.zeros(6)
    if bend and inl.sum() >= 50:
        ax = _plane_axes(normal)
        x, y, h = _dot3(sub, ax[0]), _dot3(sub, ax[1]), _dot3(sub, normal) + offset
        near = np.abs(h) < 2.5 * threshold
        for tol in (2.5 * threshold, 1.5 * threshold, threshold):
            if near.sum() < 50:
                break
            curve = _lstsq_small(_quad_terms(x[near], y[near]), h[near])
            r = h - _quad_eval(curve, x, y)
            near = np.abs(r) < tol
        inl = near
        # a bend of more than a few cm over the view is not a table: keep it flat
        span = np.abs(_quad_eval(curve, x[near], y[near])) if near.any() else np.zeros(1)
        if np.percentile(span, 95) > 0.05:
            curve, inl = np.zeros(6), np.abs(h) < threshold
    return SupportPlane(normal.astype(np.float64), offset, float(inl.mean()),
                        tuple(float(c) for c in curve))


def _grid_terms(shape: tuple[int, int], stride: int, k: CameraIntrinsics,
                plane: SupportPlane, axes: np.ndarray, scratch: bool = False
                ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """The per-pixel factors of :func:`~egagrasp.topdown._project_grid` for a
    ``stride``-th sub-grid of ``shape`` (H, W): ``(L, Q, X, Y)`` (each H×W float64, ``Q``
    None for a flat surface) with height = offset − c0 + z·(L − z·Q), x = z·X, y = z·Y.  They
    depend on the camera and the plane only, so a kept plane (:class:`PlaneCache`) keeps them
    too.  ``scratch``: written into work arrays (:data:`SCRATCH`) —
    a frame whose plane was fitted uses them once."""
    hs, ws = shape
    cu = (np.arange(ws) * stride - k.cx) / k.fx  # x / z of each column
    rv = (np.arange(hs) * stride - k.cy) / k.fy  # y / z of each row
    # x = z·X, y = z·Y with X = a[c] + b[r], Y = e[c] + f[r]; the flat height z·N + offset
    a, b = cu * axes[0, 0] + axes[0, 2], rv * axes[0, 1]
    e, f = cu * axes[1, 0] + axes[1, 2], rv * axes[1, 1]
    nc, nr = cu * axes[2, 0] + axes[2, 2], rv * axes[2, 1]
    c0, c1, c2, c3, c4, c5 = plane.curve
    # minus the bend c0 + z(c1 X + c2 Y) + z²(c3 X² + c4 XY + c5 Y²): h = offset − c0 +
    # z·(L − z·Q), L separable, Q = a row term + a column term + two rank-one products
    lc, lr = nc - c1 * a - c2 * e, nr - c1 * b - c2 * f
    def grid(name: str) -> np.ndarray:
        return SCRATCH.get(name, (hs, ws), np.float64) if scratch else np.empty((hs, ws))

    with np.errstate(invalid="ignore", over="ignore"):
        hg = np.add(lr[:, None], lc[None, :], out=grid("terms_l"))  # = np.add.outer
        q = None
        if c3 or c4 or c5:
            q = np.add((c3 * b * b + c4 * b * f + c5 * f * f)[:, None],
                       (c3 * a * a + c4 * a * e + c5 * e * e)[None, :], out=grid("terms_q"))
            t = grid("terms_t")
            q += np.multiply((2 * c3 * b + c4 * f)[:, None], a[None, :], out=t)
            q += np.multiply((c4 * b + 2 * c5 * f)[:, None], e[None, :], out=t)
        return (hg, q, np.add(b[:, None], a[None, :], out=grid("terms_x")),
                np.add(f[:, None], e[None, :], out=grid("terms_y")))
