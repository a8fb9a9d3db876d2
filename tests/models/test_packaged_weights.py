"""The packaged default model (``eganet-s-sim``): ships in the package, loads by name, and the
grasps it predicts on rendered isolated boxes of the *test* split succeed in simulation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from egagrasp import models
from egagrasp.models.hub import DEFAULT_WEIGHTS, PACKAGED, weights_dir


def test_packaged_checkpoint_ships_and_describes_itself():
    assert DEFAULT_WEIGHTS == "eganet-s-sim"
    path = weights_dir() / PACKAGED[DEFAULT_WEIGHTS]
    assert path.is_file(), f"{path} missing from the package"
    assert path.stat().st_size < 30e6  # "tens of MB at most"
    net = models.load(DEFAULT_WEIGHTS)
    assert net.model_config["name"] == "eganet"
    assert net.model_config["options"]["base_channels"] == 16  # the documented half-width variant
    prep = net.preprocessing
    assert prep.channels == "drgb"
    size = prep.input_size
    with torch.inference_mode():
        out = net.eval()(torch.zeros(1, 4, size, size))
    assert all(m.shape == (1, 1, size, size) for m in out)
    assert all(torch.isfinite(m).all() for m in out)


# test-split boxes (object ids ending in 0: never in the training data); chosen before the
# weights were trained, as the first four boxes of the test split
BOXES = ["box_000", "box_010", "box_020", "box_030"]


def _trial(box: str):
    from egagrasp.engine.predict import Predictor
    from egagrasp.sim import Gripper, ModelPolicy, SimCamera, World, attempt_grasp
    from egagrasp.sim.camera import default_intrinsics, default_pose
    from egagrasp.sim.scenes import ScenePlan, build_scene

    world = World()
    try:
        plan = ScenePlan(index=0, seed=0, layout="isolated", objects=[box],
                         materials=["opaque"])
        scene = build_scene(world, plan)
        camera = SimCamera(default_intrinsics(224), default_pose())
        frame = camera.capture(world, scene.materials, plan.rng("camera"))
        policy = ModelPolicy(Predictor(models.load(DEFAULT_WEIGHTS)))
        found = policy(frame)
        assert found.best is not None, f"no grasp predicted on {box}"
        assert np.isfinite(found.scores).all()
        u, v = (int(round(c)) for c in found.best[:2])
        on_object = bool(frame.seg[v, u] in scene.bodies)
        res, _ = attempt_grasp(world, Gripper(world), found.best, frame.depth,
                               frame.intrinsics, frame.T_world_camera, "vertical",
                               objects=scene.bodies)
        return on_object, res
    finally:
        world.close()


def test_packaged_model_grasps_isolated_test_boxes_in_simulation():
    pytest.importorskip("pybullet")
    results = {box: _trial(box) for box in BOXES}
    on_object = [box for box, (on, _) in results.items() if on]
    succeeded = [box for box, (_, res) in results.items() if res.success]
    reasons = {box: res.reason for box, (_, res) in results.items()}
    # every predicted centre on the box; a random grasp succeeds ~2 % of the time (model
    # card: 1/50), so even 2 of 4 happen by chance with probability < 0.3 %.  The shipped
    # model (80 % on isolated test objects) grasps box_000 and box_030; box_010 and box_020
    # are "missed": it picks a quality peak near a box's end (docs/model-card.md)
    assert len(on_object) == len(BOXES), f"grasp centres off the box: {reasons}"
    assert len(succeeded) >= 2, f"only {succeeded} succeeded: {reasons}"
