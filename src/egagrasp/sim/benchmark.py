"""Simulated pick-and-place benchmark: render → plan → pixel + depth → 3-D pose → execute.

One trial per scene: scene ``i`` of the run seeded ``seed`` is built (objects of the chosen
split, default the *test* objects), rendered with the materials' camera model, and planned by
a :class:`egagrasp.plan.GraspPlanner` — the planner of ``egagrasp run`` (a network:
:class:`~.policies.ModelPolicy`; or a baseline of :mod:`.policies`) — with the camera pose
``T_world_camera`` as its calibration: ranked image grasps, each turned into a pose by
:func:`egagrasp.camera.grasp_to_pose` from the *measured* depth (``depth='stereo'``, holes and
all; ``'perfect'``: the renderer's), grasps without depth dropped, and none at all where
nothing stands on the support.  The best planned pose is executed by the floating gripper
(:func:`~.gripper.execute_grasp`); no planned grasp is the trial's ``no_grasp``.

Log first: each trial is one JSON row (appended and flushed before the next trial starts);
:func:`summarize` computes every figure from the rows.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from egagrasp.grasp.metric import wilson_interval  # the one helper (train/evaluate use it too)

from .gripper import REASONS


@dataclass(frozen=True)
class BenchmarkConfig:
    """What to run (see ``egagrasp sim benchmark --help``)."""

    policy: str = "analytic"
    layout: str = "isolated"
    materials: tuple[str, ...] = ("opaque",)
    trials: int = 20
    seed: int = 0
    objects: str = "test"
    n_objects: int | None = None
    depth: str = "stereo"  # stereo | perfect: which depth the planner and executor see
    approach: str = "vertical"
    size: int = 224
    tilt_deg: float = 0.0
    #: the camera's distance from the table centre (m)
    distance_m: float = 0.8
    oracle_candidates: int = 48
    renderer: str = "auto"
    #: object kinds scenes draw from (default: :data:`.scenes.KINDS`)
    kinds: tuple[str, ...] = ("urdf", "box", "cyl")
    #: push the object nearest the planned grasp this far (m, drawn from the range) at the
    #: start of the approach (:mod:`.closed_loop`); None = no push
    push_m: tuple[float, float] | None = None
    #: re-detect during the approach and follow the grasp (:func:`.closed_loop.follow`)
    closed_loop: bool = False
    #: the closed loop's re-detection rate (Hz) and the approach's transit time (s)
    loop_hz: float = 20.0
    transit_s: float = 0.5


def draw_grasp(rgb: np.ndarray, grasp, ok: bool | None = None, scale: int = 2) -> np.ndarray:
    """BGR image (``scale``× larger) with the grasp rectangle drawn (green = success,
    red = failure, yellow = unknown) by :func:`egagrasp.viz.draw_grasps`."""
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    if grasp is None:
        return img
    from egagrasp.viz import draw_grasps

    colour = (0, 200, 255) if ok is None else ((0, 200, 0) if ok else (0, 0, 230))
    return draw_grasps(img, np.asarray(grasp, dtype=np.float64)[None, :5], colour,
                       linewidth=1.4, scale=scale)


#: ``factory(world, gripper, camera, rng) -> planner`` (a :class:`~egagrasp.plan.GraspPlanner`)
PolicyFactory = Callable[..., Any]


def _baseline_factory(config: BenchmarkConfig) -> PolicyFactory:
    from .policies import make_policy

    def factory(world, gripper, camera, rng):
        options = {"approach": config.approach}
        if config.policy == "oracle":
            options["candidates"] = config.oracle_candidates
        return make_policy(config.policy, world, gripper, camera, rng, **options)

    return factory


def run_benchmark(config: BenchmarkConfig, policy: Any = None,
                  log: str | os.PathLike | None = None, save_dir: str | os.PathLike | None = None,
                  progress: bool | str = True) -> list[dict]:
    """Run ``config.trials`` trials; returns the trial rows (also appended to ``log``).

    ``progress``: show a progress bar (a string: the bar's label, default "sim benchmark P").

    ``policy``: the planner of every trial — a :class:`egagrasp.plan.GraspPlanner` (e.g.
    :class:`~.policies.ModelPolicy`, or the very planner ``egagrasp run`` builds), called as
    ``policy.plan(frame, T_world_camera, approach=config.approach)``; None = the baseline
    named ``config.policy``.
    """
    from .world import pybullet

    pybullet()  # an install hint when it is missing; its import banner silenced
    from tqdm import tqdm

    from .camera import SimCamera, check_distance, default_intrinsics, default_pose, wants_egl
    from .closed_loop import follow, push_object
    from .gripper import Gripper, execute_grasp
    from .scenes import build_scene, plan_scene
    from .world import World

    if config.depth not in ("stereo", "perfect"):
        raise ValueError(f"depth must be 'stereo' or 'perfect', got {config.depth!r}")
    check_distance(config.distance_m, "--distance")
    factory = (lambda *a: policy) if policy is not None else _baseline_factory(config)
    name = getattr(policy, "name", "model") if policy is not None else config.policy
    save = Path(save_dir) if save_dir else None
    if save:
        save.mkdir(parents=True, exist_ok=True)
    log_f = None
    if log:
        Path(log).parent.mkdir(parents=True, exist_ok=True)
        log_f = open(log, "a", buffering=1)
    rows: list[dict] = []
    intrinsics = default_intrinsics(config.size)
    world = World(egl=wants_egl(config.renderer, intrinsics))
    camera = SimCamera(intrinsics, default_pose(config.distance_m, config.tilt_deg),
                       renderer=config.renderer)
    try:
        label = progress if isinstance(progress, str) else f"sim benchmark {name}"
        for i in tqdm(range(config.trials), desc=label, unit="trial", disable=not progress):
            plan = plan_scene(i, config.seed, config.layout, config.objects, config.n_objects,
                              config.materials, kinds=config.kinds)
            t0 = time.perf_counter()
            scene = build_scene(world, plan)
            gripper = Gripper(world)
            t1 = time.perf_counter()
            frame = camera.capture(world, scene.materials, plan.rng("camera"))
            t2 = time.perf_counter()
            planner = factory(world, gripper, camera, plan.rng("policy"))
            # the planner sees the depth the trial is run with (and executes its pose)
            seen = frame if config.depth == "stereo" else \
                dataclasses.replace(frame, depth=frame.perfect_depth)
            result_plan = planner.plan(seen, frame.T_world_camera, approach=config.approach)
            t3 = time.perf_counter()
            best = result_plan.best
            grasp = None if best is None else best.grasp
            pose = None if best is None else best.pose
            moved = {}
            if config.push_m is not None or config.closed_loop:
                if config.push_m is not None and pose is not None:
                    moved["push"] = push_object(world, scene.bodies, pose.p_base,
                                                plan.rng("push"), tuple(config.push_m))
                fol = follow(world, gripper, camera, planner, scene.materials, pose,
                             plan.rng("loop"), approach=config.approach,
                             transit_s=config.transit_s, rate_hz=config.loop_hz,
                             closed_loop=config.closed_loop, depth=config.depth)
                moved["loop"] = fol.info()
                if fol.pose is not None and fol.pose is not pose:
                    pose, grasp = fol.pose, fol.pose.grasp
            res = execute_grasp(world, gripper, pose, objects=scene.bodies)
            t4 = time.perf_counter()
            row = {
                "trial": i, "seed": config.seed, "scene": plan.name, "policy": name,
                "layout": config.layout, "objects": scene.names,
                "materials": [scene.materials[b] for b in scene.bodies],
                "depth": config.depth, "approach": config.approach,
                "grasp": None if grasp is None else [float(v) for v in grasp],
                "score": None if best is None else float(best.score),
                "pose": None if pose is None else {"p_world": pose.p_base.tolist(),
                                                   "yaw": pose.yaw, "width_m": pose.width_m},
                "success": bool(res.success), "reason": res.reason, "picked": res.picked,
                "held": res.held, "ms_scene": 1000 * (t1 - t0), "ms_render": 1000 * (t2 - t1),
                "ms_predict": 1000 * (t3 - t2), "ms_execute": 1000 * (t4 - t3),
                "ms_trial": 1000 * (t4 - t1), "sim_s": res.sim_time,
                "plan_info": {k: v for k, v in result_plan.info.items()
                              if isinstance(v, (int, float, str, bool))},
                "dropped": dict(Counter(d["reason"] for d in result_plan.dropped)),
                **moved,
            }
            if best is None:
                row["no_grasp_why"] = result_plan.why_empty()
            if log_f:
                log_f.write(json.dumps(row) + "\n")
            rows.append(row)
            if save:
                img = draw_grasp(frame.rgb, grasp, res.success)
                cv2.imwrite(str(save / f"trial_{i:04d}_{res.reason}.png"), img)
    finally:
        if log_f:
            log_f.close()
        world.close()
    return rows


def read_rows(path: str | os.PathLike) -> list[dict]:
    """Trial rows of a JSONL log."""
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def summarize(rows: list[dict]) -> dict:
    """Success rate, 95% Wilson interval, failure reasons and timings from trial rows."""
    n = len(rows)
    k = sum(bool(r["success"]) for r in rows)
    lo, hi = wilson_interval(k, n)
    reasons = Counter(r["reason"] for r in rows)

    def mean(key: str) -> float | None:
        vals = [r[key] for r in rows if r.get(key) is not None]
        return float(np.mean(vals)) if vals else None

    first = rows[0] if rows else {}
    return {
        "policy": first.get("policy"), "layout": first.get("layout"),
        "success_rate": k / n if n else 0.0, "successes": k, "trials": n,
        "ci95": [lo, hi],
        "reasons": {r: reasons.get(r, 0) for r in REASONS if reasons.get(r, 0)},
        "ms_predict": mean("ms_predict"), "ms_trial": mean("ms_trial"),
        "ms_render": mean("ms_render"), "ms_execute": mean("ms_execute"),
        "ms_scene": mean("ms_scene"),
        **_moved_summary(rows),
    }


def _moved_summary(rows: list[dict]) -> dict:
    """The push and closed-loop figures of trials that had them (:mod:`.closed_loop`)."""
    out: dict = {}
    moved = [r["push"]["moved_m"] for r in rows if r.get("push")]
    if moved:
        out["push_moved_m"] = float(np.mean(moved))
    ms = [r["loop"]["ms_redetect"] for r in rows
          if r.get("loop") and r["loop"].get("ms_redetect") is not None]
    if ms:
        out["ms_redetect"] = float(np.mean(ms))
        out["redetect_hz"] = 1000.0 / out["ms_redetect"]
        out["loop_switches"] = float(np.mean([r["loop"]["switches"] for r in rows
                                              if r.get("loop")]))
        mp = [r["loop"]["ms_plan"] for r in rows
              if r.get("loop") and r["loop"].get("ms_plan") is not None]
        if mp:  # the planner alone: a real camera delivers its frames without a render
            out["ms_replan"] = float(np.mean(mp))
            out["replan_hz"] = 1000.0 / out["ms_replan"]
    return out


def format_summary(s: dict) -> str:
    """Human-readable lines of a :func:`summarize` result."""
    lo, hi = s["ci95"]
    lines = [f"{s['policy']} on {s['layout']}: success {s['successes']}/{s['trials']} = "
             f"{100 * s['success_rate']:.1f}% (95% Wilson CI {100 * lo:.1f}–{100 * hi:.1f}%)"]
    fails = {k: v for k, v in s["reasons"].items() if k != "success"}
    lines.append("failures: " + (", ".join(f"{k} {v}" for k, v in fails.items()) or "none"))
    if s["ms_trial"] is not None:
        lines.append(f"ms per prediction {s['ms_predict']:.1f}, per trial {s['ms_trial']:.1f} "
                     f"(render {s['ms_render']:.1f}, execute {s['ms_execute']:.1f}; scene "
                     f"building {s['ms_scene']:.1f} not counted)")
    if s.get("push_moved_m") is not None:
        lines.append(f"pushed objects moved {100 * s['push_moved_m']:.1f} cm on average")
    if s.get("ms_redetect") is not None:
        lines.append(f"closed loop: {s['ms_redetect']:.1f} ms per re-detection with the "
                     f"render ({s['redetect_hz']:.1f} Hz reachable)"
                     + (f", {s['ms_replan']:.1f} ms of it the planner ({s['replan_hz']:.1f} "
                        "Hz with a camera that delivers frames)" if "ms_replan" in s else "")
                     + f", {s['loop_switches']:.1f} updates of the grasp per trial")
    return "\n".join(lines)
