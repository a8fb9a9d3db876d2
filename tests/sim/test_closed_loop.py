"""Objects pushed during the approach, and the closed loop that follows them (issue 26)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

pytest.importorskip("pybullet")

from egagrasp.sim.benchmark import BenchmarkConfig, run_benchmark, summarize  # noqa: E402
from egagrasp.sim.closed_loop import push_object  # noqa: E402


def test_a_push_moves_the_object_nearest_the_point_by_the_drawn_distance(world):
    near = world.add_box([0.02, 0.02, 0.02], [0.0, 0.0, 0.02])
    far = world.add_box([0.02, 0.02, 0.02], [0.25, 0.0, 0.02])
    world.settle()
    far_before = world.position(far).copy()
    rng = np.random.default_rng(3)
    info = push_object(world, [far, near], np.array([0.01, 0.0]), rng, (0.04, 0.04))
    assert info["body"] == near
    # the drawn direction, independently: the same generator's two draws
    check = np.random.default_rng(3)
    d, a = check.uniform(0.04, 0.04), check.uniform(-np.pi, np.pi)
    moved = world.position(near)[:2]
    assert np.allclose(moved, [d * np.cos(a), d * np.sin(a)], atol=5e-3)
    assert info["moved_m"] == pytest.approx(0.04, abs=5e-3)
    assert np.allclose(info["to_xy"], moved, atol=1e-6)
    assert np.allclose(world.position(far), far_before, atol=1e-3)  # the other stays


def _distance_to_pushed(row: dict) -> float:
    return float(np.linalg.norm(np.asarray(row["pose"]["p_world"][:2])
                                - np.asarray(row["push"]["to_xy"])))


def test_the_closed_loop_follows_a_pushed_object_and_the_open_loop_does_not():
    """The same scenes and pushes (5 cm): the grasp executed open-loop stays where the object
    was, the closed loop's lands on where it went (the analytic planner: no network)."""
    common = dict(policy="analytic", layout="isolated", trials=3, seed=5, push_m=(0.05, 0.05),
                  objects="train", kinds=("box", "cyl"))
    opened = run_benchmark(BenchmarkConfig(**common), progress=False)
    closed = run_benchmark(BenchmarkConfig(**common, closed_loop=True, loop_hz=10),
                           progress=False)
    for o, c in zip(opened, closed, strict=True):
        assert o["push"] == c["push"]  # the same push whatever the loop
        assert o["push"]["moved_m"] > 0.03
        assert o["loop"]["frames"] == 0 and c["loop"]["frames"] == 5  # 0.5 s at 10 Hz
        # (a grasp stands on the object, not at its centre: up to its half-size away)
        assert _distance_to_pushed(o) > 0.03
        assert _distance_to_pushed(c) < min(0.03, 0.6 * _distance_to_pushed(o)), c
    s = summarize(closed)
    assert s["ms_redetect"] == pytest.approx(np.mean([r["loop"]["ms_redetect"]
                                                      for r in closed]))
    # the planner alone is a part of each re-detection (the render is the rest)
    assert s["ms_replan"] == pytest.approx(np.mean([r["loop"]["ms_plan"] for r in closed]))
    assert all(0 < r["loop"]["ms_plan"] < r["loop"]["ms_redetect"] for r in closed)
    assert s["successes"] >= summarize(opened)["successes"]


def test_push_option_is_checked():
    from egagrasp.cli import sim_cmd

    assert sim_cmd._push_range("3-5") == (0.03, 0.05)
    assert sim_cmd._push_range("4") == (0.04, 0.04)
    for bad in ("5-3", "x", "-1", "40", "nan"):
        with pytest.raises(ValueError, match="--push"):
            sim_cmd._push_range(bad)
    parser = argparse.ArgumentParser(prog="egagrasp")
    sim_cmd.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["sim", "benchmark", "--policy", "analytic", "--trials", "1",
                              "--closed-loop", "--loop-hz", "0"])
    with pytest.raises(ValueError, match="--loop-hz"):
        args.func(args)
