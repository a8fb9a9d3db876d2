"""The same seed gives the same scene, the same image and the same trial outcome."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

from egagrasp.sim import (  # noqa: E402
    AnalyticPolicy,
    Gripper,
    SimCamera,
    World,
    attempt_grasp,
    build_scene,
    object_names,
    plan_scene,
)


def _run(world, index, seed=3):
    plan = plan_scene(index, seed=seed, layout="clutter", split="test")
    scene = build_scene(world, plan)
    gripper = Gripper(world)
    camera = SimCamera()
    frame = camera.capture(world, scene.materials, plan.rng("camera"))
    grasp = AnalyticPolicy(camera.table_depth())(frame).best.grasp  # (5,) pixels
    res, _ = attempt_grasp(world, gripper, grasp, frame.depth, frame.intrinsics,
                           frame.T_world_camera, objects=scene.bodies)
    return (plan.objects, np.array([world.pose(b) for b in scene.bodies]), frame.rgb,
            frame.depth, res.reason, res.picked,
            np.array([world.position(b) for b in scene.bodies]))


def test_same_seed_same_scene_and_outcome():
    with World() as w1, World() as w2:
        a = _run(w1, 2)
        _run(w2, 5)  # a different history in the second world must not matter
        b = _run(w2, 2)
    assert a[0] == b[0]
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])
    np.testing.assert_array_equal(np.isnan(a[3]), np.isnan(b[3]))
    np.testing.assert_array_equal(np.nan_to_num(a[3]), np.nan_to_num(b[3]))
    assert a[4] == b[4] and a[5] == b[5]
    np.testing.assert_array_equal(a[6], b[6])
    c = plan_scene(2, seed=4, layout="clutter", split="test")
    assert c.objects != a[0]


def test_object_split_is_fixed_and_disjoint():
    test, train = set(object_names("test")), set(object_names("train"))
    assert not test & train
    urdf_test = [n for n in test if n.startswith("urdf_")]
    assert len(urdf_test) == 100 and all(n.endswith("0") for n in test)
    assert "urdf_168" not in train  # its mesh does not load
    assert len([n for n in train if n.startswith("urdf_")]) == 898
    assert all(o in test for o in plan_scene(0, 0, "clutter", "test").objects)


def test_trials_from_a_restored_state_do_not_depend_on_history():
    from egagrasp.sim import sample_candidates

    with World() as world:
        plan = plan_scene(9, seed=1, layout="clutter", split="test")
        scene = build_scene(world, plan)
        gripper = Gripper(world)
        frame = SimCamera().capture(world, scene.materials, plan.rng("camera"))
        grasps, _ = sample_candidates(frame.seg, frame.perfect_depth, frame.intrinsics,
                                      scene.bodies, plan.rng("policy"), 12)
        state = world.save_state()

        def trial(g):
            world.restore_state(state)
            res, _ = attempt_grasp(world, gripper, g, frame.depth, frame.intrinsics,
                                   frame.T_world_camera, objects=scene.bodies)
            return res.reason, np.array([world.position(b) for b in scene.bodies])

        first = trial(grasps[0])
        for g in grasps[1:4]:  # whatever ran in between
            trial(g)
            again = trial(grasps[0])
            assert again[0] == first[0]
            np.testing.assert_array_equal(again[1], first[1])
