"""Grasp planners: ``policy(frame) -> Plan`` (ranked image grasps), the same call for a
network, the baselines and the oracle (VGN's one planner interface).

* :class:`ModelPolicy`: a grasp network through :class:`egagrasp.engine.predict.Predictor`.
* :class:`OraclePolicy`: privileged — samples candidates on the true mask and depth, simulates
  each from the saved physics state exactly as the benchmark will execute it, and returns one
  that succeeds (an upper bound for this gripper, camera and protocol).
* :class:`RandomPolicy`: a random pixel, angle and opening anywhere in the image.
* :class:`AnalyticPolicy`: depth only, plus the calibrated table plane: the highest object
  above the table, grasped across its principal (minor) axis at its centroid.

:func:`sample_candidates` is the candidate sampler shared by the oracle and dataset
generation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from egagrasp.grasp import geometry

from .gripper import MAX_OPENING, PAD_WIDTH, Gripper, attempt_grasp
from .world import World

POLICIES = ("oracle", "random", "analytic")


@dataclass
class Plan:
    """Ranked grasps of one frame: (K, 5) pixels (best first) and their scores."""

    grasps: np.ndarray
    scores: np.ndarray
    ms: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def best(self) -> np.ndarray | None:
        return self.grasps[0] if len(self.grasps) else None


def _empty(ms: float = 0.0, **info) -> Plan:
    return Plan(np.zeros((0, 5)), np.zeros(0), ms, dict(info))


def px_per_m(intrinsics, depth: float) -> float:
    return float(intrinsics.fx) / float(depth)


# ------------------------------------------------------------------------- candidates


def _chords(mask: np.ndarray, centres: np.ndarray, angles: np.ndarray, max_px: float,
            step: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Extent of ``mask`` along each grasp's opening axis through its centre.

    Returns (length px, offset px of the chord's midpoint from the centre along the axis);
    NaN where the chord reaches the image border or exceeds ``max_px``.
    """
    h, w = mask.shape
    t = np.arange(step, max_px / 2 + 2 * step, step)
    axis = geometry.opening_axis(angles)  # (n, 2)
    ends = []
    for sign in (1.0, -1.0):
        pts = centres[:, None, :] + sign * t[None, :, None] * axis[:, None, :]
        c = np.rint(pts[..., 0]).astype(int)
        r = np.rint(pts[..., 1]).astype(int)
        inside = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        on = np.zeros(inside.shape, bool)
        on[inside] = mask[r[inside], c[inside]]
        off = ~on
        first = np.where(off.any(1), off.argmax(1), -1)  # first step off the mask
        bad = (first < 0) | ~inside[np.arange(len(first)), np.maximum(first, 0)]
        e = np.where(bad, np.nan, t[np.maximum(first, 0)] - step / 2)
        ends.append(e)
    length = ends[0] + ends[1]
    offset = (ends[0] - ends[1]) / 2
    return length, offset


def _executed_width(grasps: np.ndarray, depth: np.ndarray, intrinsics, T_world_camera,
                    approach: str) -> np.ndarray:
    """Metric width (m) of each image grasp as a trial executes it (inf without depth)."""
    from egagrasp.camera import NoDepthError, grasp_to_pose

    out = np.full(len(grasps), np.inf)
    for i, g in enumerate(grasps):
        try:
            out[i] = grasp_to_pose(g, depth, intrinsics, T_world_camera, approach=approach).width_m
        except NoDepthError:
            pass
    return out


def sample_candidates(seg: np.ndarray, depth: np.ndarray, intrinsics, bodies, rng,
                      n: int = 64, margin_m: float = 0.005,
                      max_opening_m: float = MAX_OPENING - 0.02,
                      axis_fraction: float = 0.5, T_world_camera=None,
                      approach: str = "vertical") -> tuple[np.ndarray, np.ndarray]:
    """Candidate grasps on the objects' masks: (grasps (M, 5) px, target body ids (M,)).

    Per candidate: an object (uniformly among the visible ones), a centre pixel on its
    (eroded) mask, an angle — with probability ``axis_fraction`` its mask's minor axis ±15°,
    else uniform — and the opening = the mask's chord along that axis + ``margin_m`` each
    side, the centre moved to the chord's middle (antipodal contacts on the silhouette).
    Candidates whose chord leaves the image or exceeds ``max_opening_m``, or whose moved
    centre is off the object, are dropped, so M ≤ ``n``.  Jaw = the finger pad width in
    pixels.

    The chord is measured at one scale (px per metre at the object's median depth), which
    is the executed width only for a camera looking straight down.  Given the camera pose
    ``T_world_camera``, each candidate's width is also measured as the trial will execute
    it (:func:`egagrasp.camera.grasp_to_pose` with ``approach``, on ``depth``) and those
    wider than ``max_opening_m`` are dropped too: on a tilted camera a chord along the
    image's vertical is foreshortened (÷ cos tilt), so without this check a 75°-tilted
    view's labels open wider than the gripper can (measured in docs/model-card.md).
    """
    seg = np.asarray(seg)
    visible = [b for b in bodies if (seg == b).sum() >= 30]
    if not visible or n <= 0:
        return np.zeros((0, 5)), np.zeros(0, dtype=int)
    grasps, targets = [], []
    kernel = np.ones((3, 3), np.uint8)
    per = np.bincount(rng.integers(len(visible), size=n), minlength=len(visible))
    for b, k in zip(visible, per, strict=True):
        if k == 0:
            continue
        mask = seg == b
        core = cv2.erode(mask.astype(np.uint8), kernel) > 0
        rows, cols = np.nonzero(core if core.sum() >= 10 else mask)
        pick = rng.integers(len(rows), size=k)
        centres = np.column_stack([cols[pick], rows[pick]]).astype(np.float64)
        ys, xs = np.nonzero(mask)
        pts = np.column_stack([xs, ys]).astype(np.float64)
        cov = np.cov((pts - pts.mean(0)).T) if len(pts) > 2 else np.eye(2)
        evals, evecs = np.linalg.eigh(cov)
        minor = evecs[:, 0]  # (dx, dy) of the smallest spread
        minor_angle = float(np.arctan2(-minor[1], minor[0]))
        use_axis = rng.random(k) < axis_fraction
        angles = np.where(use_axis, minor_angle + rng.normal(0, np.deg2rad(15), k),
                          rng.uniform(-np.pi / 2, np.pi / 2, k))
        angles = geometry.wrap_angle(angles)
        z = np.nanmedian(np.where(mask, depth, np.nan))
        ppm = px_per_m(intrinsics, z if np.isfinite(z) else 0.8)
        length, offset = _chords(mask, centres, angles, max_opening_m * ppm)
        ok = np.isfinite(length) & (length > 2)
        axis = geometry.opening_axis(angles)
        centres = centres + np.nan_to_num(offset)[:, None] * axis
        opening = length + 2 * margin_m * ppm
        ok &= opening <= max_opening_m * ppm
        c = np.clip(np.rint(centres).astype(int), 0, [mask.shape[1] - 1, mask.shape[0] - 1])
        ok &= mask[c[:, 1], c[:, 0]]  # the moved centre must still be on the object
        g = np.column_stack([centres, angles, opening, np.full(k, PAD_WIDTH * ppm)])[ok]
        if T_world_camera is not None and len(g):
            g = g[_executed_width(g, depth, intrinsics, T_world_camera, approach)
                  <= max_opening_m]
        grasps.append(g)
        targets.append(np.full(len(g), b, dtype=int))
    if not grasps:
        return np.zeros((0, 5)), np.zeros(0, dtype=int)
    g, t = np.concatenate(grasps), np.concatenate(targets)
    order = rng.permutation(len(g))
    return g[order], t[order]


# ---------------------------------------------------------------------------- policies


class RandomPolicy:
    """A uniformly random pixel, angle and opening (0.02–0.14 m at the table's depth)."""

    name = "random"

    def __init__(self, rng: np.random.Generator | None = None) -> None:
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def __call__(self, frame) -> Plan:
        t0 = time.perf_counter()
        k = frame.intrinsics
        z = float(np.nanmedian(frame.depth)) if np.isfinite(frame.depth).any() else 0.8
        ppm = px_per_m(k, z)
        g = np.array([self.rng.uniform(0, k.width - 1), self.rng.uniform(0, k.height - 1),
                      self.rng.uniform(-np.pi / 2, np.pi / 2),
                      self.rng.uniform(0.02, MAX_OPENING) * ppm, PAD_WIDTH * ppm])
        return Plan(g[None], np.ones(1), 1000 * (time.perf_counter() - t0))


class AnalyticPolicy:
    """Principal axis of the top object, from depth and the known table plane only.

    Foreground = pixels ≥ ``min_height`` closer than the table plane; the top object = the
    pixels within ``slab`` m of the closest foreground point, connected to it; the grasp is at
    their centroid, across the minor principal axis, opening = their extent along it (or the
    whole foreground's chord there, when that is longer and fits the gripper) + 1 cm.
    """

    name = "analytic"

    def __init__(self, table_depth: np.ndarray, min_height: float = 0.01,
                 slab: float = 0.03, margin_m: float = 0.005) -> None:
        self.table_depth = np.asarray(table_depth, dtype=np.float32)
        self.min_height = float(min_height)
        self.slab = float(slab)
        self.margin_m = float(margin_m)

    def __call__(self, frame) -> Plan:
        t0 = time.perf_counter()
        d = np.asarray(frame.depth, dtype=np.float32)
        with np.errstate(invalid="ignore"):
            fg = np.isfinite(d) & (d < self.table_depth - self.min_height)
        fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
        if fg.sum() < 20:
            return _empty(1000 * (time.perf_counter() - t0), why="no foreground")
        dz = np.where(fg, d, np.inf)
        r0, c0 = np.unravel_index(np.argmin(dz), d.shape)
        top = fg & (d < d[r0, c0] + self.slab)
        n, labels = cv2.connectedComponents(top.astype(np.uint8))
        region = labels == labels[r0, c0]
        if region.sum() < 10:  # a speck: take the largest top component instead
            sizes = np.bincount(labels[top].ravel(), minlength=n)
            sizes[0] = 0
            region = labels == int(np.argmax(sizes))
        ys, xs = np.nonzero(region)
        pts = np.column_stack([xs, ys]).astype(np.float64)
        centre = pts.mean(0)
        evals, evecs = np.linalg.eigh(np.cov((pts - centre).T) + 1e-6 * np.eye(2))
        minor = evecs[:, 0]
        angle = float(geometry.wrap_angle(np.arctan2(-minor[1], minor[0])))
        proj = (pts - centre) @ minor
        z = float(np.median(d[region]))
        ppm = px_per_m(frame.intrinsics, z)
        extent = float(proj.max() - proj.min() + 1)
        # the whole silhouette below the top slab may be wider: use the foreground's chord
        # through the centre when it still fits the gripper (touching neighbours make it
        # too long, then the top slab's extent is all we have)
        max_px = (MAX_OPENING - 0.02 - 2 * self.margin_m) * ppm
        chord, offset = _chords(fg, centre[None], np.array([angle]), max_px)
        if np.isfinite(chord[0]) and chord[0] > extent:
            extent = float(chord[0])
            centre = centre + offset[0] * geometry.opening_axis(angle)
        opening = extent + 2 * self.margin_m * ppm
        g = np.array([centre[0], centre[1], angle, opening, PAD_WIDTH * ppm])
        return Plan(g[None], np.ones(1), 1000 * (time.perf_counter() - t0))


class OraclePolicy:
    """Privileged planner: a sampled candidate that succeeds when simulated (module doc).

    Each candidate is executed from the current physics state exactly as the benchmark will
    execute the returned grasp (same depth image, approach and protocol) and the state is
    restored; the first success is returned (then the other candidates, unranked).
    """

    name = "oracle"

    def __init__(self, world: World, gripper: Gripper, rng: np.random.Generator | None = None,
                 candidates: int = 48, approach: str = "vertical", use: str = "depth") -> None:
        self.world, self.gripper = world, gripper
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.candidates = int(candidates)
        self.approach = approach
        self.use = use  # which frame depth the executor will use: depth | perfect_depth

    def __call__(self, frame) -> Plan:
        t0 = time.perf_counter()
        bodies = frame.info.get("bodies", list(self.world.objects))
        grasps, _ = sample_candidates(frame.seg, frame.perfect_depth, frame.intrinsics,
                                      bodies, self.rng, self.candidates,
                                      T_world_camera=frame.T_world_camera,
                                      approach=self.approach)
        depth = getattr(frame, self.use)
        state = self.world.save_state()
        found = -1
        tried = 0
        try:
            for i, g in enumerate(grasps):
                tried += 1
                # every trial (and the caller's execution after us) starts from a restore:
                # pybullet is deterministic from a restored state, not across a restore
                self.world.restore_state(state)
                res, _ = attempt_grasp(self.world, self.gripper, g, depth, frame.intrinsics,
                                       frame.T_world_camera, self.approach)
                if res.success:
                    found = i
                    break
        finally:
            self.world.restore_state(state)
            self.world.remove_state(state)
        ms = 1000 * (time.perf_counter() - t0)
        if len(grasps) == 0:
            return _empty(ms, tried=0)
        order = np.r_[found, np.delete(np.arange(len(grasps)), found)] if found >= 0 \
            else np.arange(len(grasps))
        scores = np.zeros(len(grasps))
        if found >= 0:
            scores[0] = 1.0
        return Plan(grasps[order], scores, ms, {"tried": tried, "verified": found >= 0})


class ModelPolicy:
    """A grasp network through :class:`egagrasp.engine.predict.Predictor`."""

    def __init__(self, predictor, top_k: int = 5, name: str = "model") -> None:
        self.predictor = predictor
        self.top_k = int(top_k)
        self.name = name

    @classmethod
    def from_files(cls, weights: str | None, model: str | None = None,
                   device: str = "cpu", **kwargs) -> ModelPolicy:
        """``weights`` = an egagrasp checkpoint (``model`` optional) or a published state
        dict of ``model``; no weights = ``model`` freshly built (untrained: smoke tests)."""
        from egagrasp.engine.predict import Predictor, load_model

        if weights:
            net = load_model(weights, model)
        else:
            if model is None:
                raise ValueError("give --weights FILE (and --model NAME for published weights)")
            from egagrasp import models
            from egagrasp.preprocessing import Preprocessing

            net = models.build(model)
            if getattr(net, "preprocessing", None) is None:
                net.preprocessing = Preprocessing()
        name = model or (getattr(net, "model_config", None) or {}).get("name", "model")
        return cls(Predictor(net, device=device, **kwargs), name=name)

    def __call__(self, frame) -> Plan:
        t0 = time.perf_counter()
        from egagrasp.engine.predict import camera_kwargs

        pred = self.predictor.predict(frame.rgb, frame.depth, top_k=self.top_k,
                                      **camera_kwargs(self.predictor, frame.intrinsics,
                                                      collision_check=True))
        ms = 1000 * (time.perf_counter() - t0)
        return Plan(np.asarray(pred.grasps), np.asarray(pred.scores), ms,
                    {"ms_network": pred.ms_network})


def make_policy(name: str, world: World, gripper: Gripper, camera,
                rng: np.random.Generator, **options):
    """A baseline policy by name (``oracle`` | ``random`` | ``analytic``)."""
    if name == "oracle":
        return OraclePolicy(world, gripper, rng, **options)
    if name == "random":
        return RandomPolicy(rng)
    if name == "analytic":
        return AnalyticPolicy(camera.table_depth())
    raise ValueError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}")
