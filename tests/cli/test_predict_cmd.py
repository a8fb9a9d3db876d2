"""``egagrasp predict`` on the shared real tabletop frame (1280×720, uint16 mm depth)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from egagrasp.cli.main import main


def _predict(capsys, tabletop_dir, weights, *extra):
    argv = ["predict", "--rgb", str(tabletop_dir / "color.png"), "--depth",
            str(tabletop_dir / "depth.png"), "--camera", str(tabletop_dir / "camera.json"),
            "--weights", str(weights), "--threshold", "0", "--top-k", "3", *extra]
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    return captured.out


@pytest.fixture(scope="module")
def depth_range(tabletop_dir):
    raw = cv2.imread(str(tabletop_dir / "depth.png"), cv2.IMREAD_UNCHANGED)
    valid = raw[raw > 0].astype(np.float64) * 0.001
    return float(valid.min()), float(valid.max())


def test_predict_json_grasps_in_pixels_and_camera_metres(capsys, tabletop_dir, tiny_weights,
                                                         depth_range):
    out = json.loads(_predict(capsys, tabletop_dir, tiny_weights, "--json"))
    camera = json.loads((tabletop_dir / "camera.json").read_text())
    grasps = out["grasps"]
    assert out["image_size"] == [1280, 720] and out["backend"] == "torch"
    assert 1 <= len(grasps) <= 3
    scores = [g["score"] for g in grasps]
    assert scores == sorted(scores, reverse=True)
    lo, hi = depth_range
    for g in grasps:
        u, v = g["pixel"]
        assert 0 <= u < 1280 and 0 <= v < 720
        x, y, z = g["p_camera"]
        assert lo - 1e-6 <= z <= hi + 1e-6
        # p_camera projects back onto the grasp pixel
        assert camera["fx"] * x / z + camera["cx"] == pytest.approx(u, abs=0.05)
        assert camera["fy"] * y / z + camera["cy"] == pytest.approx(v, abs=0.05)
        # the metric opening is the pixel opening at that depth (camera looks at the table)
        assert g["width_m"] == pytest.approx(g["opening_px"] * z / camera["fx"], rel=0.05)
        assert -np.pi / 2 <= g["angle"] < np.pi / 2


def test_predict_text_and_figure(capsys, tabletop_dir, tiny_weights, tmp_path):
    fig = tmp_path / "fig.png"
    text = _predict(capsys, tabletop_dir, tiny_weights, "--out", str(fig))
    assert text.startswith("1. u=") and "p_camera = (" in text and "°" in text
    assert f"wrote {fig}" in text
    assert cv2.imread(str(fig)).shape == (360, 1700, 3)


def test_onnxruntime_gives_the_same_ranked_grasps(capsys, tabletop_dir, tiny_weights):
    torch_out = json.loads(_predict(capsys, tabletop_dir, tiny_weights, "--json"))
    ort_out = json.loads(_predict(capsys, tabletop_dir, tiny_weights, "--json", "--backend",
                                  "onnxruntime"))
    assert ort_out["backend"] == "onnxruntime"
    a, b = torch_out["grasps"], ort_out["grasps"]
    assert len(a) == len(b) >= 1
    for ga, gb in zip(a, b, strict=True):
        np.testing.assert_allclose(gb["pixel"], ga["pixel"], atol=0.5)
        np.testing.assert_allclose(gb["p_camera"], ga["p_camera"], atol=2e-3)
        assert gb["score"] == pytest.approx(ga["score"], abs=1e-3)
        assert gb["angle"] == pytest.approx(ga["angle"], abs=1e-2)
        assert gb["opening_px"] == pytest.approx(ga["opening_px"], abs=0.5)


def test_predict_without_camera_gives_pixels_only(capsys, tabletop_dir, tiny_weights):
    rc = main(["predict", "--rgb", str(tabletop_dir / "color.png"), "--depth",
               str(tabletop_dir / "depth.png"), "--weights", str(tiny_weights), "--threshold",
               "0", "--top-k", "1", "--json"])
    assert rc == 0
    g = json.loads(capsys.readouterr().out)["grasps"][0]
    assert g["p_camera"] is None and g["width_m"] is None and len(g["pixel"]) == 2


def test_predict_reports_the_backend_that_ran_an_onnx_file(capsys, tabletop_dir, tiny_weights,
                                                           tmp_path):
    pytest.importorskip("onnxruntime")
    from egagrasp import models
    from egagrasp.models.export import export_onnx

    onnx = export_onnx(models.load(tiny_weights), tmp_path / "tiny.onnx")
    out = json.loads(_predict(capsys, tabletop_dir, onnx, "--json"))  # no --backend given
    assert out["backend"] == "onnxruntime"
    text = _predict(capsys, tabletop_dir, onnx)
    assert "ms network (onnxruntime)" in text and "(torch)" not in text


def test_metric_workspace_box_keeps_grasps_inside_it(capsys, tabletop_dir):
    # the left half of the camera's view, in metres: every grasp's p_camera x is ≤ 0
    out = json.loads(_predict(capsys, tabletop_dir, "ggcnn2-dr", "--json", "--workspace",
                              "m:-1,-1,0,1"))
    assert out["grasps"] and all(g["p_camera"][0] <= 0.01 for g in out["grasps"])
    from egagrasp.cli.predict_cmd import workspace_mask

    d = np.full((4, 6), 2.0)
    cam = {"fx": 2.0, "fy": 2.0, "cx": 2.5, "cy": 1.5}
    # x = (u - 2.5)·2/2: u = 0..5 → -2.5..2.5 m; the box 0..1.6 keeps u = 3, 4
    m = workspace_mask("m:0,-9,1.6,9", (4, 6), d, cam)
    assert m[:, 3].all() and m[:, 4].all() and not m[:, [0, 1, 2, 5]].any()
    with pytest.raises(ValueError, match="needs --depth and --camera"):
        workspace_mask("m:0,0,1,1", (4, 6))
    with pytest.raises(ValueError, match="no pixel"):
        workspace_mask("m:50,50,60,60", (4, 6), d, cam)


@pytest.mark.parametrize("tilt", [30.0, 70.0])
def test_predict_reports_the_table_and_warns_outside_the_trained_tilts(capsys, tmp_path, tilt):
    """A simulated frame of a known camera: the fitted table matches the camera's pose, and
    only a view tilted beyond the packaged default's 0–60° gets the warning."""
    pytest.importorskip("pybullet")
    from egagrasp.sim import World, build_scene, plan_scene
    from egagrasp.sim.camera import SimCamera, default_intrinsics, default_pose
    from egagrasp.sim.world import TABLE_Z

    with World() as world:
        plan = plan_scene(0, seed=3, layout="nonclutter", split="test")
        scene = build_scene(world, plan)
        f = SimCamera(default_intrinsics(320), default_pose(tilt_deg=tilt)).capture(
            world, scene.materials, plan.rng("camera"))
    cv2.imwrite(str(tmp_path / "color.png"), cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
    depth_mm = np.where(np.isfinite(f.depth), np.round(f.depth * 1000), 0).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "depth.png"), depth_mm)
    (tmp_path / "camera.json").write_text(json.dumps({**f.intrinsics.to_dict(),
                                                      "depth_scale": 0.001}))
    rc = main(["predict", "--rgb", str(tmp_path / "color.png"), "--depth",
               str(tmp_path / "depth.png"), "--camera", str(tmp_path / "camera.json"),
               "--weights", "ggcnn2-dr", "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    out = json.loads(captured.out)
    table = out["table"]
    assert ("warning: the camera looks at the table" in captured.err) == (tilt > 60)
    # independent: the camera's height above the table plane and its tilt, from its pose
    T = np.asarray(f.T_world_camera)
    assert table["distance_m"] == pytest.approx(T[2, 3] - TABLE_Z, abs=0.01)
    assert table["tilt_deg"] == pytest.approx(tilt, abs=1.5)
    if tilt > 60:
        assert "70° from straight down" in table["warning"] and "0–60°" in table["warning"]
    else:
        assert table["warning"] is None
