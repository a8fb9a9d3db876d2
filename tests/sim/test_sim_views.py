"""Several images per scene (``sim generate --views``): one set of trials, labels projected
into every view that sees them."""

from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("pybullet")

from egagrasp.camera import CameraIntrinsics, camera_pose, grasp_to_pose  # noqa: E402
from egagrasp.data import FolderDataset  # noqa: E402
from egagrasp.data.frames import read_camera_json  # noqa: E402
from egagrasp.data.io import read_jacquard_grasps  # noqa: E402
from egagrasp.sim.generate import GenerateConfig, generate, project_grasps  # noqa: E402
from egagrasp.sim.gripper import PAD_WIDTH  # noqa: E402

CONFIG = GenerateConfig(scenes=2, layout="isolated", seed=11, candidates=16, domain="random",
                        materials=("opaque",))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    one = tmp_path_factory.mktemp("one")
    three = tmp_path_factory.mktemp("three")
    s1 = generate(one, CONFIG, progress=False)
    s3 = generate(three, replace(CONFIG, views=3), progress=False)
    return one, three, s1, s3


def test_the_first_view_is_the_one_view_run_byte_for_byte(runs):
    one, three, s1, s3 = runs
    files = [f for f in one.rglob("*") if f.is_file() and f.name != "generate.json"
             and not f.name.endswith("_scene.json")]
    assert len(files) >= 2 * 6
    for f in files:
        assert (three / f.relative_to(one)).read_bytes() == f.read_bytes(), f.name
    # the same trials: the verified grasps are counted once, the images three times a scene
    assert s3.grasps == s1.grasps and s3.outcomes == s1.outcomes
    assert s1.labelled <= s3.labelled <= 3 * s1.labelled and s3.labelled > s1.labelled
    assert json.loads((three / "generate.json").read_text())["views"] == 3
    assert "views" not in json.loads((one / "generate.json").read_text())


def _poses(root: __import__("pathlib").Path, prefix_glob: str):
    """The 3-D grasps of every label of the files matching ``prefix_glob``, read back from
    the written files (depth PNG + camera file) as a user's loader would."""
    import cv2

    out = {}
    for label in root.rglob(f"{prefix_glob}_grasps.txt"):
        prefix = label.name[: -len("_grasps.txt")]
        k, scale = read_camera_json(label.with_name(f"{prefix}_camera.json"))
        raw = cv2.imread(str(label.with_name(f"{prefix}_perfect_depth.png")), cv2.IMREAD_UNCHANGED)
        depth = np.where(raw > 0, raw * scale, np.nan)
        scene = label.name.split("_")[0].split("-v")[0]
        meta = json.loads(next(label.parent.glob(f"{scene}_*_scene.json")).read_text())
        if "-v" in prefix:
            v = int(prefix.split("_")[0].split("-v")[1])
            T = np.array(meta["views"][v - 1]["camera"]["T_world_camera"])
        else:
            T = np.array(meta["camera"]["T_world_camera"])
        grasps, _ = read_jacquard_grasps(label)
        out[prefix] = [grasp_to_pose(g, depth, k, T, approach="vertical") for g in grasps]
    return out


def test_every_projected_label_reads_back_as_a_verified_grasp(runs):
    _, three, _, s3 = runs
    first = _poses(three, "[0-9]" * 6 + "_*")
    others = _poses(three, "*-v*")
    assert sum(len(v) for v in others.values()) > 0
    for prefix, poses in others.items():
        scene = prefix.split("-v")[0]
        verified = next(v for p, v in first.items() if p.split("_")[0] == scene)
        for pose in poses:
            # a verified grasp with the same centre, closing direction and opening
            def matches(q, pose=pose):
                dyaw = abs((pose.yaw - q.yaw + np.pi / 2) % np.pi - np.pi / 2)
                return (np.linalg.norm(pose.p_base - q.p_base) < 0.006
                        and np.degrees(dyaw) < 3.0
                        and abs(pose.width_m - q.width_m) < 0.03 * q.width_m + 1e-3)

            assert any(matches(q) for q in verified), prefix


def test_the_views_load_as_one_object_in_the_dataset(runs):
    _, three, _, s3 = runs
    ds = FolderDataset(three, cache=False)
    assert len(ds) == s3.labelled
    # every view of an isolated scene is its object's: an object-wise split keeps them together
    by_object: dict = {}
    for item, obj in zip(ds.item_ids, ds.object_ids, strict=True):
        by_object.setdefault(obj, []).append(item)
    assert max(len(v) for v in by_object.values()) >= 2
    shapes = {ds.load_raw(i).depth.shape for i in range(len(ds))}
    assert len(shapes) >= 1


def _frame(T, k, seg, depth):
    return SimpleNamespace(T_world_camera=T, intrinsics=k, seg=seg, perfect_depth=depth)


def test_projection_into_a_closer_camera_by_hand_and_occlusion_drops_it():
    k = CameraIntrinsics(101, 101, 100.0, 100.0, 50.0, 50.0)
    # the source looks straight down from 1 m at a table at z = 0; the view from 0.5 m
    src_T, view_T = camera_pose(1.0), camera_pose(0.5)
    seg = np.full((101, 101), 7, np.int32)
    src = _frame(src_T, k, seg, np.full((101, 101), 1.0, np.float32))
    view = _frame(view_T, k, seg.copy(), np.full((101, 101), 0.5, np.float32))
    g = np.array([[50.0, 50.0, 0.3, 8.0, 2.4]])  # 8 px at 1 m = 8 cm opening
    out = project_grasps(g, np.array([7]), src, view, "vertical")
    assert out.shape == (1, 5)
    # half the distance: twice the pixels, the same angle, the centre on the optical axis
    np.testing.assert_allclose(out[0, :2], [50.0, 50.0], atol=1e-6)
    assert out[0, 2] == pytest.approx(0.3, abs=1e-6)
    assert out[0, 3] == pytest.approx(16.0, rel=1e-6)
    assert out[0, 4] == pytest.approx(PAD_WIDTH * 100.0 / 0.5, rel=1e-6)
    # another body in front of the centre, or a surface 1 cm above it: not visible
    occluded = _frame(view_T, k, seg.copy(), view.perfect_depth.copy())
    occluded.seg[50, 50] = 3
    assert len(project_grasps(g, np.array([7]), src, occluded, "vertical")) == 0
    raised = _frame(view_T, k, seg.copy(), np.full((101, 101), 0.49, np.float32))
    assert len(project_grasps(g, np.array([7]), src, raised, "vertical")) == 0
    # a finger outside the image: dropped
    wide = np.array([[50.0, 50.0, 0.0, 60.0, 2.4]])  # 60 cm → 120 px in the view
    assert len(project_grasps(wide, np.array([7]), src, view, "vertical")) == 0


def test_views_are_checked():
    with pytest.raises(ValueError, match="domain"):
        GenerateConfig(views=2)
    with pytest.raises(ValueError, match="views"):
        GenerateConfig(views=0, domain="random")


def test_cli_views_and_the_bench_compare_the_same_scenes(tmp_path, capsys):
    from egagrasp.bench.generate import bench_generate
    from egagrasp.cli.main import build_parser

    parser = build_parser()
    args = parser.parse_args(["sim", "generate", "--out", str(tmp_path / "g"), "--scenes", "1",
                              "--candidates", "8", "--domain", "random", "--views", "2",
                              "--seed", "3", "--json", "--no-progress"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    meta = json.loads(next((tmp_path / "g").rglob("*_scene.json")).read_text())
    assert meta["stats"]["views"] == 2 and len(meta["views"]) == 1
    assert out["labelled"] == meta["stats"]["labelled_images"]
    assert len(list((tmp_path / "g").rglob("000000-v1_*_RGB.png"))) == 1
    with pytest.raises(ValueError, match="domain"):
        bad = parser.parse_args(["sim", "generate", "--out", str(tmp_path / "f"),
                                 "--scenes", "1", "--views", "2"])
        bad.func(bad)

    rows, md = bench_generate(scenes=1, workers=1, seed=5, candidates=8, views=2)
    fv = rows["first_views"]
    assert fv["files"] >= 5 and fv["byte_identical"] == fv["files"]
    assert rows["views"]["grasps"] == rows["today"]["grasps"]
    assert rows["views"]["labels"] >= rows["today"]["labels"]
    assert "2 views per scene" in md


def test_dataset_stats_script_counts_what_the_files_hold(runs):
    import subprocess
    import sys
    from pathlib import Path

    _, three, _, s3 = runs
    script = Path(__file__).resolve().parents[2] / "scripts" / "dataset_stats.py"
    out = json.loads(subprocess.run([sys.executable, str(script), str(three)], check=True,
                                    capture_output=True, text=True).stdout)
    labels = list(three.rglob("*_grasps.txt"))
    assert out["total"]["labelled_images"] == len(labels) == s3.labelled
    assert out["total"]["labels"] == sum(len(read_jacquard_grasps(p)[0]) for p in labels)
    assert out["total"]["grasps"] == s3.grasps and out["total"]["scenes"] == 2
    assert out["instances"] == len({p.parent.name for p in labels})  # isolated: folder = object
    assert sum(out["cameras"].values()) == len(labels)

