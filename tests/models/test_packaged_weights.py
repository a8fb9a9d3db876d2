"""The packaged models: the default ``ggcnn2-dr`` and ``eganet-s-dr`` (camera-aware, trained
on the domain-randomised simulator) and the first ``eganet-s-sim``: they ship in the package
and load by name; the default's grasps on rendered isolated boxes of the *test* split succeed
in simulation, and on the shared real frames it does what the model card says (the first
model does none of it)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from egagrasp import models
from egagrasp.models.hub import DEFAULT_WEIGHTS, PACKAGED, weights_dir


@pytest.mark.parametrize("name, arch, channels, view", [
    ("ggcnn2-dr", "ggcnn2", "d", "topdown"), ("eganet-s-dr", "eganet", "d", "topdown"),
    ("eganet-s-sim", "eganet", "drgb", "crop")])
def test_packaged_checkpoints_ship_and_describe_themselves(name, arch, channels, view):
    assert DEFAULT_WEIGHTS == "ggcnn2-dr"
    path = weights_dir() / PACKAGED[name]
    assert path.is_file(), f"{path} missing from the package"
    assert path.stat().st_size < 30e6  # "tens of MB at most"
    net = models.load(name)
    assert net.model_config["name"] == arch
    if arch == "eganet":
        assert net.model_config["options"]["base_channels"] == 16  # the half-width variant
    else:  # the released GG-CNN2 layout, depth only, heights above the local support
        assert net.model_config["options"]["upsample"] == "bilinear"
        assert net.preprocessing.ground == "local"
    prep = net.preprocessing
    assert (prep.channels, prep.view) == (channels, view)
    size = prep.input_size
    with torch.inference_mode():
        out = net.eval()(torch.zeros(1, prep.in_channels, size, size))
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
        u, v = (int(round(c)) for c in found.best.grasp[:2])
        on_object = bool(frame.seg[v, u] in scene.bodies)
        res, _ = attempt_grasp(world, Gripper(world), found.best.grasp, frame.depth,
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
    # card: 1/50), so even 2 of 4 happen by chance with probability < 0.3 %
    assert len(on_object) == len(BOXES), f"grasp centres off the box: {reasons}"
    assert len(succeeded) >= 2, f"only {succeeded} succeeded: {reasons}"


def test_default_model_transfers_to_the_shared_real_frames(samples):
    """The real-camera path as a user runs it, no options: evaluate on the Cornell and Jacquard
    samples with their cameras, predict on the tabletop frame.  The model card measured 6/10,
    3/5, the best grasp and 5/5 of the top five on objects (the first model: 0/10, 0/5, its
    best grasp on the robot mount).  The floors: issue 11's (≥ 4/10 Cornell, best grasp on an
    object), and one image of margin elsewhere for machine-to-machine float differences."""
    import cv2

    from egagrasp.camera import CameraIntrinsics
    from egagrasp.data import open_dataset
    from egagrasp.engine.evaluate import evaluate
    from egagrasp.engine.predict import Predictor, read_frame

    net = models.load(DEFAULT_WEIGHTS)
    correct = {}
    for kind in ("cornell", "jacquard"):
        ds = open_dataset(kind, samples / kind, prep=net.preprocessing, augment=False,
                          cache=False)
        correct[kind] = evaluate(net, ds).correct
    assert correct["cornell"] >= 4 and correct["jacquard"] >= 2, correct
    d = samples / "scenes" / "tabletop_rgbd"
    rgb, depth, cam = read_frame(d / "color.png", d / "depth.png", d / "camera.json")
    p = Predictor(net).predict(rgb, depth, top_k=5, camera=CameraIntrinsics.from_dict(cam))
    from pathlib import Path

    mask = cv2.imread(str(Path(__file__).parents[1] / "data" / "samples" /
                          "tabletop_objects_mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    on = [bool(mask[int(round(g[1])), int(round(g[0]))]) for g in p.grasps]
    assert on and on[0], f"best grasp off the objects: {p.grasps[:1]}"
    assert sum(on) >= 4, f"only {sum(on)} of the top 5 on objects"


def test_trained_views_of_packaged_fine_tuned_and_plain_models():
    """The packaged simulator-trained models know the tilts they saw; a checkpoint's own
    ``meta["trained_views"]`` wins; a model without either has no range (no warning)."""
    import types

    from egagrasp.models.hub import trained_views
    from egagrasp.topdown import SupportPlane, view_outside

    assert trained_views(models.load("ggcnn2-dr")) == {"tilt_deg": (0.0, 60.0)}
    own = types.SimpleNamespace(meta={"packaged_name": "ggcnn2-dr",
                                      "trained_views": {"tilt_deg": [0, 80]}})
    assert trained_views(own) == {"tilt_deg": (0.0, 80.0)}
    assert trained_views(types.SimpleNamespace(meta={})) is None
    assert trained_views(object()) is None

    def plane(deg):  # normal at ``deg`` from the optical axis, 0.5 m away
        t = np.radians(deg)
        return SupportPlane(np.array([0.0, np.sin(t), -np.cos(t)]), 0.5, 1.0, (0.0,) * 6)

    views = {"tilt_deg": (0.0, 60.0)}
    assert plane(59.0).tilt_deg == pytest.approx(59.0)
    assert view_outside(plane(59.0), views) is None
    assert "61° from straight down" in view_outside(plane(61.0), views)
    assert view_outside(plane(75.0), None) is None
    assert view_outside(plane(75.0), {"tilt_deg": (0.0, 80.0)}) is None
