"""The grasp-and-place loop: camera → planner → safety → robot, every attempt logged.

Per attempt: (robot to its home pose) → read a frame → plan ranked grasps → turn each into TCP
poses (pre-grasp, grasp, lift) and keep the first whose every pose passes the robot's
:class:`~egagrasp.hardware.robot.SafetyLimits` → open to the grasp width + margin → joint
move to the pre-grasp → linear approach → close → lift → carry to the place pose → open.

Success is judged from the gripper: the measured opening after closing and again after the
lift must stay above ``LoopConfig.min_held_width_m`` (fingers that closed on nothing read
≈ 0).  A robot without gripper feedback (tool-IO gripper, dry run) gives ``unknown``; the
simulated robot reports whether the object reached the bin.

A frame the input checks refuse (:class:`egagrasp.data.checks.InputError` and its
:class:`~egagrasp.data.io.FileError`, e.g. a replayed depth image without a valid pixel; or
any :class:`~egagrasp.errors.DatasetError` of the camera's reader, e.g. a truncated image or
depth of another size than the colour image) is skipped: its row has the outcome
``skipped``, the message and the check's ``reason`` (``refused_frame`` where the error has
none), and the run goes on with the next frame.

Logging ("log first, compute metrics later"): the run folder holds ``run.json`` (the
configuration), ``attempts.jsonl`` (one row per attempt, appended and flushed at once),
``attempt_NNN.npz`` (the frame, the four network maps, the grasps) and ``attempt_NNN.jpg``
(the frame with the ranked grasps drawn, the chosen one in red), and ``summary.json``
(computed from the rows by :func:`summarise`).  The loop's options and the cell file are in
:mod:`egagrasp.pipeline.cell`.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from egagrasp.errors import DatasetError
from egagrasp.hardware.poses import make_transform, to_pose_vector
from egagrasp.hardware.protocols import Camera, Frame
from egagrasp.hardware.robot import RobotError, SafetyError
from egagrasp.plan import GraspPlanner, Plan, PlannedGrasp

# the cell's configuration, importable from here as before
from .cell import CELL_SECTIONS, LOOP_RANGES, LoopConfig, parse_pose, read_cell

__all__ = ["CELL_SECTIONS", "LOOP_RANGES", "GraspLoop", "LoopConfig", "draw_plan",
           "grasp_tcp_poses", "parse_pose", "read_cell", "read_rows", "summarise"]

log = logging.getLogger("egagrasp.loop")

OUTCOMES = ("success", "failure", "unknown", "planned", "no_grasp", "refused", "skipped",
            "error")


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
    """BGR image of the frame with the ranked grasps (chosen = red, others orange; drawn by
    :func:`egagrasp.viz.draw_grasps`) and the network's crop window (grey)."""
    from egagrasp.viz import draw_grasps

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
    if plan.prediction is not None:
        w = plan.prediction.window
        cv2.rectangle(img, (int(w.x0 * s), int(w.y0 * s)),
                      (int((w.x0 + w.size) * s), int((w.y0 + w.size) * s)), (160, 160, 160),
                      1)
    order = sorted(range(len(plan.grasps)), key=lambda i: i == chosen)  # chosen on top
    for i in order:
        g = plan.grasps[i]
        colour = (40, 40, 230) if i == chosen else (40, 140, 245)
        draw_grasps(img, g.grasp[None], colour, linewidth=2.0, scale=s)
        c = tuple(np.round((g.grasp[:2] + 0.5) * s - 0.5).astype(int))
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
    }
    if p is not None:  # a network's maps (a planner without one has only its grasps)
        arrays.update({
            "quality": p.quality, "cos": p.cos, "sin": p.sin, "width": p.width,
            "grasps": p.grasps, "grasps_net": p.grasps_net, "scores": p.scores,
            "window": np.array([p.window.x0, p.window.y0, p.window.size, p.window.output]),
            "width_scale": np.array(p.width_scale),
        })
    else:
        arrays.update(grasps=np.array([g.grasp for g in plan.grasps]).reshape(-1, 5),
                      scores=plan.scores)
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
    """Counts per outcome, the success rate over attempts with a known outcome and over all
    attempts but the skipped frames (``success_rate_all``)."""
    counts = {k: 0 for k in OUTCOMES}
    for r in rows:
        counts[r.get("outcome", "error")] = counts.get(r.get("outcome", "error"), 0) + 1
    judged = counts["success"] + counts["failure"]
    tried = len(rows) - counts["skipped"]
    return {"attempts": len(rows), "outcomes": counts,
            "success_rate": (counts["success"] / judged) if judged else None,
            "success_rate_all": (counts["success"] / tried) if tried else None}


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
        if self.config.closed_loop:
            from .tracking import require_streaming

            require_streaming(robot)  # before any motion, not mid-approach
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
                           "ms": round(plan.ms, 1), "table": plan.table,
                           "support": plan.support}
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
                # the planner says why: "no object above the support: …", the drop reasons
                row["message"] = (plan.why_empty() if not plan.grasps else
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
        except DatasetError as exc:  # a frame the input checks refuse: skip it
            # (InputError and FileError of egagrasp.data are DatasetErrors; importing them
            # here would import egagrasp.data, and with it torch, with the loop)
            path = getattr(exc, "path", None)
            row["outcome"], row["message"] = "skipped", f"frame skipped: {exc}"
            row["skipped"] = {"reason": getattr(exc, "reason", "refused_frame"),
                              "path": None if path is None else str(path)}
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
        current = self.robot.current_pose()
        refusals = []
        for i in (range(len(plan.grasps)) if order is None else order):
            i = int(i)
            try:
                return i, self._checked_poses(plan.grasps[i], i, current), refusals
            except (SafetyError, ValueError) as exc:
                msg = str(exc)
                refusals.append(msg if msg.startswith("refused") else f"refused grasp {i}: {msg}")
        return None, {}, refusals

    def _checked_poses(self, g: PlannedGrasp, i: int, current: np.ndarray
                       ) -> dict[str, np.ndarray]:
        """The TCP poses of grasp ``i`` after every safety check (raises SafetyError or
        ValueError): the first choice's and, in the closed loop, each grasp followed."""
        limits = self.robot.limits
        # every number of the grasp first: a NaN or negative width, a broken rotation never
        # gets as far as a pose, a gripper command or a motion
        limits.check_grasp(g.pose.p_base, g.pose.R_base_gripper, g.pose.width_m, f"grasp {i}")
        poses = grasp_tcp_poses(g, self.config, limits.floor_z, current, limits.table_z)
        for name, T in poses.items():
            limits.check_pose(T, f"{name} pose of grasp {i}")
            joint = name == "pregrasp"
            self.robot.check_move(T, linear=not joint, speed=self.config.joint_speed
                                  if joint else self.config.speed)
        return poses

    def _execute(self, grasp: PlannedGrasp, poses: dict[str, np.ndarray],
                 row: dict[str, Any]) -> None:
        robot, cfg = self.robot, self.config
        t0 = time.perf_counter()
        row["gripper_open_m"] = robot.open_gripper(grasp.pose.width_m + cfg.width_margin_m)
        if cfg.closed_loop:
            grasp, poses = self._track(grasp, poses, row)
        else:
            self._approach_start(grasp, row)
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

    def _approach_start(self, grasp: PlannedGrasp, row: dict[str, Any]) -> None:
        """The robot's hook at the start of an approach (``on_approach_start(grasp_xy)``,
        optional: the simulated cell pushes an object there); what it returns goes into the
        row as ``push``."""
        hook = getattr(self.robot, "on_approach_start", None)
        if hook is not None:
            info = hook(np.asarray(grasp.pose.p_base, dtype=np.float64)[:2])
            if info is not None:
                row["push"] = info

    def _track(self, grasp: PlannedGrasp, poses: dict[str, np.ndarray],
               row: dict[str, Any]) -> tuple[PlannedGrasp, dict[str, np.ndarray]]:
        """The closed-loop approach (``LoopConfig.closed_loop``, :mod:`.tracking`): servo
        towards the pre-grasp of the grasp followed, re-detecting every period; returns
        the grasp followed last and its poses (the linear approach goes on from there).
        The row's ``closed_loop`` holds frames, switches, shift_m, ms per re-detection and
        the rate it reached."""
        from dataclasses import replace

        from egagrasp.hardware.poses import invert_transform

        from .tracking import (
            TRACK_RADIUS_M,
            ToolBox,
            arrived,
            mask_tool,
            nearest_grasp,
            step_towards,
        )

        robot, cfg = self.robot, self.config
        limits = robot.limits
        dt = 1.0 / cfg.closed_loop_hz
        speed = min(robot.speed if cfg.speed is None else cfg.speed, limits.max_speed)
        turn = limits.max_joint_speed if cfg.joint_speed is None else \
            min(cfg.joint_speed, limits.max_joint_speed)
        max_ticks = max(int(np.ceil(cfg.closed_loop_timeout_s * cfg.closed_loop_hz)), 1)
        box = ToolBox.default(max_opening_m=limits.max_width_m)
        if cfg.closed_loop_start is not None:
            robot.move_to(cfg.closed_loop_start, linear=False, speed=cfg.joint_speed)
        start_xy = np.asarray(grasp.pose.p_base, dtype=np.float64)[:2].copy()
        info: dict[str, Any] = {"frames": 0, "switches": 0, "refused_follows": 0,
                                "timeout": False}
        ms_redetect: list[float] = []
        ms_plan: list[float] = []
        max_step = 0.0
        ticks = 0
        locked = False
        self._approach_start(grasp, row)
        try:
            while True:
                current = robot.current_pose()
                if arrived(current, poses["pregrasp"]):
                    break
                if ticks >= max_ticks:
                    info["timeout"] = True
                    break
                if not locked and np.linalg.norm(poses["pregrasp"][:3, 3] - current[:3, 3]) \
                        <= cfg.closed_loop_lock_m:
                    locked = True  # the gripper above the object hides it: keep the grasp
                    info["locked_at_tick"] = ticks
                if locked:
                    target = step_towards(current, poses["pregrasp"], speed * dt, turn * dt)
                    max_step = max(max_step, float(np.linalg.norm(target[:3, 3]
                                                                  - current[:3, 3])))
                    robot.servo_to(target, dt, speed=speed)
                    ticks += 1
                    continue
                t0 = time.perf_counter()
                frame = self.camera.read()
                T_base_camera = self.T_base_camera()
                depth = mask_tool(frame.depth, frame.intrinsics,
                                  invert_transform(T_base_camera) @ current, box)
                t1 = time.perf_counter()
                plan = self.planner.plan(replace(frame, depth=depth), T_base_camera)
                t2 = time.perf_counter()
                ms_redetect.append(1000 * (t2 - t0))
                ms_plan.append(1000 * (t2 - t1))
                info["frames"] += 1
                near = [g for g in plan.grasps if g.pose is not None]
                j, dist = nearest_grasp([g.pose.p_base for g in near], grasp.pose.p_base,
                                        TRACK_RADIUS_M)
                if j is not None:
                    try:
                        new_poses = self._checked_poses(near[j], near[j].rank, current)
                    except (SafetyError, ValueError):
                        info["refused_follows"] += 1  # not followed: the last one is kept
                    else:
                        if dist > 1e-4:
                            info["switches"] += 1
                        grasp, poses = near[j], new_poses
                target = step_towards(current, poses["pregrasp"], speed * dt, turn * dt)
                max_step = max(max_step, float(np.linalg.norm(target[:3, 3] - current[:3, 3])))
                robot.servo_to(target, dt, speed=speed)
                ticks += 1
        finally:
            robot.servo_stop()
        shift = float(np.linalg.norm(np.asarray(grasp.pose.p_base, dtype=np.float64)[:2]
                                     - start_xy))
        mean = float(np.mean(ms_redetect)) if ms_redetect else None
        info.update(ticks=ticks, shift_m=round(shift, 5),
                    ms_redetect=None if mean is None else round(mean, 2),
                    hz=None if mean is None else round(1000.0 / mean, 2),
                    ms_plan=round(float(np.mean(ms_plan)), 2) if ms_plan else None,
                    rate_hz=cfg.closed_loop_hz, speed=speed, max_step_m=round(max_step, 5))
        row["closed_loop"] = info
        row["grasp_followed"] = grasp.to_dict()
        row["tcp_poses_followed"] = {k: _vec(v) for k, v in poses.items()}
        wanted = grasp.pose.width_m + cfg.width_margin_m
        if wanted > row["gripper_open_m"] + 1e-6:  # the grasp followed is wider
            row["gripper_open_m"] = robot.open_gripper(wanted)
        return grasp, poses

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
