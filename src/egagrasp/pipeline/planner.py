"""The one grasp planner: an RGB-D :class:`~egagrasp.hardware.protocols.Frame` → ranked 3-D
grasps.  The same object runs on replayed frames, in simulation, on the robot and behind the
HTTP service.

Steps: :class:`~egagrasp.engine.predict.Predictor` (network input crop/resize and its exact
inverse: grasps come back in *camera-image* pixels) → for each image grasp, the depth at its
centre (the median of the valid neighbours where the pixel is a hole) and
:func:`egagrasp.camera.grasp_to_pose` (pixel + depth → ``p_camera``; angle + opening →
closing direction, yaw and metric width for any camera orientation) → with ``T_base_camera``
(hand-eye calibration), the pose in the robot base frame.  Grasps without depth, or outside
the workspace mask, are dropped with their reason; so is every grasp of a frame where nothing
stands on the fitted support ("no object above the support", :mod:`egagrasp.data.checks`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from egagrasp.camera import CameraIntrinsics, GraspPose, NoDepthError, grasp_to_pose
from egagrasp.grasp import geometry
from egagrasp.hardware.protocols import Frame

__all__ = ["GraspPlanner", "Plan", "PlannedGrasp"]


def _r(v: Any, nd: int = 5) -> Any:
    """Rounded plain-Python values for JSON."""
    if isinstance(v, np.ndarray):
        return np.round(v.astype(np.float64), nd).tolist()
    return round(float(v), nd)


@dataclass(frozen=True)
class PlannedGrasp:
    """One ranked grasp.

    Attributes:
        rank: 0 = best.
        score: the network's (blurred) quality at the grasp.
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
        prediction: the network's :class:`~egagrasp.engine.predict.Prediction` (maps, window).
        T_base_camera: the camera pose used (None = uncalibrated, camera frame).
        dropped: image grasps that were dropped, with the reason.
        ms: planning time (ms), network included.
        table: camera-aware models: the fitted support plane as the camera sees it —
            ``distance_m`` (camera centre to the plane), ``tilt_deg`` (optical axis to the
            plane's normal) and ``warning`` (:func:`egagrasp.topdown.view_outside`: a view
            outside the model's training range, else None); None for crop models.
        support: whether anything stands on the fitted support
            (:meth:`egagrasp.data.checks.SupportCheck.to_dict`: ``object``, ``area_cm2``,
            ``message`` "no object above the support: …"); None when it was not checked.
    """

    grasps: list[PlannedGrasp]
    prediction: Any
    T_base_camera: np.ndarray | None
    dropped: list[dict[str, Any]] = field(default_factory=list)
    ms: float = 0.0
    table: dict[str, Any] | None = None
    support: dict[str, Any] | None = None

    @property
    def best(self) -> PlannedGrasp | None:
        return self.grasps[0] if self.grasps else None

    def to_dict(self) -> dict[str, Any]:
        p = self.prediction
        w = p.window
        return {
            "grasps": [g.to_dict() for g in self.grasps],
            "dropped": self.dropped,
            "calibrated": self.T_base_camera is not None,
            "T_base_camera": None if self.T_base_camera is None else _r(self.T_base_camera, 6),
            "window": {"x0": w.x0, "y0": w.y0, "size": w.size, "output": w.output},
            "timing_ms": {"preprocess": _r(p.ms_preprocess, 1), "network": _r(p.ms_network, 1),
                          "postprocess": _r(p.ms_postprocess, 1), "total": _r(self.ms, 1)},
            "table": self.table,
            "support": self.support,
        }


class GraspPlanner:
    """Ranked 3-D grasps from RGB-D frames (module doc).

    Args:
        predictor: a :class:`~egagrasp.engine.predict.Predictor`.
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
        require_object: plan no grasp where nothing stands on the fitted support
            (:func:`egagrasp.data.checks.object_above_support`: ≥ 5 cm² of the top-down
            view more than 1 cm above it); every network grasp is then dropped with the
            reason "no object above the support: …".  Camera-aware models are checked on
            their own view; crop models on a 5-mm view of the frame built for the check.
    """

    def __init__(self, predictor: Any, intrinsics: CameraIntrinsics | None = None,
                 T_base_camera: np.ndarray | None = None, top_k: int = 5,
                 approach: Literal["auto", "vertical", "camera"] = "auto",
                 workspace_mask: np.ndarray | None = None, depth_radius: int = 3,
                 candidates: int | None = None, require_object: bool = True) -> None:
        if approach not in ("auto", "vertical", "camera"):
            raise ValueError(f"approach must be 'auto', 'vertical' or 'camera', got "
                             f"{approach!r}")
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

    def _intrinsics(self, frame: Frame) -> CameraIntrinsics:
        k = self.intrinsics or frame.intrinsics
        if k.shape != frame.shape:
            raise ValueError(f"the frame is {frame.shape[1]}×{frame.shape[0]} but the "
                             f"planner's intrinsics describe {k.width}×{k.height}")
        return k

    def plan(self, frame: Frame, T_base_camera: np.ndarray | None = None) -> Plan:
        """Ranked grasps of one frame (see :class:`Plan`)."""
        t0 = time.perf_counter()
        k = self._intrinsics(frame)
        T = self.T_base_camera if T_base_camera is None else np.asarray(T_base_camera, float)
        approach = self.approach
        if approach == "auto":
            approach = "vertical" if T is not None else "camera"
        if approach == "vertical" and T is None:
            raise ValueError("approach='vertical' needs T_base_camera (which way is down)")
        mask = self.workspace_mask
        if mask is not None and mask.shape != frame.shape:
            raise ValueError(f"workspace mask is {mask.shape[1]}×{mask.shape[0]}, the frame "
                             f"{frame.shape[1]}×{frame.shape[0]}")
        from egagrasp.engine.predict import camera_kwargs
        from egagrasp.topdown import Workspace

        pred = self.predictor.predict(
            frame.rgb, frame.depth, top_k=self.candidates,
            **camera_kwargs(self.predictor, k, Workspace(mask=mask) if mask is not None
                            else None, collision_check=True))
        out: list[PlannedGrasp] = []
        dropped: list[dict[str, Any]] = []
        h, w = frame.shape
        support = _support(frame, k, pred, mask) if self.require_object else None
        nothing = support is not None and support.get("object") is False
        for g, s in zip(pred.grasps, pred.scores, strict=True):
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
                pose = grasp_to_pose(g, frame.depth, k, T, approach=approach,
                                     radius=self.depth_radius)
            except NoDepthError as exc:
                dropped.append({**info, "reason": str(exc)})
                continue
            out.append(PlannedGrasp(len(out), float(s), np.asarray(g, float), pose,
                                    T is not None))
        table = None
        view = getattr(pred, "view", None)
        if view is not None:
            from egagrasp.topdown import table_summary

            table = table_summary(view.plane, getattr(self.predictor, "trained_views", None))
        return Plan(out, pred, None if T is None else T.copy(), dropped,
                    1000 * (time.perf_counter() - t0), table, support)

    __call__ = plan


#: metres per pixel of the view built for the support check of crop models
SUPPORT_CHECK_RESOLUTION = 0.005


def _support(frame: Frame, k: CameraIntrinsics, pred: Any, mask: np.ndarray | None
             ) -> dict[str, Any]:
    """Whether anything stands on the support (:func:`egagrasp.data.checks.
    object_above_support`) in the prediction's top-down view, or — crop models — in a coarse
    view of the frame; ``{"object": None, "message": why}`` when no view can be built."""
    from egagrasp.data.checks import object_above_support

    view = getattr(pred, "view", None)
    if view is None:
        from egagrasp.topdown import Workspace, topdown_view

        try:
            view = topdown_view(frame.depth, k, resolution=SUPPORT_CHECK_RESOLUTION,
                                workspace=None if mask is None else Workspace(mask=mask))
        except ValueError as exc:
            return {"object": None, "message": f"support not checked: {exc}"}
    height = view.height if view.ground is None else view.height + view.ground
    return object_above_support(height, view.resolution, view.allowed).to_dict()
