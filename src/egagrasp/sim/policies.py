"""The simulator's grasp planners: each is a :class:`egagrasp.plan.GraspPlanner` — the one
planner ``egagrasp run``, ``serve`` and ``predict`` use — and returns its
:class:`~egagrasp.plan.Plan` (ranked 3-D grasps, poses in the world frame), so the network
and the baselines are planned, grounded in depth and refused the same way in the benchmark
and on the (simulated) robot.  Only :meth:`~egagrasp.plan.GraspPlanner.propose` (where the
ranked image grasps come from) differs:

* :class:`ModelPolicy`: a grasp network through :class:`egagrasp.engine.predict.Predictor`
  (the planner's own proposer; with its "no object above the support" check).
* :class:`OraclePolicy`: privileged — samples candidates on the true mask and depth, simulates
  each planned grasp from the saved physics state exactly as the benchmark will execute it,
  and ranks one that succeeds first (an upper bound for this gripper, camera and protocol).
* :class:`RandomPolicy`: a random pixel, angle and opening anywhere in the image.
* :class:`AnalyticPolicy`: depth only, plus the calibrated table plane: the highest object
  above the table, grasped across its principal (minor) axis at its centroid.

A simulated frame carries its exact camera pose (``frame.T_world_camera``): the policies use
it as the hand-eye calibration unless one is given, and approach vertically by default.  The
baselines do not run the support check (their figures stay those of their own rules).

:func:`sample_candidates` is the candidate sampler shared by the oracle and dataset
generation.
"""

from __future__ import annotations

import dataclasses
import time

import cv2
import numpy as np

from egagrasp.grasp import geometry
from egagrasp.plan import GraspPlanner, Plan, Proposal

from .gripper import MAX_OPENING, PAD_WIDTH, Gripper, execute_grasp
from .world import World

POLICIES = ("oracle", "random", "analytic")


def _none(**info) -> Proposal:
    return Proposal(np.zeros((0, 5)), np.zeros(0), None, dict(info))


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


class SimPolicy(GraspPlanner):
    """A :class:`~egagrasp.plan.GraspPlanner` for simulated frames (module doc): the camera
    pose defaults to the frame's ``T_world_camera``; approach vertical."""

    def __init__(self, predictor=None, *, top_k: int = 1, approach: str = "vertical",
                 require_object: bool = False, **options) -> None:
        super().__init__(predictor, top_k=top_k, approach=approach,
                         require_object=require_object, **options)

    def plan(self, frame, T_base_camera=None, approach=None) -> Plan:
        if T_base_camera is None and self.T_base_camera is None:
            T_base_camera = getattr(frame, "T_world_camera", None)
        return super().plan(frame, T_base_camera, approach)


class RandomPolicy(SimPolicy):
    """A uniformly random pixel, angle and opening (0.02–0.14 m at the table's depth)."""

    name = "random"

    def __init__(self, rng: np.random.Generator | None = None, **options) -> None:
        super().__init__(**options)
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def propose(self, frame, intrinsics, mask) -> Proposal:
        k = intrinsics
        z = float(np.nanmedian(frame.depth)) if np.isfinite(frame.depth).any() else 0.8
        ppm = px_per_m(k, z)
        g = np.array([self.rng.uniform(0, k.width - 1), self.rng.uniform(0, k.height - 1),
                      self.rng.uniform(-np.pi / 2, np.pi / 2),
                      self.rng.uniform(0.02, MAX_OPENING) * ppm, PAD_WIDTH * ppm])
        return Proposal(g[None], np.ones(1))


class AnalyticPolicy(SimPolicy):
    """Principal axis of the top object, from depth and the known table plane only.

    Foreground = pixels ≥ ``min_height`` closer than the table plane; the top object = the
    pixels within ``slab`` m of the closest foreground point, connected to it; the grasp is at
    their centroid, across the minor principal axis, opening = their extent along it (or the
    whole foreground's chord there, when that is longer and fits the gripper) + 1 cm.
    """

    name = "analytic"

    def __init__(self, table_depth: np.ndarray, min_height: float = 0.01,
                 slab: float = 0.03, margin_m: float = 0.005, **options) -> None:
        super().__init__(**options)
        self.table_depth = np.asarray(table_depth, dtype=np.float32)
        self.min_height = float(min_height)
        self.slab = float(slab)
        self.margin_m = float(margin_m)

    def propose(self, frame, intrinsics, mask) -> Proposal:
        d = np.asarray(frame.depth, dtype=np.float32)
        with np.errstate(invalid="ignore"):
            fg = np.isfinite(d) & (d < self.table_depth - self.min_height)
        fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0
        if fg.sum() < 20:
            return _none(why="no foreground")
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
        ppm = px_per_m(intrinsics, z)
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
        return Proposal(g[None], np.ones(1))


class OraclePolicy(SimPolicy):
    """Privileged planner: a sampled candidate that succeeds when simulated (module doc).

    The candidates are planned like any other grasps (depth at the centre → pose); each
    planned grasp is executed from the current physics state exactly as the benchmark will
    execute the returned best one (:func:`~.gripper.execute_grasp` of its pose) and the state
    is restored; the first success is ranked first (score 1), then the other candidates,
    unranked (score 0).
    """

    name = "oracle"

    def __init__(self, world: World, gripper: Gripper, rng: np.random.Generator | None = None,
                 candidates: int = 48, approach: str = "vertical", **options) -> None:
        super().__init__(top_k=max(int(candidates), 1), approach=approach, **options)
        self.world, self.gripper = world, gripper
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.n_candidates = int(candidates)
        self._sampling: tuple = (None, approach)  # (T, approach) of the plan being made

    def propose(self, frame, intrinsics, mask) -> Proposal:
        T, approach = self._sampling
        bodies = frame.info.get("bodies", list(self.world.objects))
        grasps, _ = sample_candidates(frame.seg, frame.perfect_depth, intrinsics,
                                      bodies, self.rng, self.n_candidates,
                                      T_world_camera=T, approach=approach)
        if len(grasps) == 0:
            return _none(tried=0, why="no candidate on the objects' masks")
        return Proposal(grasps, np.zeros(len(grasps)))

    def plan(self, frame, T_base_camera=None, approach=None) -> Plan:
        t0 = time.perf_counter()
        T = T_base_camera if T_base_camera is not None else (
            self.T_base_camera if self.T_base_camera is not None
            else getattr(frame, "T_world_camera", None))
        use = approach or self.approach
        if use == "auto":
            use = "vertical" if T is not None else "camera"
        self._sampling = (T, use)
        plan = super().plan(frame, T, use)
        if not plan.grasps:
            return plan
        state = self.world.save_state()
        found, tried = -1, 0
        try:
            for i, g in enumerate(plan.grasps):
                tried += 1
                # every trial (and the caller's execution after us) starts from a restore:
                # pybullet is deterministic from a restored state, not across a restore
                self.world.restore_state(state)
                if execute_grasp(self.world, self.gripper, g.pose).success:
                    found = i
                    break
        finally:
            self.world.restore_state(state)
            self.world.remove_state(state)
        n = len(plan.grasps)
        order = [found, *(i for i in range(n) if i != found)] if found >= 0 else range(n)
        plan.grasps = [dataclasses.replace(plan.grasps[i], rank=r,
                                           score=1.0 if r == 0 and found >= 0 else 0.0)
                       for r, i in enumerate(order)]
        plan.info.update(tried=tried, verified=found >= 0)
        plan.ms = 1000 * (time.perf_counter() - t0)
        return plan


class ModelPolicy(SimPolicy):
    """A grasp network through :class:`egagrasp.engine.predict.Predictor`: the planner of
    ``egagrasp run`` (``top_k`` grasps of 3·``top_k`` candidates, the support check), with
    the simulated camera's pose as its calibration."""

    def __init__(self, predictor, top_k: int = 5, name: str = "model",
                 approach: str = "vertical", require_object: bool = True, **options) -> None:
        super().__init__(predictor, top_k=top_k, approach=approach,
                         require_object=require_object, **options)
        self.name = name

    @classmethod
    def from_files(cls, weights: str | None, model: str | None = None,
                   device: str = "cpu", require_object: bool = True,
                   **kwargs) -> ModelPolicy:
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
        return cls(Predictor(net, device=device, **kwargs), name=name,
                   require_object=require_object)


def make_policy(name: str, world: World, gripper: Gripper, camera,
                rng: np.random.Generator, **options) -> SimPolicy:
    """A baseline policy by name (``oracle`` | ``random`` | ``analytic``); ``options`` go to
    its constructor (the oracle's ``candidates``; every policy's ``approach``)."""
    if name == "oracle":
        return OraclePolicy(world, gripper, rng, **options)
    if name == "random":
        return RandomPolicy(rng, **options)
    if name == "analytic":
        return AnalyticPolicy(camera.table_depth(), **options)
    raise ValueError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}")
