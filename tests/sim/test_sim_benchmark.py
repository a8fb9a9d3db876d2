"""The benchmark: the oracle beats random; rows → metrics; the CLI runs."""

from __future__ import annotations

import argparse
import json

import pytest

pytest.importorskip("pybullet")

from egagrasp.sim.benchmark import (  # noqa: E402
    BenchmarkConfig,
    read_rows,
    run_benchmark,
    summarize,
    wilson_interval,
)


def test_wilson_interval():
    lo, hi = wilson_interval(0, 0)
    assert (lo, hi) == (0.0, 1.0)
    lo, hi = wilson_interval(91, 100)
    assert lo == pytest.approx(0.8377, abs=1e-3) and hi == pytest.approx(0.9519, abs=1e-3)
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=1e-3)


def test_oracle_beats_random(tmp_path):
    results = {}
    for policy in ("oracle", "random"):
        log = tmp_path / f"{policy}.jsonl"
        rows = run_benchmark(BenchmarkConfig(policy=policy, layout="isolated", trials=5,
                                             seed=11, oracle_candidates=24),
                             log=log, progress=False)
        assert read_rows(log) == json.loads(json.dumps(rows))  # logged before summarised
        results[policy] = summarize(rows)
    assert results["oracle"]["successes"] >= 4
    assert results["random"]["successes"] <= 1
    assert results["oracle"]["success_rate"] > results["random"]["success_rate"]
    assert set(results["random"]["reasons"]) <= {"success", "no_grasp",
                                                 "collision_on_approach", "missed",
                                                 "slipped"}


def test_cli_benchmark_and_generate_smoke(tmp_path, capsys):
    from egagrasp.cli import sim_cmd

    parser = argparse.ArgumentParser(prog="egagrasp")
    sub = parser.add_subparsers(dest="command")
    sim_cmd.add_parser(sub)
    args = parser.parse_args(["sim", "benchmark", "--policy", "analytic", "--layout",
                              "clutter", "--materials", "opaque,specular", "--trials", "2",
                              "--json", "--save-dir", str(tmp_path / "b")])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["trials"] == 2 and 0 <= out["success_rate"] <= 1
    assert {"successes", "ci95", "reasons", "ms_trial"} <= set(out)
    assert len(list((tmp_path / "b").glob("trial_*.png"))) == 2
    assert len(read_rows(tmp_path / "b" / "trials.jsonl")) == 2
    args = parser.parse_args(["sim", "generate", "--out", str(tmp_path / "g"), "--scenes",
                              "1", "--candidates", "4", "--layout", "clutter", "--json",
                              "--no-progress"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["done"] == 1
    assert list((tmp_path / "g").glob("clutter_000000/000000_clutter_scene.json"))
    args = parser.parse_args(["sim", "benchmark", "--layout", "isolated",
                              "--weights", str(tmp_path / "missing.pt")])
    with pytest.raises(ValueError, match="missing.pt"):
        args.func(args)
    args = parser.parse_args(["sim", "benchmark", "--policy", "random", "--distance", "4",
                              "--log", str(tmp_path / "far" / "rows.jsonl")])
    with pytest.raises(ValueError, match="--distance must be 0.2–3 m"):
        args.func(args)
    assert not (tmp_path / "far").exists()  # refused before anything is written


def test_model_policy_through_predictor(world):
    """A network (here a stand-in backend) → Predictor → pixels → pose → a successful pick."""
    import numpy as np

    from egagrasp.camera import invert_transform, project, transform_points
    from egagrasp.engine.predict import Predictor
    from egagrasp.preprocessing import Preprocessing
    from egagrasp.sim import Gripper, ModelPolicy, SimCamera, attempt_grasp

    box = world.add_box((0.025, 0.04, 0.03), (0.0, 0.0, 0.03), mass=0.1, name="box")
    gripper = Gripper(world)
    world.settle()
    frame = SimCamera().capture(world, {box: "opaque"}, np.random.default_rng(0))
    u, v = project(transform_points(invert_transform(frame.T_world_camera), [0, 0, 0.06]),
                   frame.intrinsics)
    opening_px = 0.06 * frame.intrinsics.fx / 0.74

    class Backend:  # quality peak on the box, angle 0 (across its 5 cm side)
        preprocessing = Preprocessing(input_size=224)

        def __call__(self, x):
            s = x.shape[-1]
            yy, xx = np.mgrid[0:s, 0:s]
            q = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 50.0).astype(np.float32)
            return q, np.ones_like(q), np.zeros_like(q), np.full_like(q, opening_px / 150.0)

    policy = ModelPolicy(Predictor(Backend()), name="stand-in")
    plan = policy(frame)
    best = plan.best
    assert abs(best.grasp[0] - u) < 1.5 and abs(best.grasp[1] - v) < 1.5
    # the planner's pose is the trial's: the frame's camera pose as the calibration
    assert best.calibrated and np.allclose(plan.T_base_camera, frame.T_world_camera)
    assert np.allclose(best.pose.approach, [0, 0, -1])  # vertical by default
    res, pose = attempt_grasp(world, gripper, best.grasp, frame.depth, frame.intrinsics,
                              frame.T_world_camera, objects=[box])
    assert np.allclose(pose.p_base, best.pose.p_base) and pose.width_m == best.pose.width_m
    assert res.success, res
