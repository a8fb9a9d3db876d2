"""The one grasp planner: an RGB-D frame → ranked 3-D grasps.  The same object runs on
replayed frames, on the robot, behind the HTTP service and in the simulator's benchmark
(VGN's one ``grasp_plan_fn``): :mod:`egagrasp.pipeline` re-exports it as
``egagrasp.pipeline.GraspPlanner``, and the simulator's policies
(:mod:`egagrasp.sim.policies`: the network, the oracle, random and analytic baselines) are
:class:`GraspPlanner` subclasses that return the same :class:`Plan`.

Steps: :meth:`GraspPlanner.propose` — by default a :class:`~egagrasp.engine.predict.Predictor`
(network input crop/resize and its exact inverse: grasps come back in *camera-image*
pixels); a baseline overrides it — → for each image grasp, the depth at its centre (the
median of the valid neighbours where the pixel is a hole) and
:func:`egagrasp.camera.grasp_to_pose` (pixel + depth → ``p_camera``; angle + opening →
closing direction, yaw and metric width for any camera orientation) → with ``T_base_camera``
(hand-eye calibration, or the simulator's exact camera pose), the pose in the robot base (or
world) frame.  Grasps without depth, or outside the workspace mask, are dropped with their
reason; so is every grasp of a frame where nothing stands on the fitted support ("no object
above the support", :mod:`egagrasp.data.checks`).

Layer: above :mod:`egagrasp.engine` (it runs a predictor), below :mod:`egagrasp.sim` and
:mod:`egagrasp.hardware`: it imports neither, and takes any frame with ``rgb``, ``depth``
and ``intrinsics`` (:class:`egagrasp.hardware.protocols.Frame`, :class:`egagrasp.sim.camera.
Frame`).  See docs/architecture.md, "Layers".
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from egagrasp.camera import CameraIntrinsics, GraspPose, NoDepthError, grasp_to_pose
from egagrasp.grasp import geometry

__all__ = ["APPROACHES", "TRACK_RADIUS_M", "GraspPlanner", "Plan", "PlannedGrasp", "Proposal",
           "RGBDFrame", "nearest_grasp", "no_grasp_reason"]

APPROACHES = ("auto", "vertical", "camera")


class RGBDFrame(Protocol):
    """What the planner reads of a frame (the robot's and the simulator's frames both)."""

    rgb: np.ndarray | None
    depth: np.ndarray
    intrinsics: CameraIntrinsics


def _r(v: Any, nd: int = 5) -> Any:
    """Rounded plain-Python values for JSON."""
    if isinstance(v, np.ndarray):
        return np.round(v.astype(np.float64), nd).tolist()
    return round(float(v), nd)


def _shape(frame: RGBDFrame) -> tuple[int, int]:
    return tuple(np.shape(frame.depth)[:2])  # type: ignore[return-value]


@dataclass(frozen=True)
class PlannedGrasp:
    """One ranked grasp.

    Attributes:
        rank: 0 = best.
        score: the network's (blurred) quality at the grasp (a baseline's own score).
        grasp: (5,) ``x, y, angle, opening, jaw`` in camera-image pixels.
        pose: the 3-D pose; its ``p_base``/``R_base_gripper`` are in the camera frame when
            the plan has no ``T_base_camera``.
        calibrated: whether ``pose`` is in the robot base frame.
    """

    rank: int
    score: float
    grasp: np.ndarray
    pose: GraspPose
    calibrated: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON form: ``pixel`` [u, v], ``p_camera`` [x, y, z] m, ``yaw`` rad (about the base
        z axis when calibrated, else about the camera's optical axis), ``width_m``; with a
        calibration also ``p_base`` and ``R_base_gripper``."""
        g = self.grasp
        d: dict[str, Any] = {
            "rank": self.rank, "score": _r(self.score), "pixel": _r(self.pose.pixel, 2),
            "angle": _r(g[geometry.ANGLE]), "opening_px": _r(g[geometry.OPENING], 2),
            "jaw_px": _r(g[geometry.JAW], 2), "depth_m": _r(self.pose.depth),
            "p_camera": _r(self.pose.p_camera), "yaw": _r(self.pose.yaw),
            "yaw_frame": "base" if self.calibrated else "camera",
            "width_m": _r(self.pose.width_m),
        }
        if self.calibrated:
            d["p_base"] = _r(self.pose.p_base)
            d["R_base_gripper"] = _r(self.pose.R_base_gripper)
        else:
            d["R_camera_gripper"] = _r(self.pose.R_base_gripper)
        return d


@dataclass
class Plan:
    """The planner's answer for one frame.

    Attributes:
        grasps: ranked grasps, best first (possibly empty).
        prediction: the network's :class:`~egagrasp.engine.predict.Prediction` (maps,
            window); None for a planner without a network (the simulator's baselines).
        T_base_camera: the camera pose used (None = uncalibrated, camera frame).
        dropped: image grasps that were dropped, with the reason.
        ms: planning time (ms), network included.
        table: camera-aware models: the fitted support plane as the camera sees it —
            ``distance_m`` (camera centre to the plane), ``tilt_deg`` (optical axis to the
            plane's normal) and ``warning`` (:func:`egagrasp.topdown.view_outside`: a view
            outside the model's training range, else None) and ``plane`` (``fitted`` for
            this frame, or ``kept``: the planner's plane of an earlier frame, which this one
            passed the check of, :class:`egagrasp.topdown.PlaneCache`); None for crop models.
        support: whether anything stands on the fitted support
            (:meth:`egagrasp.data.checks.SupportCheck.to_dict`: ``object``, ``area_cm2``,
            ``message`` "no object above the support: …"); None when it was not checked.
        info: what the proposer adds (``ms_network``; the oracle's ``tried``, ``verified``;
            a baseline's ``why`` when it proposes nothing).
    """

    grasps: list[PlannedGrasp]
    prediction: Any
    T_base_camera: np.ndarray | None
    dropped: list[dict[str, Any]] = field(default_factory=list)
    ms: float = 0.0
    table: dict[str, Any] | None = None
    support: dict[str, Any] | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def best(self) -> PlannedGrasp | None:
        return self.grasps[0] if self.grasps else None

    @property
    def scores(self) -> np.ndarray:
        """(K,) the kept grasps' scores, best first."""
        return np.array([g.score for g in self.grasps], dtype=np.float64)

    def why_empty(self) -> str | None:
        """Why the plan has no grasp, in one line (None when it has one): a baseline's own
        reason, else :func:`no_grasp_reason` ("no object above the support: …" where the
        support check found nothing)."""
        if self.grasps:
            return None
        if self.info.get("why"):
            return str(self.info["why"])
        return no_grasp_reason({"support": self.support, "dropped": self.dropped})

    def to_dict(self) -> dict[str, Any]:
        p = self.prediction
        out: dict[str, Any] = {
            "grasps": [g.to_dict() for g in self.grasps],
            "dropped": self.dropped,
            "calibrated": self.T_base_camera is not None,
            "T_base_camera": None if self.T_base_camera is None else _r(self.T_base_camera, 6),
        }
        if p is None:
            out.update(window=None, timing_ms={"total": _r(self.ms, 1)})
        else:
            w = p.window
            out.update(window={"x0": w.x0, "y0": w.y0, "size": w.size, "output": w.output},
                       timing_ms={"preprocess": _r(p.ms_preprocess, 1),
                                  "network": _r(p.ms_network, 1),
                                  "postprocess": _r(p.ms_postprocess, 1),
                                  "total": _r(self.ms, 1)})
        out.update(table=self.table, support=self.support)
        return out


@dataclass
class Proposal:
    """Ranked image grasps of one frame, before depth and poses: ``grasps`` (K, 5) pixels,
    best first, their ``scores`` (K,), the network's ``prediction`` (None without one) and
    ``info`` for :attr:`Plan.info`."""

    grasps: np.ndarray
    scores: np.ndarray
    prediction: Any = None
    info: dict[str, Any] = field(default_factory=dict)


class GraspPlanner:
    """Ranked 3-D grasps from RGB-D frames (module doc).

    Args:
        predictor: a :class:`~egagrasp.engine.predict.Predictor` (None for a subclass whose
            :meth:`propose` needs no network).
        intrinsics: the camera's intrinsics (default: each frame's own).
        T_base_camera: 4×4 camera pose in the robot base frame (hand-eye calibration); None =
            poses stay in the camera frame.  :meth:`plan` can override it per frame (a camera
            on the wrist moves).
        top_k: at most this many grasps per frame.
        approach: ``vertical`` (straight down the base −z axis: top-down grasps, as in the
            paper), ``camera`` (along the camera ray) or ``auto`` (vertical when calibrated).
        workspace_mask: bool H×W, True where grasps may be (e.g. the table region).
        depth_radius: hole-filling window (px) for the depth at a grasp centre.
        candidates: image grasps requested from the network before dropping (≥ top_k).
        reuse_plane: keep the fitted support plane between frames (a fixed camera): each
            frame is checked cheaply against it and fitted again only where it no longer
            fits (:class:`egagrasp.topdown.PlaneCache`: the check and its thresholds).
            ``True`` = a cache of its own; a ``PlaneCache`` = that one (``serve`` shares one
            between its per-request planners); ``False`` = fit every frame; ``None``
            (default) = ``True`` when the planner is given the camera's ``intrinsics`` (one
            fixed camera: ``run``, ``serve``), ``False`` when it reads each frame's own (the
            simulator's policies, whose trials must not depend on the trial before).
        require_object: plan no grasp where nothing stands on the fitted support
            (:func:`egagrasp.data.checks.object_above_support`: ≥ 5 cm² of the top-down
            view more than 1 cm above it); every proposed grasp is then dropped with the
            reason "no object above the support: …".  Camera-aware models are checked on
            their own view; crop models (and baselines) on a 5-mm view of the frame built
            for the check.
    """

    #: what benchmark rows call this planner
    name = "model"

    def __init__(self, predictor: Any, intrinsics: CameraIntrinsics | None = None,
                 T_base_camera: np.ndarray | None = None, top_k: int = 5,
                 approach: Literal["auto", "vertical", "camera"] = "auto",
                 workspace_mask: np.ndarray | None = None, depth_radius: int = 3,
                 candidates: int | None = None, require_object: bool = True,
                 reuse_plane: bool | Any = None) -> None:
        _check_approach(approach)
        if int(top_k) < 1:
            raise ValueError(f"top_k must be ≥ 1, got {top_k}")
        self.predictor = predictor
        self.intrinsics = intrinsics
        self.T_base_camera = None if T_base_camera is None else \
            np.asarray(T_base_camera, dtype=np.float64)
        self.top_k = int(top_k)
        self.approach = approach
        self.workspace_mask = None if workspace_mask is None else \
            np.asarray(workspace_mask, dtype=bool)
        self.depth_radius = int(depth_radius)
        self.candidates = max(int(candidates or 3 * self.top_k), self.top_k)
        self.require_object = bool(require_object)
        if reuse_plane is None:
            reuse_plane = intrinsics is not None
        if reuse_plane is True:
            from egagrasp.topdown import PlaneCache

            reuse_plane = PlaneCache()
        #: the kept support plane (:class:`egagrasp.topdown.PlaneCache`), None = fit each frame
        self.table = reuse_plane or None

    def _intrinsics(self, frame: RGBDFrame) -> CameraIntrinsics:
        k = self.intrinsics or frame.intrinsics
        shape = _shape(frame)
        if k.shape != shape:
            raise ValueError(f"the frame is {shape[1]}×{shape[0]} but the planner's "
                             f"intrinsics describe {k.width}×{k.height}")
        return k

    def propose(self, frame: RGBDFrame, intrinsics: CameraIntrinsics,
                mask: np.ndarray | None) -> Proposal:
        """Ranked image grasps of ``frame`` (the network's; subclasses replace this)."""
        if self.predictor is None:
            raise ValueError(f"{type(self).__name__} has no predictor to propose grasps")
        from egagrasp.engine.predict import camera_kwargs
        from egagrasp.topdown import Workspace

        pred = self.predictor.predict(
            frame.rgb, frame.depth, top_k=self.candidates,
            **camera_kwargs(self.predictor, intrinsics, Workspace(mask=mask) if mask
                            is not None else None, collision_check=True, table=self.table))
        return Proposal(pred.grasps, pred.scores, pred, {"ms_network": pred.ms_network})

    def plan(self, frame: RGBDFrame, T_base_camera: np.ndarray | None = None,
             approach: Literal["auto", "vertical", "camera"] | None = None) -> Plan:
        """Ranked grasps of one frame (see :class:`Plan`); ``T_base_camera`` and
        ``approach`` override the planner's for this frame."""
        t0 = time.perf_counter()
        k = self._intrinsics(frame)
        T = self.T_base_camera if T_base_camera is None else np.asarray(T_base_camera, float)
        approach = self.approach if approach is None else _check_approach(approach)
        if approach == "auto":
            approach = "vertical" if T is not None else "camera"
        if approach == "vertical" and T is None:
            raise ValueError("approach='vertical' needs T_base_camera (which way is down)")
        mask = self.workspace_mask
        if mask is not None and mask.shape != _shape(frame):
            raise ValueError(f"workspace mask is {mask.shape[1]}×{mask.shape[0]}, the frame "
                             f"{_shape(frame)[1]}×{_shape(frame)[0]}")
        proposal = self.propose(frame, k, mask)
        support = _support(frame, k, proposal.prediction, mask, self.table) \
            if self.require_object else None
        out, dropped = self.ground(frame, k, proposal.grasps, proposal.scores, T, approach,
                                   support)
        table = None
        view = getattr(proposal.prediction, "view", None)
        if view is not None:
            from egagrasp.topdown import table_summary

            table = table_summary(view.plane, getattr(self.predictor, "trained_views", None))
            # whether this frame's plane was fitted or the kept one (a fixed camera's)
            table["plane"] = (self.table.last.get("plane", "fitted") if self.table is not None
                              else "fitted")
        return Plan(out, proposal.prediction, None if T is None else T.copy(), dropped,
                    1000 * (time.perf_counter() - t0), table, support, dict(proposal.info))

    def __call__(self, frame: RGBDFrame, T_base_camera: np.ndarray | None = None,
                 approach: Literal["auto", "vertical", "camera"] | None = None) -> Plan:
        return self.plan(frame, T_base_camera, approach)

    def ground(self, frame: RGBDFrame, intrinsics: CameraIntrinsics, grasps: np.ndarray,
               scores: np.ndarray, T: np.ndarray | None, approach: str,
               support: dict[str, Any] | None = None
               ) -> tuple[list[PlannedGrasp], list[dict[str, Any]]]:
        """Image grasps → (kept :class:`PlannedGrasp` s, at most ``top_k``; dropped grasps
        with their reason): the support verdict, the image and the workspace mask, then the
        depth at the centre and the 3-D pose."""
        out: list[PlannedGrasp] = []
        dropped: list[dict[str, Any]] = []
        h, w = _shape(frame)
        mask = self.workspace_mask
        nothing = support is not None and support.get("object") is False
        for g, s in zip(grasps, scores, strict=True):
            u, v = float(g[geometry.X]), float(g[geometry.Y])
            info = {"pixel": [round(u, 2), round(v, 2)], "score": round(float(s), 5)}
            if nothing:
                dropped.append({**info, "reason": support["message"]})
                continue
            c, r = int(round(u)), int(round(v))
            if not (0 <= c < w and 0 <= r < h):
                dropped.append({**info, "reason": "outside the image"})
                continue
            if mask is not None and not mask[r, c]:
                dropped.append({**info, "reason": "outside the workspace mask"})
                continue
            if len(out) >= self.top_k:
                continue
            try:
                pose = grasp_to_pose(g, frame.depth, intrinsics, T, approach=approach,
                                     radius=self.depth_radius)
            except NoDepthError as exc:
                dropped.append({**info, "reason": str(exc)})
                continue
            out.append(PlannedGrasp(len(out), float(s), np.asarray(g, float), pose,
                                    T is not None))
        return out, dropped


def no_grasp_reason(out: dict[str, Any]) -> str:
    """Why a plan (its :meth:`Plan.to_dict` form, or any dict with ``support`` and
    ``dropped``) holds no grasp, in one line: the support check's "no object above the
    support: …", else the reasons its candidates were dropped, else no quality peak."""
    support = out.get("support") or {}
    if support.get("object") is False:
        return support["message"]  # "no object above the support: …"
    dropped = out.get("dropped") or []
    if dropped:
        reasons = sorted({d["reason"] for d in dropped})
        return (f"all {len(dropped)} candidate(s) were dropped ({'; '.join(reasons[:3])}"
                f"{', …' if len(reasons) > 3 else ''})")
    return "no quality peak reached the threshold"


#: how far (m, in the horizontal plane) the grasp a closed loop follows may jump between two
#: frames (:func:`nearest_grasp`; the simulator's and the robot's closed loops)
TRACK_RADIUS_M = 0.08


def nearest_grasp(points: Any, here: Any, radius: float = TRACK_RADIUS_M
                  ) -> tuple[int | None, float]:
    """The closed loops' tracking rule (issue 26): of the new plan's grasp positions
    ``points`` (each ``[x, y, …]``; only x and y count), the index of the one nearest
    ``here`` (the grasp followed so far) and its horizontal distance — or ``(None,
    distance)`` when even the nearest is farther than ``radius`` (the caller keeps the
    grasp it follows), ``(None, inf)`` without points.  Ties go to the first (best-ranked).

    Used by :func:`egagrasp.sim.closed_loop.follow` and by the robot loop's closed-loop
    approach (:mod:`egagrasp.pipeline.tracking`)."""
    h = np.asarray(here, dtype=np.float64)[:2]
    dist = [float(np.linalg.norm(np.asarray(p, dtype=np.float64)[:2] - h)) for p in points]
    if not dist:
        return None, float("inf")
    j = int(np.argmin(dist))
    return (j if dist[j] <= radius else None), dist[j]


def _check_approach(approach: Any) -> str:
    if approach not in APPROACHES:
        raise ValueError(f"approach must be 'auto', 'vertical' or 'camera', got {approach!r}")
    return approach


#: metres per pixel of the view built for the support check of crop models
SUPPORT_CHECK_RESOLUTION = 0.005


def _support(frame: RGBDFrame, k: CameraIntrinsics, pred: Any, mask: np.ndarray | None,
             table: Any = None) -> dict[str, Any]:
    """Whether anything stands on the support (:func:`egagrasp.data.checks.
    object_above_support`) in the prediction's top-down view, or — crop models and planners
    without a network — in a coarse view of the frame; ``{"object": None, "message": why}``
    when no view can be built; ``table``: the planner's kept plane
    (:class:`egagrasp.topdown.PlaneCache`) for that coarse view."""
    from egagrasp.data.checks import object_above_support

    view = getattr(pred, "view", None)
    if view is None:
        from egagrasp.topdown import Workspace, topdown_view

        try:
            view = topdown_view(frame.depth, k, resolution=SUPPORT_CHECK_RESOLUTION,
                                workspace=None if mask is None else Workspace(mask=mask),
                                table=table)
        except ValueError as exc:
            return {"object": None, "message": f"support not checked: {exc}"}
    height = view.height if view.ground is None else view.height + view.ground
    return object_above_support(height, view.resolution, view.allowed,
                                observed=getattr(view, "observed", None)).to_dict()
