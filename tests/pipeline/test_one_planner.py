"""One grasp planner for the simulator and the robot (issue 25, part 1): the simulated
benchmark's policies are :class:`egagrasp.pipeline.GraspPlanner` s returning its
:class:`~egagrasp.pipeline.Plan`, the benchmark executes the planned pose, and a network
plans in ``sim benchmark`` exactly what it plans in ``run`` (the same object, the same
grasps, the same refusals)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pybullet")

from egagrasp.camera import grasp_to_pose, invert_transform, project, transform_points  # noqa: E402
from egagrasp.engine.predict import Predictor  # noqa: E402
from egagrasp.pipeline import GraspPlanner, Plan, PlannedGrasp  # noqa: E402
from egagrasp.preprocessing import Preprocessing  # noqa: E402


@pytest.fixture()
def world():
    from egagrasp.sim import World

    w = World()
    yield w
    w.close()


def _box_scene(world):
    from egagrasp.sim import Gripper, SimCamera

    box = world.add_box((0.025, 0.04, 0.03), (0.0, 0.0, 0.03), mass=0.1, name="box")
    gripper = Gripper(world)
    world.settle()
    camera = SimCamera()
    frame = camera.capture(world, {box: "opaque"}, np.random.default_rng(0))
    return box, gripper, camera, frame


class PeaksBackend:
    """Quality peaks at the given image pixels (a 224² frame is the network's own grid),
    the first highest; angle 0, a 6-cm opening at the table's depth."""

    preprocessing = Preprocessing(input_size=224)

    def __init__(self, peaks, opening_px):
        self.peaks, self.opening_px = peaks, opening_px

    def __call__(self, x):
        s = x.shape[-1]
        yy, xx = np.mgrid[0:s, 0:s]
        q = sum(a * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 20.0)
                for a, (u, v) in zip((1.0, 0.8, 0.6), self.peaks, strict=False))
        q = q.astype(np.float32)
        return q, np.ones_like(q), np.zeros_like(q), \
            np.full_like(q, self.opening_px / self.preprocessing.width_scale)


def _box_pixel(frame, z=0.06):
    return project(transform_points(invert_transform(frame.T_world_camera), [0, 0, z]),
                   frame.intrinsics)


def test_every_sim_policy_is_the_planner_and_returns_its_plan(world):
    from egagrasp.sim.policies import AnalyticPolicy, ModelPolicy, OraclePolicy, RandomPolicy

    box, gripper, camera, frame = _box_scene(world)
    u, v = _box_pixel(frame)
    net = ModelPolicy(Predictor(PeaksBackend([(u, v)], 0.06 * frame.intrinsics.fx / 0.74)))
    policies = [net, RandomPolicy(np.random.default_rng(0)), AnalyticPolicy(camera.table_depth()),
                OraclePolicy(world, gripper, np.random.default_rng(0), candidates=12)]
    for policy in policies:
        assert isinstance(policy, GraspPlanner), policy
        plan = policy(frame)
        assert type(plan) is Plan, (policy.name, type(plan))
        assert np.allclose(plan.T_base_camera, frame.T_world_camera)  # the exact calibration
        if policy.name == "random" and not plan.grasps:
            continue  # a random pixel may have no depth (dropped, with its reason)
        best = plan.best
        assert isinstance(best, PlannedGrasp) and best.calibrated and best.rank == 0, policy.name
        # the pose is the one the benchmark executes: the grasp's pixels + the frame's depth,
        # straight down in the world frame
        again = grasp_to_pose(best.grasp, frame.depth, frame.intrinsics, frame.T_world_camera,
                              approach="vertical")
        assert np.allclose(best.pose.p_base, again.p_base), policy.name
        assert best.pose.width_m == pytest.approx(again.width_m)
        assert plan.scores[0] == best.score
    oracle = policies[-1](frame)
    assert oracle.info["verified"] and oracle.best.score == 1.0  # a simulated success first
    assert [g.rank for g in oracle.grasps] == list(range(len(oracle.grasps)))


def test_the_benchmark_and_run_plan_the_same_grasps(world):
    """The planner ``egagrasp run`` builds for the simulated cell and the benchmark's
    ModelPolicy give the same ranked 3-D grasps on one frame."""
    from egagrasp.sim.policies import ModelPolicy

    _, _, _, frame = _box_scene(world)
    u, v = _box_pixel(frame)
    predictor = Predictor(PeaksBackend([(u, v), (u + 30, v), (u, v + 30)],
                                       0.06 * frame.intrinsics.fx / 0.74))
    run_planner = GraspPlanner(predictor, frame.intrinsics, frame.T_world_camera, top_k=5,
                               approach="auto")  # as cli/run_cmd builds it
    sim_plan = ModelPolicy(predictor, top_k=5)(frame)
    run_plan = run_planner.plan(frame)
    assert sim_plan.to_dict()["grasps"] == run_plan.to_dict()["grasps"]
    assert sim_plan.dropped == run_plan.dropped and sim_plan.support == run_plan.support
    assert len(sim_plan.grasps) >= 2


def test_a_depth_hole_at_the_best_grasp_plans_the_next_one(world):
    """Before, the benchmark executed the network's best pixel whatever its depth (a hole:
    the trial's no_grasp) while ``run`` dropped it and took the next grasp; now both drop
    it, with the reason."""
    from egagrasp.sim.policies import ModelPolicy

    _, _, _, frame = _box_scene(world)
    u, v = _box_pixel(frame)
    first, second = (u, v - 14), (u, v + 14)  # two peaks on the box's long side
    policy = ModelPolicy(Predictor(PeaksBackend([first, second],
                                                0.06 * frame.intrinsics.fx / 0.74)))
    assert policy(frame).best.grasp[1] == pytest.approx(first[1], abs=1.5)  # the control
    depth = frame.depth.copy()
    r, c = int(round(first[1])), int(round(first[0]))
    depth[r - 4:r + 5, c - 4:c + 5] = np.nan  # wider than the planner's 3-px hole filling
    plan = policy(dataclasses.replace(frame, depth=depth))
    assert plan.best.grasp[1] == pytest.approx(second[1], abs=1.5)
    assert any(d["reason"].startswith("no valid depth") for d in plan.dropped), plan.dropped


def test_nothing_on_the_table_is_refused_in_the_simulator_too(world):
    from egagrasp.sim import SimCamera
    from egagrasp.sim.policies import AnalyticPolicy, ModelPolicy

    camera = SimCamera()
    frame = camera.capture(world, {}, np.random.default_rng(0))  # an empty table
    net = ModelPolicy(Predictor(PeaksBackend([(112, 112)], 30.0)))
    plan = net(frame)
    assert plan.grasps == [] and plan.support["object"] is False
    assert plan.why_empty().startswith("no object above the support: ")
    loose = ModelPolicy(Predictor(PeaksBackend([(112, 112)], 30.0)), require_object=False)
    assert loose(frame).grasps  # the control: the network does propose one
    analytic = AnalyticPolicy(camera.table_depth())(frame)
    assert analytic.grasps == [] and analytic.why_empty() == "no foreground"


class SpyPlanner(GraspPlanner):
    """The pipeline's planner, remembering what it saw and planned."""

    name = "spy"

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.seen, self.plans = [], []

    def plan(self, frame, T_base_camera=None, approach=None):
        self.seen.append((frame, T_base_camera, approach))
        self.plans.append(super().plan(frame, T_base_camera, approach))
        return self.plans[-1]


def test_the_benchmark_executes_the_planned_pose(tmp_path, height_predictor):
    from egagrasp.sim.benchmark import BenchmarkConfig, run_benchmark

    spy = SpyPlanner(height_predictor)  # no calibration of its own: the benchmark's camera
    rows = run_benchmark(BenchmarkConfig(layout="isolated", trials=2, seed=5), policy=spy,
                         progress=False)
    assert len(spy.plans) == 2
    for row, plan, (frame, T, approach) in zip(rows, spy.plans, spy.seen, strict=True):
        assert approach == "vertical" and np.allclose(T, frame.T_world_camera)
        assert row["policy"] == "spy"
        if plan.best is None:
            assert row["reason"] == "no_grasp" and row["no_grasp_why"] == plan.why_empty()
            continue
        assert row["grasp"] == [float(x) for x in plan.best.grasp]
        assert row["score"] == plan.best.score
        assert np.allclose(row["pose"]["p_world"], plan.best.pose.p_base)
        assert row["pose"]["width_m"] == plan.best.pose.width_m
        assert sum(row["dropped"].values()) == len(plan.dropped)


def test_perfect_depth_is_what_the_planner_sees(height_predictor):
    from egagrasp.sim.benchmark import BenchmarkConfig, run_benchmark

    spy = SpyPlanner(height_predictor)
    run_benchmark(BenchmarkConfig(layout="isolated", trials=1, seed=5, depth="perfect"),
                  policy=spy, progress=False)
    frame = spy.seen[0][0]
    assert frame.depth is frame.perfect_depth  # before, the network saw the stereo depth
    spy = SpyPlanner(height_predictor)
    run_benchmark(BenchmarkConfig(layout="isolated", trials=1, seed=5), policy=spy,
                  progress=False)
    frame = spy.seen[0][0]
    assert frame.depth is not frame.perfect_depth and np.isnan(frame.depth).any()
