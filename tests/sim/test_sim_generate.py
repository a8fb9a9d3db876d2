"""Dataset generation: files the project's FolderDataset reads, labels on the objects."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

from egagrasp.data import FolderDataset  # noqa: E402
from egagrasp.sim.generate import GenerateConfig, generate, parse_shard  # noqa: E402
from egagrasp.topdown import fit_table  # noqa: E402


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    root = tmp_path_factory.mktemp("simdata")
    config = GenerateConfig(scenes=2, layout="isolated", objects="train", seed=7,
                            candidates=16)
    summary = generate(root, config, workers=1, progress=False)
    return root, config, summary


def test_generated_files_load_through_folder_dataset(generated):
    root, config, summary = generated
    assert summary.done == 2 and summary.labelled >= 1 and summary.grasps >= 1
    ds = FolderDataset(root, cache=False)
    assert len(ds) == summary.labelled
    stereo = FolderDataset(root, depth="stereo", cache=False)
    assert len(stereo) == len(ds)
    for i in range(len(ds)):
        raw = ds.load_raw(i)
        assert raw.rgb.shape == (224, 224, 3) and raw.depth.shape == (224, 224)
        assert np.isfinite(raw.depth).all() and 0.6 < np.median(raw.depth) < 0.85
        # every label's centre lies on the object mask
        c = np.rint(raw.grasps[:, :2]).astype(int)
        assert raw.mask[c[:, 1], c[:, 0]].all()
        # the object id is the object: the folder name, e.g. urdf_123 / box_045
        obj = ds.object_ids[i]
        assert ds.item_ids[i].startswith(f"{obj}/") and ds.item_ids[i].endswith(f"_{obj}")
        meta = json.loads(next((root / obj).glob("*_scene.json")).read_text())
        assert meta["objects"][0]["name"] == obj
        sample = ds[i]  # the full training sample builds
        assert sample is not None
    sraw = stereo.load_raw(0)
    assert np.isnan(sraw.depth).any()  # the stereo model has holes


def test_generation_resumes_and_shards(generated, tmp_path):
    root, config, _ = generated
    again = generate(root, config, workers=1, progress=False)
    assert again.done == 0 and again.skipped == 2
    assert parse_shard("1/3") == (1, 3)
    with pytest.raises(ValueError):
        parse_shard("3/3")
    shard = generate(tmp_path, GenerateConfig(scenes=3, seed=7, candidates=4), shard="1/2",
                     progress=False)
    assert shard.done == 1  # scenes 1 only (of 0, 1, 2)
    assert len(list(tmp_path.rglob("*_scene.json"))) == 1
    name = next(tmp_path.rglob("*_scene.json")).name
    assert name.startswith("000001_")


def test_a_camera_further_away_is_recorded_and_a_mixed_folder_refused(tmp_path):
    """``distance_m`` moves the fixed camera along its axis: the scene file's pose and the
    table depth follow it; the default distance is not written into generate.json (older
    folders resume), another one is, and resuming with a third is refused."""
    far = GenerateConfig(scenes=1, layout="isolated", seed=3, candidates=4, tilt_deg=20.0,
                         distance_m=1.5)
    generate(tmp_path / "far", far, progress=False)
    meta = json.loads(next((tmp_path / "far").rglob("*_scene.json")).read_text())
    T = np.array(meta["camera"]["T_world_camera"])
    assert np.linalg.norm(T[:3, 3]) == pytest.approx(1.5, abs=1e-6)  # target: table centre
    assert T[2, 3] == pytest.approx(1.5 * np.cos(np.radians(20.0)), abs=1e-6)
    ds = FolderDataset(tmp_path / "far", cache=False)
    # the table, fitted in the written depth, lies 1.5·cos(20°) m from the camera centre
    plane = fit_table(ds.load_raw(0).depth, ds.camera(0))
    assert plane.distance == pytest.approx(1.5 * np.cos(np.radians(20.0)), abs=0.01)
    assert json.loads((tmp_path / "far" / "generate.json").read_text())["distance_m"] == 1.5
    near = GenerateConfig(scenes=1, layout="isolated", seed=3, candidates=4)
    generate(tmp_path / "near", near, progress=False)
    assert "distance_m" not in json.loads((tmp_path / "near" / "generate.json").read_text())
    with pytest.raises(ValueError, match="distance_m: 1.5 → 1.2"):
        generate(tmp_path / "far", GenerateConfig(scenes=1, layout="isolated", seed=3,
                                                  candidates=4, tilt_deg=20.0,
                                                  distance_m=1.2), progress=False)
    with pytest.raises(ValueError, match="distance_m"):
        GenerateConfig(distance_m=0.05)


def test_candidates_fit_the_gripper_as_a_tilted_camera_executes_them():
    """A chord along a 75°-tilted image's vertical is foreshortened about 4×: the sampler's
    single px-per-metre scale passes candidates the trial then opens wider than the gripper.
    Given the camera pose it keeps exactly those whose executed width fits."""
    from egagrasp.camera import grasp_to_pose
    from egagrasp.sim import World, build_scene, plan_scene, sample_candidates
    from egagrasp.sim.camera import SimCamera, default_intrinsics, default_pose
    from egagrasp.sim.gripper import MAX_OPENING

    limit = MAX_OPENING - 0.02  # the sampler's default max_opening_m
    with World() as world:
        plan = plan_scene(3, seed=5, layout="nonclutter", split="test")
        scene = build_scene(world, plan)
        cam = SimCamera(default_intrinsics(224), default_pose(tilt_deg=75))
        f = cam.capture(world, scene.materials, plan.rng("camera"))
    args = (f.seg, f.perfect_depth, f.intrinsics, scene.bodies)

    def width(g):
        return grasp_to_pose(g, f.perfect_depth, f.intrinsics, f.T_world_camera,
                             approach="vertical").width_m

    plain, _ = sample_candidates(*args, np.random.default_rng(0), 100)
    checked, _ = sample_candidates(*args, np.random.default_rng(0), 100,
                                   T_world_camera=f.T_world_camera, approach="vertical")
    widths = np.array([width(g) for g in plain])
    assert (widths > limit).sum() >= 10  # the defect: many candidates the gripper cannot open
    assert len(checked) and all(width(g) <= limit for g in checked)
    # the same draws, only the too-wide ones gone
    key = lambda rows: sorted(map(tuple, np.round(rows, 6)))  # noqa: E731
    assert key(checked) == key(plain[widths <= limit])


@pytest.mark.parametrize("layout, index", [("isolated", 3), ("clutter", 1)])
def test_precheck_refuses_only_what_the_full_trial_calls_a_collision(layout, index):
    """Today's labelling (approach pre-check, visual-less restores) against every candidate
    simulated as the first generator did, on the same settled scene: the same outcome for
    every candidate, and the pre-check refused some (so the comparison means something)."""
    from egagrasp.sim.generate import _randomised_frame, label_candidates
    from egagrasp.sim.gripper import Gripper
    from egagrasp.sim.policies import sample_candidates
    from egagrasp.sim.scenes import build_scene
    from egagrasp.sim.world import World

    config = GenerateConfig(scenes=10, layout=layout, seed=5, domain="random")
    plan = config.plan(index)
    outcomes = {}
    for precheck in (False, True):  # each in a freshly built world, as generate_scene is
        with World() as world:
            scene = build_scene(world, plan)
            gripper = Gripper(world)
            frame, _ = _randomised_frame(world, scene, plan, "tiny")
            grasps, targets = sample_candidates(
                frame.seg, frame.perfect_depth, frame.intrinsics, scene.bodies,
                plan.rng("candidates"), 40, T_world_camera=frame.T_world_camera)
            poses = [world.pose(b) for b in scene.bodies]
            outcomes[precheck] = label_candidates(world, gripper, frame, scene.bodies, grasps,
                                                  targets, "vertical", precheck=precheck)
            # the settled scene is left behind (its poses go into _scene.json)
            assert all(np.allclose(world.pose(b), T)
                       for b, T in zip(scene.bodies, poses, strict=True))
    full, fast = outcomes[False], outcomes[True]
    assert fast == full
    assert full.count("collision_on_approach") >= 3 and full.count("success") >= 3


def test_depth_is_stored_as_16_bit_png_within_a_twentieth_of_a_millimetre(tmp_path):
    from egagrasp.data import io
    from egagrasp.data.frames import encode_depth_png
    from egagrasp.sim.generate import DEPTH_SCALE

    rng = np.random.default_rng(0)
    depth = rng.uniform(0.2, 4.0, (60, 80)).astype(np.float32)
    depth[5, 5], depth[6, 6], depth[7, 7] = np.nan, 0.0, 7.0  # holes, beyond 6.55 m
    path = tmp_path / "x_stereo_depth.png"
    path.write_bytes(encode_depth_png(depth, DEPTH_SCALE, path))
    back = io.read_depth(path, depth_scale=DEPTH_SCALE)
    ok = np.isfinite(depth) & (depth > 0) & (depth < 6.5)
    assert np.abs(back[ok] - depth[ok]).max() <= DEPTH_SCALE / 2 + 1e-7
    assert np.isnan(back[5, 5]) and np.isnan(back[6, 6]) and np.isnan(back[7, 7])


def test_a_randomised_scene_takes_under_a_megabyte_per_labelled_image(tmp_path):
    s = generate(tmp_path, GenerateConfig(scenes=2, seed=3, candidates=12, domain="random"),
                 progress=False)
    assert s.labelled >= 1
    files = [p for p in tmp_path.rglob("*") if p.is_file() and p.parent != tmp_path]
    assert not any(p.suffix == ".tiff" for p in files)
    assert sum(p.stat().st_size for p in files) / s.labelled < 1_000_000
    cam = json.loads(next(tmp_path.rglob("*_camera.json")).read_text())
    assert cam["depth_scale"] == 1e-4
