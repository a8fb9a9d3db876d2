"""The grasp-and-place loop: camera → planner → safety → robot, every attempt logged.

Per attempt: (robot to its home pose) → read a frame → plan ranked grasps → turn each into TCP
poses (pre-grasp, grasp, lift) and keep the first whose every pose passes the robot's
:class:`~egagrasp.hardware.robot.SafetyLimits` → open to the grasp width + margin → joint
move to the pre-grasp → linear approach → close → lift → carry to the place pose → open.

Success is judged from the gripper: the measured opening after closing and again after the
lift must stay above ``LoopConfig.min_held_width_m`` (fingers that closed on nothing read
≈ 0).  A robot without gripper feedback (tool-IO gripper, dry run) gives ``unknown``; the
simulated robot reports whether the object reached the bin.

Logging ("log first, compute metrics later"): the run folder holds ``run.json`` (the
configuration), ``attempts.jsonl`` (one row per attempt, appended and flushed at once),
``attempt_NNN.npz`` (the frame, the four network maps, the grasps) and ``attempt_NNN.jpg``
(the frame with the ranked grasps drawn, the chosen one in red), and ``summary.json``
(computed from the rows by :func:`summarise`).
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from egagrasp.grasp import geometry
from egagrasp.hardware.calibration import MAX_TRANSLATION_M
from egagrasp.hardware.poses import (
    check_transform,
    from_pose_vector,
    make_transform,
    to_pose_vector,
)
from egagrasp.hardware.protocols import Camera, Frame
from egagrasp.hardware.robot import (
    RobotError,
    SafetyError,
    SafetyLimits,
    _number,
    loads_finite_json,
    top_down,
)

from .planner import GraspPlanner, Plan, PlannedGrasp

__all__ = ["GraspLoop", "LoopConfig", "grasp_tcp_poses", "parse_pose", "read_cell",
           "read_rows", "summarise"]

log = logging.getLogger("egagrasp.loop")

OUTCOMES = ("success", "failure", "unknown", "planned", "no_grasp", "refused", "error")


def parse_pose(value: Any, name: str = "pose") -> np.ndarray:
    """A TCP pose from a 4×4 matrix, a UR vector ``[x, y, z, rx, ry, rz]`` or a position
    ``[x, y, z]`` (tool pointing straight down); strings ``"x,y,z[,rx,ry,rz]"`` too."""
    if isinstance(value, str):
        try:
            value = [float(v) for v in value.replace(" ", "").split(",")]
        except ValueError:
            raise ValueError(f"{name}: cannot parse {value!r} as comma-separated numbers") \
                from None
    if isinstance(value, bool) or _has_bool(value):
        raise ValueError(f"{name} must hold numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must hold numbers, got {value!r}") from None
    if arr.shape in ((4, 4), (6,), (3,)) and not np.isfinite(arr).all():
        raise ValueError(f"{name} has non-finite values: {arr.tolist()}")
    xyz = arr[:3, 3] if arr.shape == (4, 4) else arr[:3] if arr.shape in ((6,), (3,)) else None
    if xyz is not None and np.abs(xyz).max() > MAX_TRANSLATION_M:
        raise ValueError(f"{name}: position {[float(f'{v:.4g}') for v in xyz]} m is outside "
                         f"±{MAX_TRANSLATION_M:g} m: no robot cell is that large (mm for m?)")
    try:
        if arr.shape == (4, 4):
            return check_transform(arr, name)
        if arr.shape == (6,):
            return check_transform(from_pose_vector(arr), name)
        if arr.shape == (3,):
            return top_down(*arr)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None
    raise ValueError(f"{name} must be [x, y, z], [x, y, z, rx, ry, rz] or 4×4, got shape "
                     f"{arr.shape}")


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_bool(v) for v in value)
    return False


#: Sanity range of each numeric loop option (low, high, unit); docs/robot.md has the table.
LOOP_RANGES: dict[str, tuple[float, float, str]] = {
    "approach_m": (0.0, 0.5, "m"),
    "grasp_depth_m": (0.0, 0.2, "m"),
    "lift_m": (0.0, 0.5, "m"),
    "width_margin_m": (0.0, 0.05, "m"),
    "min_held_width_m": (0.0, 0.05, "m"),
    "table_tolerance_m": (0.0, 0.05, "m"),
    "tcp_yaw_offset_deg": (-360.0, 360.0, "°"),
    "explore": (0.0, 1.0, ""),
}


@dataclass
class LoopConfig:
    """How grasps are executed (metres, degrees).

    Every number must be finite and inside its sanity range (:data:`LOOP_RANGES`; speeds
    positive), the flags booleans and the poses finite, or construction raises ValueError
    naming the option.

    Attributes:
        approach_m: pre-grasp distance back along the approach axis.
        grasp_depth_m: how far past the visible surface the TCP goes along the approach
            (the TCP must be the point between the fingertips); limited by the table floor.
        lift_m: straight lift after closing.
        width_margin_m: the gripper opens this much wider than the planned grasp.
        min_held_width_m: a measured opening below this means nothing is held.
        table_tolerance_m: surface points down to this far below the table still count as
            on the table (the grasp stops at the floor); lower ones are refused.
        tcp_yaw_offset_deg: rotation about the approach axis from the grasp frame (x =
            closing direction) to the TCP frame; 90 when the fingers close along TCP y.
        home: TCP pose the robot starts each attempt from (None = where it is at start).
        place: TCP pose above the box (None = put the object back down where it was).
        speed, joint_speed: tool speed (m/s) of linear moves, leading-joint speed (rad/s)
            of joint moves (None = the robot's defaults; both capped by the limits).
        stop_on_error: stop the run at a robot error (recommended on hardware).
        save_frames: write the npz/jpg artefacts of every attempt.
        explore: the probability that an attempt tries the planner's ranked grasps in a
            random order instead of best first (ε-greedy exploration for collecting the
            robot's own training data: the attempts then also test grasps the model ranks
            lower, so their outcomes teach it more than confirming its favourite).  0 = off.
        explore_seed: seed of that choice (a resumed run continues with another stream).
    """

    approach_m: float = 0.10
    grasp_depth_m: float = 0.02
    lift_m: float = 0.15
    width_margin_m: float = 0.02
    min_held_width_m: float = 0.003
    table_tolerance_m: float = 0.01
    tcp_yaw_offset_deg: float = 0.0
    home: np.ndarray | None = None
    place: np.ndarray | None = None
    speed: float | None = None
    joint_speed: float | None = None
    stop_on_error: bool = True
    save_frames: bool = True
    explore: float = 0.0
    explore_seed: int = 0

    def __post_init__(self) -> None:
        for name, (low, high, unit) in LOOP_RANGES.items():
            setattr(self, name, _number(getattr(self, name), name, low, high, unit))
        for name, unit in (("speed", "m/s"), ("joint_speed", "rad/s")):
            if getattr(self, name) is not None:  # the robot's caps are checked per move
                setattr(self, name, _number(getattr(self, name), name, 0.0, 3.15, unit, True))
        for name in ("stop_on_error", "save_frames"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if isinstance(self.explore_seed, bool) or not isinstance(
                self.explore_seed, (int, np.integer)) or self.explore_seed < 0:
            raise ValueError(f"explore_seed must be an integer ≥ 0, got {self.explore_seed!r}")
        self.explore_seed = int(self.explore_seed)
        for name in ("home", "place"):
            if getattr(self, name) is not None:
                setattr(self, name, parse_pose(getattr(self, name), name))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> LoopConfig:
        if not isinstance(d, dict):
            raise ValueError(f"the loop options must be an object, got {type(d).__name__}")
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown loop option(s) {unknown}; known: {sorted(known)}")
        d = dict(d)
        for k in ("home", "place"):
            if d.get(k) is not None:
                d[k] = parse_pose(d[k], k)
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in ("home", "place"):
            d[k] = None if d[k] is None else to_pose_vector(d[k])
        return d


CELL_SECTIONS = ("safety", "loop", "ur", "realsense")


def read_cell(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a cell file (``--cell``), before anything connects to a robot.

    Refused with a ValueError that names the file and the key: JSON's non-standard
    ``NaN``/``Infinity`` literals (rejected while parsing), unknown sections or keys, a
    ``safety`` limit that is not a finite number inside its range (:class:`SafetyLimits`),
    a loop option out of range (:class:`LoopConfig`), ``loop.home``/``loop.place`` outside
    the workspace or below the table floor, ``loop.speed``/``loop.joint_speed`` or the ``ur``
    defaults above the caps, a Robotiq stroke narrower than ``max_width_m``.  Returns the
    parsed sections (plain JSON values; an absent section is absent).
    """
    from egagrasp.fileio import read_text_bounded

    path = Path(path)
    try:
        text = read_text_bounded(path, what="cell file")
    except FileNotFoundError:
        raise ValueError(f"cell file {path} not found") from None
    except (OSError, ValueError) as exc:  # FileTooLargeError, undecodable bytes
        raise ValueError(f"cannot read cell file {path}: {exc}") from None
    try:
        data = loads_finite_json(text)
    except ValueError as exc:
        raise ValueError(f"cell file {path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ValueError(f"cell file {path} must hold a JSON object")
    unknown = sorted(set(data) - set(CELL_SECTIONS))
    if unknown:
        raise ValueError(f"cell file {path}: unknown section(s) {unknown}; expected "
                         f"{', '.join(CELL_SECTIONS)}")
    for name in CELL_SECTIONS:
        if name in data and not isinstance(data[name], dict):
            raise ValueError(f"cell file {path}: section {name} must be an object")
    try:
        limits = SafetyLimits.from_dict(data.get("safety", {}))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cell file {path}: safety: {exc}") from None
    try:
        loop = LoopConfig.from_dict(data.get("loop", {}))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cell file {path}: loop: {exc}") from None
    try:
        for name in ("home", "place"):
            T = getattr(loop, name)
            if T is not None:
                limits.check_pose(T, f"{name} pose")
        if loop.speed is not None:
            limits.check_motion(loop.speed, limits.max_acceleration)
        if loop.joint_speed is not None:
            limits.check_motion(loop.joint_speed, limits.max_joint_acceleration, joint=True)
    except SafetyError as exc:
        raise ValueError(f"cell file {path}: loop: {exc}") from None
    if "ur" in data:
        from egagrasp.hardware.ur import check_ur_options

        try:
            check_ur_options(data["ur"], limits)
        except ValueError as exc:
            raise ValueError(f"cell file {path}: ur: {exc}") from None
    return data


def grasp_tcp_poses(grasp: PlannedGrasp, config: LoopConfig, floor_z: float,
                    current: np.ndarray | None = None, table_z: float | None = None
                    ) -> dict[str, np.ndarray]:
    """TCP poses of a calibrated grasp: ``pregrasp``, ``grasp`` and ``lift`` (4×4 each).

    The grasp frame is turned by ``tcp_yaw_offset_deg`` about the approach; of the two
    equivalent parallel-jaw orientations (± π about the approach) the one closer to the
    ``current`` TCP orientation is used (less wrist rotation).  The grasp point goes
    ``grasp_depth_m`` past the surface along the approach but stops at ``floor_z`` — also
    for a surface point slightly below the floor (thin objects, depth noise) as long as it
    is at most ``table_tolerance_m`` below ``table_z``; a point further down (a wrong
    calibration, a depth outlier) keeps its depth and the safety check refuses it.
    """
    if not grasp.calibrated:
        raise ValueError("executing a grasp needs a hand-eye calibration (T_base_camera)")
    pose = grasp.pose
    a = np.deg2rad(config.tcp_yaw_offset_deg)
    Rz = make_transform(np.array([0.0, 0.0, a]))[:3, :3]
    R = pose.R_base_gripper @ Rz
    if current is not None:
        flipped = R @ np.diag([-1.0, -1.0, 1.0])
        if np.trace(current[:3, :3].T @ flipped) > np.trace(current[:3, :3].T @ R):
            R = flipped
    approach = R[:, 2]
    depth = float(config.grasp_depth_m)
    table = floor_z if table_z is None else table_z
    if approach[2] < -1e-6 and pose.p_base[2] >= table - config.table_tolerance_m:
        # coming from above: stop at the floor (possibly short of the surface)
        depth = min(depth, (pose.p_base[2] - floor_z) / -approach[2])
    p = pose.p_base + approach * depth
    T_grasp = make_transform(R, p)
    T_pre = make_transform(R, p - approach * config.approach_m)
    T_lift = make_transform(R, p + np.array([0.0, 0.0, config.lift_m]))
    return {"pregrasp": T_pre, "grasp": T_grasp, "lift": T_lift}


# ---------------------------------------------------------------------------- artefacts


def draw_plan(rgb: np.ndarray | None, depth: np.ndarray, plan: Plan, chosen: int | None,
              max_side: int = 960) -> np.ndarray:
    """BGR image of the frame with the ranked grasps (chosen = red, others orange) and the
    network's crop window (grey)."""
    if rgb is not None:
        img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    else:
        d = np.nan_to_num(depth, nan=0.0)
        valid = d[d > 0]
        lo, hi = (np.percentile(valid, [1, 99]) if valid.size else (0.0, 1.0))
        img = cv2.cvtColor(np.clip((d - lo) / max(hi - lo, 1e-6) * 255, 0, 255)
                           .astype(np.uint8), cv2.COLOR_GRAY2BGR)
    s = min(1.0, max_side / max(img.shape[:2]))
    if s < 1.0:
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    w = plan.prediction.window
    cv2.rectangle(img, (int(w.x0 * s), int(w.y0 * s)),
                  (int((w.x0 + w.size) * s), int((w.y0 + w.size) * s)), (160, 160, 160), 1)
    order = sorted(range(len(plan.grasps)), key=lambda i: i == chosen)  # chosen on top
    for i in order:
        g = plan.grasps[i]
        poly = (geometry.to_polygons(g.grasp)[0] + 0.5) * s - 0.5
        colour = (40, 40, 230) if i == chosen else (40, 140, 245)
        pts = np.round(poly).astype(np.int32)
        for a, b, thick in ((1, 2, 3), (3, 0, 3), (0, 1, 1), (2, 3, 1)):  # jaws thick
            cv2.line(img, tuple(pts[a]), tuple(pts[b]), colour, thick, cv2.LINE_AA)
        c = tuple(np.round((g.grasp[:2] + 0.5) * s - 0.5).astype(int))
        cv2.circle(img, c, 3, colour, -1, cv2.LINE_AA)
        cv2.putText(img, f"{i}:{g.score:.2f}", (c[0] + 5, c[1] - 5), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, colour, 1, cv2.LINE_AA)
    return img


def save_artefacts(folder: Path, index: int, frame: Frame, plan: Plan,
                   chosen: int | None) -> dict[str, str]:
    p = plan.prediction
    base = folder / f"attempt_{index:03d}"
    arrays: dict[str, Any] = {
        "depth": frame.depth, "K": frame.intrinsics.K,
        "image_size": np.array([frame.intrinsics.width, frame.intrinsics.height]),
        "quality": p.quality, "cos": p.cos, "sin": p.sin, "width": p.width,
        "grasps": p.grasps, "grasps_net": p.grasps_net, "scores": p.scores,
        "window": np.array([p.window.x0, p.window.y0, p.window.size, p.window.output]),
        "width_scale": np.array(p.width_scale),
    }
    if frame.rgb is not None:
        arrays["rgb"] = frame.rgb
    if plan.T_base_camera is not None:
        arrays["T_base_camera"] = plan.T_base_camera
    np.savez_compressed(base.with_suffix(".npz"), **arrays)
    cv2.imwrite(str(base.with_suffix(".jpg")), draw_plan(frame.rgb, frame.depth, plan, chosen),
                [cv2.IMWRITE_JPEG_QUALITY, 90])
    return {"frame": base.with_suffix(".npz").name, "image": base.with_suffix(".jpg").name}


def read_rows(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The attempt rows of a run folder."""
    path = Path(run_dir) / "attempts.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts per outcome and the success rate over attempts with a known outcome."""
    counts = {k: 0 for k in OUTCOMES}
    for r in rows:
        counts[r.get("outcome", "error")] = counts.get(r.get("outcome", "error"), 0) + 1
    judged = counts["success"] + counts["failure"]
    return {"attempts": len(rows), "outcomes": counts,
            "success_rate": (counts["success"] / judged) if judged else None,
            "success_rate_all": (counts["success"] / len(rows)) if rows else None}


# --------------------------------------------------------------------------------- loop


class GraspLoop:
    """Grasp-and-place attempts with one camera, one planner and (optionally) one robot.

    Args:
        camera: a :class:`~egagrasp.hardware.protocols.Camera`.
        planner: the :class:`~egagrasp.pipeline.planner.GraspPlanner`.
        robot: a robot (a :class:`~egagrasp.hardware.robot.GuardedRobot`); None = plan only.
        run_dir: the run folder (created).
        calibration: a :class:`~egagrasp.hardware.calibration.HandEyeCalibration`; the
            planner's own ``T_base_camera`` is used when None.  Eye-in-hand calibrations
            take the robot pose at each capture.
        config: :class:`LoopConfig`.
        info: extra entries for ``run.json`` (the CLI records its arguments).
    """

    def __init__(self, camera: Camera, planner: GraspPlanner, robot: Any = None,
                 run_dir: str | os.PathLike = "runs/run", calibration: Any = None,
                 config: LoopConfig | None = None, info: dict[str, Any] | None = None) -> None:
        self.camera, self.planner, self.robot = camera, planner, robot
        self.calibration = calibration
        self.config = config or LoopConfig()
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # a run folder can be resumed: numbering and the summary continue over its rows
        self.rows: list[dict[str, Any]] = read_rows(self.run_dir)
        self._explore_rng = np.random.default_rng([self.config.explore_seed, len(self.rows)])
        self._home = self.config.home
        if robot is not None and self._home is None:
            self._home = robot.current_pose()
        meta = {"started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                "config": self.config.to_dict(),
                "limits": getattr(getattr(robot, "limits", None), "to_dict", dict)(),
                "calibration": None if calibration is None else calibration.to_dict(),
                "intrinsics": camera.intrinsics.to_dict(), **(info or {})}
        (self.run_dir / "run.json").write_text(json.dumps(meta, indent=2, default=str) + "\n")
        self._jsonl = open(self.run_dir / "attempts.jsonl", "a", encoding="utf-8")  # noqa: SIM115
        #: whether a view outside the model's training range was logged (once per run)
        self._view_warned = False

    # ------------------------------------------------------------------------ public

    def close(self) -> None:
        if not self._jsonl.closed:
            self._jsonl.close()
        (self.run_dir / "summary.json").write_text(json.dumps(summarise(self.rows), indent=2)
                                                   + "\n")

    def __enter__(self) -> GraspLoop:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(self, attempts: int = 1) -> dict[str, Any]:
        """Run ``attempts`` more attempts (stops early on a robot error with
        ``stop_on_error``); returns the summary of every row of the run folder."""
        try:
            for _ in range(int(attempts)):
                row = self.attempt(len(self.rows))
                if row["outcome"] == "error" and self.config.stop_on_error:
                    log.error("stopping after a robot error: %s", row.get("message"))
                    break
        except KeyboardInterrupt:
            # Python sees Ctrl-C between robot commands (a blocking move completes first):
            # decelerate whatever still moves, keep the log consistent, then stop
            stop = getattr(self.robot, "stop", None)
            if stop is not None:
                try:
                    stop()
                except Exception as exc:  # noqa: BLE001 - the interrupt matters more
                    log.warning("stop after Ctrl-C failed: %s", exc)
            raise
        finally:
            self.close()
        return summarise(self.rows)

    def T_base_camera(self) -> np.ndarray | None:
        cal = self.calibration
        if cal is None:
            return self.planner.T_base_camera
        if cal.mode == "eye_in_hand":
            if self.robot is None:
                raise ValueError("an eye-in-hand calibration needs the robot's pose at capture")
            return cal.T_base_camera(self.robot.current_pose())
        return cal.T_base_camera()

    def attempt(self, index: int) -> dict[str, Any]:
        """One attempt; returns (and logs) its row."""
        t0 = time.perf_counter()
        row: dict[str, Any] = {"attempt": index,
                               "time": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")}
        try:
            if self.robot is not None and self._home is not None:
                self.robot.move_to(self._home, linear=False, speed=self.config.joint_speed)
            frame = self.camera.read()
            row["frame_source"] = frame.meta.get("source")
            row["depth_range_m"] = [round(v, 4) for v in frame.depth_range()]
            if self.robot is not None:
                row["robot_pose_capture"] = _vec(self.robot.current_pose())
            plan = self.planner.plan(frame, self.T_base_camera())
            row["plan"] = {"n_grasps": len(plan.grasps), "dropped": plan.dropped,
                           "ms": round(plan.ms, 1), "table": plan.table}
            warning = (plan.table or {}).get("warning")
            if warning and not self._view_warned:
                self._view_warned = True
                log.warning("attempt %d: %s (each attempt's plan.table in attempts.jsonl)",
                            index, warning)
            row["grasps"] = [g.to_dict() for g in plan.grasps]
            # drawn every attempt, so the stream does not depend on what was planned
            explore = bool(self._explore_rng.random() < self.config.explore)
            order = list(self._explore_rng.permutation(len(plan.grasps))) if explore else None
            if explore:
                row["explored"] = True
            chosen, poses, refusals = self._choose(plan, order)
            row["refused"] = refusals
            if self.config.save_frames:
                row.update(save_artefacts(self.run_dir, index, frame, plan, chosen))
            if chosen is None:
                row["outcome"] = "no_grasp" if not plan.grasps else \
                    ("planned" if self.robot is None else "refused")
                row["message"] = ("no grasp found" if not plan.grasps else
                                  "planned only (no robot)" if self.robot is None else
                                  f"all {len(refusals)} grasp(s) refused: "
                                  + "; ".join(_reason(r) for r in refusals[:3]))
                if self.robot is None and plan.grasps:
                    row["chosen"] = 0
                    row["grasp"] = plan.grasps[0].to_dict()
            else:
                row["chosen"] = chosen
                row["grasp"] = plan.grasps[chosen].to_dict()
                row["tcp_poses"] = {k: _vec(v) for k, v in poses.items()}
                self._execute(plan.grasps[chosen], poses, row)
        except SafetyError as exc:
            row["outcome"], row["message"] = "refused", _reason(str(exc))
        except (RobotError, RuntimeError, OSError) as exc:
            row["outcome"], row["message"] = "error", f"{type(exc).__name__}: {exc}"
        if self.robot is not None:
            try:
                row["robot_pose_after"] = _vec(self.robot.current_pose())
            except Exception as exc:  # noqa: BLE001 - the row must be written whatever happens
                row["robot_pose_after"] = f"unavailable: {exc}"
        row["ms"] = round(1000 * (time.perf_counter() - t0), 1)
        self._log(row)
        return row

    # ---------------------------------------------------------------------- helpers

    def _choose(self, plan: Plan, order: Sequence[int] | None = None
                ) -> tuple[int | None, dict[str, np.ndarray], list[str]]:
        """The first grasp (best first, or in ``order``) whose TCP poses and width pass the
        safety checks."""
        if self.robot is None:
            return None, {}, []
        limits = self.robot.limits
        current = self.robot.current_pose()
        refusals = []
        for i in (range(len(plan.grasps)) if order is None else order):
            i = int(i)
            g = plan.grasps[i]
            try:
                # every number of the grasp first: a NaN or negative width, a broken
                # rotation never gets as far as a pose, a gripper command or a motion
                limits.check_grasp(g.pose.p_base, g.pose.R_base_gripper, g.pose.width_m,
                                   f"grasp {i}")
                poses = grasp_tcp_poses(g, self.config, limits.floor_z, current,
                                        limits.table_z)
                for name, T in poses.items():
                    limits.check_pose(T, f"{name} pose of grasp {i}")
                    joint = name == "pregrasp"
                    self.robot.check_move(T, linear=not joint, speed=self.config.joint_speed
                                          if joint else self.config.speed)
                return i, poses, refusals
            except (SafetyError, ValueError) as exc:
                msg = str(exc)
                refusals.append(msg if msg.startswith("refused") else f"refused grasp {i}: {msg}")
        return None, {}, refusals

    def _execute(self, grasp: PlannedGrasp, poses: dict[str, np.ndarray],
                 row: dict[str, Any]) -> None:
        robot, cfg = self.robot, self.config
        t0 = time.perf_counter()
        row["gripper_open_m"] = robot.open_gripper(grasp.pose.width_m + cfg.width_margin_m)
        robot.move_to(poses["pregrasp"], linear=False, speed=cfg.joint_speed)
        robot.move_to(poses["grasp"], speed=cfg.speed)
        closed = robot.close_gripper(0.0)
        row["gripper_closed_m"] = closed
        robot.move_to(poses["lift"], speed=cfg.speed)
        held = _gripper_width(robot)
        row["gripper_after_lift_m"] = held
        outcome = getattr(robot, "grasp_outcome", None)
        if cfg.place is not None:
            robot.move_to(cfg.place, linear=False, speed=cfg.joint_speed)
        else:
            robot.move_to(poses["grasp"], speed=cfg.speed)
        robot.open_gripper(None)
        if cfg.place is None:
            robot.move_to(poses["lift"], speed=cfg.speed)
        row["execute_ms"] = round(1000 * (time.perf_counter() - t0), 1)
        if outcome is not None:  # a simulated robot knows
            result = outcome()
            row["sim_result"] = result
            row["outcome"] = "success" if result.get("success") else "failure"
            return
        measured = [w for w in (closed, held) if w is not None]
        if not measured:
            row["outcome"], row["message"] = "unknown", "the gripper gives no width feedback"
        elif min(measured) > cfg.min_held_width_m:
            row["outcome"] = "success"
        else:
            row["outcome"], row["message"] = "failure", \
                f"gripper closed to {min(measured) * 1000:.1f} mm: nothing held"

    def _log(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        self._jsonl.write(json.dumps(row, default=_json_default) + "\n")
        self._jsonl.flush()
        g = row.get("grasp")
        where = f" at pixel {g['pixel']}" if g else ""
        message = row.get("message", "")
        log.info("attempt %d: %s%s%s", row["attempt"], row["outcome"], where,
                 f" — {message}" if message else "")


def _reason(message: str) -> str:
    """A refusal without its leading ``refused:`` (the outcome already says refused), so no
    message reads "refused: refused: …"."""
    for prefix in ("refused: ", "refused "):
        if message.startswith(prefix):
            return message[len(prefix):]
    return message


def _vec(T: np.ndarray) -> list[float]:
    return [round(v, 5) for v in to_pose_vector(T)]


def _gripper_width(robot: Any) -> float | None:
    fn = getattr(robot, "gripper_width", None)
    return None if fn is None else fn()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)
