"""``egagrasp run``: the grasp-and-place loop with a camera, a robot and a checkpoint.

    egagrasp run --camera replay:DIR --robot none --json        (the packaged EGA-Net)
    egagrasp run --camera replay:DIR --weights best.pt --backend onnxruntime --json
    egagrasp run --camera sim --robot sim --weights best.pt --attempts 20
    egagrasp run --camera sim --robot sim --push 3-5 --closed-loop --attempts 20
    egagrasp run --camera realsense --robot dry-run --weights best.pt --calibration cal.json
    egagrasp run --camera realsense:123456789 --robot ur:192.168.1.10 --weights best.pt \\
        --calibration cal.json --cell cell.json --attempts 10
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import logging
import sys
from pathlib import Path
from typing import Any

# the factories are library code (egagrasp.pipeline.factories, standard library imports only);
# imported here under their former names for the commands that use them (capture, calibrate,
# label, serve, bench)
from egagrasp.pipeline.factories import (  # noqa: F401
    CAMERAS,
    ROBOTS,
    load_predictor,
    open_camera,
    open_robot,
    open_sim_cell,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    from egagrasp.cli.weights_options import add_weights_arguments

    p = sub.add_parser(
        "run", help="grasp-and-place loop: camera → EGA-Net → safety checks → robot",
        description="Run grasp attempts with a camera, a grasp network and a robot, logging "
        "every attempt (frame, maps, chosen grasp, robot poses, outcome) into a run folder. "
        "See docs/robot.md.", formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--camera", required=True, help=CAMERAS)
    p.add_argument("--robot", default="none", help=ROBOTS + " (default none: plan only)")
    add_weights_arguments(p)
    p.add_argument("--calibration", default=None,
                   help="hand-eye calibration JSON (egagrasp calibrate); adds p_base")
    p.add_argument("--cell", default=None,
                   help="cell JSON: {safety: {...}, loop: {home, place, ...}, ur: {...}}")
    p.add_argument("--attempts", type=int, default=1, help="grasp attempts (default 1)")
    p.add_argument("--top-k", type=int, default=5, help="ranked grasps per frame")
    p.add_argument("--no-support-check", action="store_true",
                   help="plan even where nothing stands above the fitted support: for "
                        "glassware, which a depth camera barely sees (docs/model-card.md)")
    p.add_argument("--refit-table", action="store_true",
                   help="fit the table plane on every frame (default: keep it while each "
                        "new frame passes a cheap check, as for a fixed camera; "
                        "docs/camera-aware.md)")
    p.add_argument("--explore", type=float, default=None, metavar="P",
                   help="collect training data with exploration: each attempt tries the "
                        "top-k grasps in a random order with probability P (default 0; "
                        "seeded by --seed)")
    p.add_argument("--threshold", type=float, default=None,
                   help="minimum grasp quality of a peak (default: post-processing's 0.2)")
    p.add_argument("--approach", default="auto", choices=["auto", "vertical", "camera"],
                   help="gripper approach: vertical (top-down), along the camera ray, or auto "
                   "(vertical when calibrated)")
    p.add_argument("--workspace-mask", default=None,
                   help="PNG, non-zero where grasps may be (default: DIR/workspace_mask.png "
                   "of a replay folder when present)")
    p.add_argument("--run-dir", default=None, help="run folder (default runs/YYYYmmdd-HHMMSS)")
    p.add_argument("--no-save-frames", action="store_true",
                   help="do not write the per-attempt npz/jpg")
    p.add_argument("--device", default="cpu", help="torch device of the network")
    p.add_argument("--resolution", default="1280x720", help="RealSense colour WxH")
    p.add_argument("--fps", type=int, default=30, help="RealSense frame rate")
    p.add_argument("--gripper", default=None, choices=["robotiq", "tool-io", "none"],
                   help="UR gripper (default robotiq, or the cell file's)")
    p.add_argument("--closed-loop", action="store_true",
                   help="closed-loop approach: re-detect while servoing to the pre-grasp and "
                        "follow the grasp if the object moved (a robot that streams: ur, "
                        "sim, dry-run; docs/robot.md, 'Closed loop')")
    p.add_argument("--closed-loop-hz", type=float, default=None, metavar="HZ",
                   help="its re-detection rate (default 20, or the cell file's "
                        "loop.closed_loop_hz)")
    add_sim_cell_arguments(p)
    p.add_argument("--push", metavar="CM", default=None,
                   help="simulated cell: push the object nearest the chosen grasp this far at "
                        "the start of each approach, e.g. 3-5 (cm, drawn per attempt) or 4")
    p.add_argument("--yes", action="store_true",
                   help="do not ask for confirmation before moving a real robot")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (the ranked grasps and the summary)")
    p.set_defaults(func=run)


# ---------------------------------------------------------------------------- helpers


def add_sim_cell_arguments(p: argparse.ArgumentParser) -> None:
    """The simulated cell's options (``--camera sim``), shared by ``run`` and ``capture``."""
    p.add_argument("--sim-layout", default="clutter",
                   choices=["isolated", "nonclutter", "clutter"])
    p.add_argument("--sim-kinds", default=None,
                   help="object kinds of the simulated scenes: urdf,box,cyl (default), "
                        "everyday (bottles, mugs, fruit, tools…), or a comma list")
    p.add_argument("--sim-split", default="test", choices=["train", "test"],
                   help="object split of the simulated scenes (default test: objects no "
                        "packaged model was trained on)")
    p.add_argument("--sim-materials", default="opaque",
                   help="object materials drawn per object: opaque,transparent,specular")
    p.add_argument("--sim-tilt", type=float, default=0.0,
                   help="simulated camera tilt from looking straight down (degrees)")
    p.add_argument("--sim-distance", type=float, default=0.8,
                   help="simulated camera's distance from the table centre in m (default 0.8)")
    p.add_argument("--sim-n-objects", type=int, default=None,
                   help="objects per simulated scene (default: the layout's, 1 / 4 / 5)")
    p.add_argument("--sim-fresh-scenes", action="store_true",
                   help="a new scene for every attempt (independent trials, to measure a "
                        "success rate) instead of clearing the table first")
    p.add_argument("--seed", type=int, default=0, help="simulation seed")


def _read_cell(path: str | None) -> dict[str, Any]:
    """The validated cell file (``{}`` without one): see :func:`egagrasp.pipeline.cell.read_cell`."""
    if path is None:
        return {}
    from egagrasp.pipeline.cell import read_cell

    return read_cell(path)


def _confirm(args: Any, limits: Any) -> None:
    if args.yes:
        return
    msg = (f"About to move the robot at {args.robot} for {args.attempts} attempt(s) within "
           f"x {limits.workspace_min[0]:.2f}..{limits.workspace_max[0]:.2f}, "
           f"y {limits.workspace_min[1]:.2f}..{limits.workspace_max[1]:.2f}, "
           f"z {limits.floor_z:.3f}..{limits.workspace_max[2]:.2f} m, speed ≤ "
           f"{limits.max_speed:g} m/s. Keep the emergency stop at hand. Type 'yes': ")
    if not sys.stdin.isatty():
        raise ValueError("refusing to move a real robot without confirmation: run "
                         "interactively or pass --yes")
    if input(msg).strip().lower() != "yes":
        raise ValueError("not confirmed: nothing moved")


# -------------------------------------------------------------------------------- run


def run(args: Any) -> int:
    from egagrasp.cli.weights_options import chosen_backend
    from egagrasp.hardware.calibration import load_calibration
    from egagrasp.hardware.replay import read_workspace_mask
    from egagrasp.hardware.robot import SafetyLimits
    from egagrasp.pipeline.cell import LoopConfig
    from egagrasp.pipeline.loop import GraspLoop
    from egagrasp.plan import GraspPlanner

    if args.attempts < 1:
        raise ValueError(f"--attempts must be ≥ 1, got {args.attempts}")
    if not args.json:
        logging.basicConfig(level=logging.INFO, format="%(message)s")
    # the cell file is validated first: nothing is loaded, opened or connected with a bad one
    cell_cfg = _read_cell(args.cell)
    limits = SafetyLimits.from_dict(cell_cfg["safety"]) if "safety" in cell_cfg \
        else SafetyLimits()
    loop_cfg = dict(cell_cfg.get("loop", {}))
    if args.no_save_frames:
        loop_cfg["save_frames"] = False
    if getattr(args, "explore", None) is not None:
        loop_cfg["explore"] = args.explore
        loop_cfg.setdefault("explore_seed", args.seed)
    if getattr(args, "closed_loop", False):
        loop_cfg["closed_loop"] = True
    if getattr(args, "closed_loop_hz", None) is not None:
        loop_cfg["closed_loop_hz"] = args.closed_loop_hz
    cam_kind = args.camera.partition(":")[0]
    robot_kind = args.robot.partition(":")[0]
    if getattr(args, "push", None) is not None and cam_kind != "sim":
        raise ValueError("--push pushes objects of the simulated cell: it needs --camera sim")
    calibration = load_calibration(args.calibration) if args.calibration else None
    if robot_kind in ("ur", "dry-run") and calibration is None:
        raise ValueError(f"--robot {args.robot} needs --calibration (the camera pose in the "
                         "robot base frame; see `egagrasp calibrate`)")
    if robot_kind == "sim" and cam_kind != "sim":
        raise ValueError("--robot sim works with --camera sim (the simulated cell)")
    if robot_kind == "ur" and cam_kind == "sim":
        raise ValueError("a real robot with a simulated camera is not allowed")

    predictor = load_predictor(args.weights, args.model, args.device, args.threshold,
                               args.backend, model_options=dict(args.model_option))
    sim_cell = None
    camera = robot = None
    try:
        if cam_kind == "sim":
            sim_cell = open_sim_cell(args)
            if calibration is None:  # the simulator knows its camera pose exactly
                from egagrasp.hardware.calibration import HandEyeCalibration

                calibration = HandEyeCalibration("eye_to_hand", sim_cell.T_base_camera,
                                                 method="simulation")
            if robot_kind == "sim":
                loop_cfg.setdefault("place", sim_cell.place_pose)
        camera = open_camera(args.camera, args, cell_cfg, sim_cell)
        mask = None
        if args.workspace_mask:
            mask = read_workspace_mask(args.workspace_mask, camera.intrinsics.shape)
        elif getattr(camera, "workspace_mask", None) is not None:
            mask = camera.workspace_mask
        T = calibration.T_base_camera() if calibration is not None and \
            calibration.mode == "eye_to_hand" else None
        planner = GraspPlanner(predictor, camera.intrinsics, T, top_k=args.top_k,
                               approach=args.approach, workspace_mask=mask,
                               require_object=not args.no_support_check,
                               reuse_plane=not getattr(args, "refit_table", False))
        if robot_kind == "ur":
            _confirm(args, limits)
        robot = open_robot(args.robot, args, cell_cfg, limits, sim_cell)
        if robot_kind == "sim":
            loop_cfg.setdefault("home", robot.home)
            if loop_cfg.get("closed_loop"):  # the arm reaches in from outside the view
                loop_cfg.setdefault("closed_loop_start", sim_cell.approach_start_pose)
        run_dir = Path(args.run_dir or Path("runs") / _dt.datetime.now().strftime(
            "%Y%m%d-%H%M%S"))
        info = {"command": "egagrasp run", "camera": args.camera, "robot": args.robot,
                "weights": str(args.weights), "model": args.model,
                "backend": chosen_backend(args.backend, predictor),
                "calibration_file": args.calibration, "cell_file": args.cell,
                "workspace_mask": mask is not None}
        loop = GraspLoop(camera, planner, robot, run_dir, calibration,
                         LoopConfig.from_dict(loop_cfg), info)
        summary = loop.run(args.attempts)
    finally:
        for thing in (robot, camera, sim_cell):
            if thing is not None:
                thing.close()
    rows = loop.rows
    if args.json:
        out = {"run_dir": str(run_dir), "camera": args.camera, "robot": args.robot,
               "calibrated": calibration is not None,
               "image_size": [camera.intrinsics.width, camera.intrinsics.height],
               "grasps": rows[0].get("grasps", []) if rows else [],
               "summary": summary}
        if len(rows) > 1 or robot is not None:
            out["attempts"] = [{k: r.get(k) for k in ("attempt", "outcome", "message", "grasp",
                                                      "grasps", "frame_source")} for r in rows]
        print(json.dumps(out, indent=2))
    else:
        rate = summary["success_rate"]
        print(f"{summary['attempts']} attempt(s): " + ", ".join(
            f"{k} {v}" for k, v in summary["outcomes"].items() if v)
            + (f"; success rate {100 * rate:.1f}%" if rate is not None else "")
            + f"; log in {run_dir}")
    errors = [r for r in rows if r["outcome"] == "error"]
    return 1 if errors else 0
