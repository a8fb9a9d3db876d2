"""Fault injection, input checks (issue 24): the same frame files through ``predict``, ``serve``
and ``run``.  Each case damages one file of a copy of the real tabletop frame; ``predict``
must refuse it (exit status 2, one line naming the file and field, no traceback) and ``serve``
must refuse the same frame (422) in the same words — the checks of
:mod:`egagrasp.data.checks`.  A smooth tilted table with nothing on it gets no grasp and says
"no object above the support" in all three, while every real sample frame still gets grasps.
The clean frame is the control: it must pass (answered 200, exit status 0, grasps)."""

from __future__ import annotations

import base64
import json
import shutil
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile
from server_helpers import start_server

from egagrasp.camera import CameraIntrinsics
from egagrasp.cli.main import main
from egagrasp.hardware.protocols import make_frame

pytestmark = pytest.mark.fault

TIMEOUT = 60.0


# ---------------------------------------------------------------------- a frame folder


def _frame_dir(tabletop_dir: Path, dst: Path) -> Path:
    dst.mkdir(parents=True)
    for name in ("color.png", "depth.png", "camera.json"):
        shutil.copy(tabletop_dir / name, dst / name)
    return dst


def _camera(d: Path, **changes) -> None:
    cam = json.loads((d / "camera.json").read_text())
    cam.update(changes)
    (d / "camera.json").write_text(json.dumps(cam))


def _depth_units(d: Path) -> np.ndarray:
    return cv2.imread(str(d / "depth.png"), cv2.IMREAD_UNCHANGED)


def _float_tiff(d: Path, values: np.ndarray) -> None:
    (d / "depth.png").unlink()
    tifffile.imwrite(d / "depth.tiff", values.astype(np.float32))


def _depth_file(d: Path) -> Path:
    return next(p for p in (d / "depth.png", d / "depth.tiff") if p.is_file())


#: case → (damage(folder), the file it names, the words both predict and serve use)
CASES = {
    "cx = -5000 (a grasp 3.97 m off)": (
        lambda d: _camera(d, cx=-5000.0), "camera.json",
        "cx = -5000 is outside the image (the principal point must lie in [-0.5, 1279.5] "
        "for 1280×720)"),
    "cy = 1e12": (
        lambda d: _camera(d, cy=1e12), "camera.json", "cy = 1e+12 is outside the image"),
    "fx = fy = 1e-6 (0 grasps, no warning)": (
        lambda d: _camera(d, fx=1e-6, fy=1e-6), "camera.json",
        "fx = 1e-06 px is implausible for a 1280×720 image (allowed 256–6400 px: 0.2–5× the "
        "longer side)"),
    "fx = 1e6": (
        lambda d: _camera(d, fx=1e6), "camera.json", "fx = 1e+06 px is implausible"),
    "fy = 0": (
        lambda d: _camera(d, fy=0), "camera.json", "fy = 0 px is implausible"),
    "fx negative": (
        lambda d: _camera(d, fx=-631.5), "camera.json", "fx = -631.5 px is implausible"),
    "fx a string": (
        lambda d: _camera(d, fx="631.5"), "camera.json",
        "fx must be a number (pixels), got '631.5'"),
    "fx true": (
        lambda d: _camera(d, fx=True), "camera.json", "fx must be a number (pixels), got True"),
    "width of another camera": (
        lambda d: _camera(d, width=640), "camera.json", "width = 640 but the image is 1280×720"),
    "8-bit depth PNG read as millimetres (a table 2.7 cm away)": (
        lambda d: cv2.imwrite(str(d / "depth.png"),
                              np.clip(_depth_units(d) // 16, 0, 255).astype(np.uint8)),
        "depth.png", "integer depth must be 16-bit (device units), got uint8"),
    "float TIFF in millimetres": (
        lambda d: _float_tiff(d, _depth_units(d).astype(np.float32)), "depth.tiff",
        "looks like millimetres (median 451): expected metres, median within 0.02–20 m"),
    "all-zero depth PNG": (
        lambda d: cv2.imwrite(str(d / "depth.png"), np.zeros_like(_depth_units(d))),
        "depth.png", "has no valid pixel (all 0/NaN)"),
    "all-NaN float TIFF": (
        lambda d: _float_tiff(d, np.full(_depth_units(d).shape, np.nan)), "depth.tiff",
        "has no valid pixel (all 0/NaN)"),
    "float TIFF of 1e30": (
        lambda d: _float_tiff(d, np.full(_depth_units(d).shape, 1e30)), "depth.tiff",
        "is implausible: median 1e+30 m"),
    "float TIFF of 1 cm": (
        lambda d: _float_tiff(d, np.full(_depth_units(d).shape, 0.01)), "depth.tiff",
        "is implausible: median 0.01 m"),
}


def _predict(d: Path, capsys, *extra: str) -> tuple[int, str, str]:
    rc = main(["predict", "--rgb", str(d / "color.png"), "--depth", str(_depth_file(d)),
               "--camera", str(d / "camera.json"), *extra])
    out = capsys.readouterr()
    return rc, out.out, out.err


# ------------------------------------------------------------------------------- serve


@pytest.fixture(scope="module")
def serve(height_predictor):
    pytest.importorskip("fastapi")
    pytest.importorskip("uvicorn")
    from egagrasp.pipeline.service import create_app

    servers = {}

    def url(predictor=None):
        key = id(predictor) if predictor is not None else 0
        if key not in servers:
            servers[key] = start_server(create_app(predictor or height_predictor, top_k=3))
        return f"http://127.0.0.1:{servers[key][2].getsockname()[1]}/grasps"

    yield url
    for srv, thread, sock in servers.values():
        srv.should_exit = True
        thread.join(10)
        sock.close()


def _body(d: Path) -> dict:
    """The request a client sends for the files of folder ``d``."""
    depth = _depth_file(d)
    fmt = "tiff" if depth.suffix == ".tiff" else "png"
    intrinsics = json.loads((d / "camera.json").read_text())
    if fmt == "tiff":  # float metres: a depth scale is refused ("leave depth.scale out")
        intrinsics.pop("depth_scale", None)
    return {"rgb": {"format": "png", "data": base64.b64encode((d / "color.png").read_bytes())
                    .decode()},
            "depth": {"format": fmt, "data": base64.b64encode(depth.read_bytes()).decode()},
            "intrinsics": intrinsics}


def _post(url: str, body: dict) -> tuple[int, dict]:
    req = urllib.request.Request(url, data=json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=TIMEOUT) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"{}")


# ------------------------------------------------------------------------------- cases


def test_the_clean_frame_passes_predict_and_serve(tabletop_dir, tmp_path, capsys, serve):
    d = _frame_dir(tabletop_dir, tmp_path / "frame")
    rc, out, err = _predict(d, capsys, "--json")
    assert rc == 0, err
    res = json.loads(out)
    assert res["grasps"] and res["support"]["object"] is True
    status, answer = _post(serve(), _body(d))
    assert status == 200 and answer["grasps"], answer


@pytest.mark.parametrize("case", list(CASES))
def test_predict_and_serve_refuse_the_same_frame_in_the_same_words(case, tabletop_dir,
                                                                  tmp_path, capsys, serve):
    damage, file, words = CASES[case]
    d = _frame_dir(tabletop_dir, tmp_path / "frame")
    damage(d)
    rc, out, err = _predict(d, capsys)
    assert rc == 2, (case, out, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert file in err and words in err, (case, err)
    assert not out, out  # nothing predicted, nothing printed
    status, answer = _post(serve(), _body(d))
    assert status == 422, (case, status, answer)
    assert words in answer["detail"], (case, answer)


def test_a_camera_json_list_is_refused_naming_the_file(tabletop_dir, tmp_path, capsys):
    d = _frame_dir(tabletop_dir, tmp_path / "frame")
    (d / "camera.json").write_text("[631.5, 631.2, 638.4, 366.5]")
    rc, _, err = _predict(d, capsys)
    assert rc == 2 and "camera.json must hold a JSON object, got list" in err, err
    assert "Traceback" not in err


# ---------------------------------------------------------- nothing above the support


def _empty_table(tabletop_dir: Path, dst: Path, real_rgb: bool) -> Path:
    """The tabletop camera looking 25° off vertical at a smooth table 0.6 m away, with 4-mm
    waves (what a warped board and depth noise give) and nothing on it."""
    dst.mkdir(parents=True)
    cam = json.loads((tabletop_dir / "camera.json").read_text())
    (dst / "camera.json").write_text(json.dumps(cam))
    v, u = np.mgrid[0:cam["height"], 0:cam["width"]].astype(np.float64)
    t = np.radians(25.0)
    z = 0.6 / (np.sin(t) * (v - cam["cy"]) / cam["fy"] + np.cos(t)) \
        + 0.004 * np.sin(u / 40.0) * np.sin(v / 40.0)
    cv2.imwrite(str(dst / "depth.png"), np.round(z * 1000).astype(np.uint16))
    if real_rgb:
        shutil.copy(tabletop_dir / "color.png", dst / "color.png")
    else:
        cv2.imwrite(str(dst / "color.png"), np.full((cam["height"], cam["width"], 3), 128,
                                                    np.uint8))
    return dst


@pytest.fixture(scope="module")
def default_predictor():
    from egagrasp import models
    from egagrasp.engine.predict import Predictor

    return Predictor(models.load("ggcnn2-dr"))


def _frame(d: Path):
    from egagrasp.engine.predict import read_frame

    rgb, depth, cam = read_frame(d / "color.png", d / "depth.png", d / "camera.json")
    return make_frame(rgb, depth, CameraIntrinsics.from_dict(cam))


@pytest.mark.parametrize("real_rgb", [False, True], ids=["flat grey", "the real RGB"])
def test_an_empty_table_gets_no_grasp_in_predict_serve_and_run(real_rgb, tabletop_dir,
                                                               tmp_path, capsys, serve,
                                                               default_predictor):
    from egagrasp.pipeline.planner import GraspPlanner

    d = _empty_table(tabletop_dir, tmp_path / "table", real_rgb)
    frame = _frame(d)
    # the control: without the check the default model does find "grasps" on this table
    loose = GraspPlanner(default_predictor, frame.intrinsics, top_k=5, approach="camera",
                         require_object=False).plan(frame)
    assert len(loose.grasps) >= 3, loose.dropped

    rc, out, err = _predict(d, capsys)  # predict, text
    assert rc == 0, err
    assert out.startswith("no grasp: no object above the support: ") and "1. u=" not in out
    rc, out, err = _predict(d, capsys, "--json")
    res = json.loads(out)
    assert res["grasps"] == [] and res["support"]["object"] is False
    assert res["support"]["area_cm2"] < res["support"]["min_area_cm2"]
    assert all(g["reason"].startswith("no object above the support") for g in res["dropped"])

    status, answer = _post(serve(default_predictor), _body(d))  # serve
    assert status == 200 and answer["grasps"] == [], answer
    assert answer["support"]["message"].startswith("no object above the support")

    run = tmp_path / "run"  # run: the planner behind the robot loop
    assert main(["run", "--camera", f"replay:{d}", "--attempts", "1", "--run-dir", str(run)]) \
        == 0
    capsys.readouterr()
    row = json.loads((run / "attempts.jsonl").read_text().splitlines()[0])
    assert row["outcome"] == "no_grasp" and row["grasps"] == []
    assert row["plan"]["dropped"], row["plan"]
    assert all(g["reason"].startswith("no object above the support")
               for g in row["plan"]["dropped"])


def test_a_crop_model_is_checked_on_a_view_built_for_it(tabletop_dir, tmp_path, serve):
    """``serve`` with a crop model (the height heuristic): the empty table is refused from a
    5-mm top-down view of the frame, the real one is not."""
    d = _empty_table(tabletop_dir, tmp_path / "table", True)
    status, answer = _post(serve(), _body(d))
    assert status == 200 and answer["grasps"] == [], answer
    assert answer["support"]["object"] is False and answer["dropped"]
    status, answer = _post(serve(), _body(_frame_dir(tabletop_dir, tmp_path / "real")))
    assert status == 200 and answer["grasps"] and answer["support"]["object"] is True


def _sample_frames(samples: Path):
    """Every real sample frame as a planner frame: (name, Frame)."""
    from egagrasp.data import open_dataset
    from egagrasp.engine.predict import read_frame
    from egagrasp.topdown import range_to_z

    out = []
    for kind in ("cornell", "jacquard"):
        ds = open_dataset(kind, samples / kind, cache=False)
        for i in range(len(ds)):
            raw, k = ds.load_raw(i), ds.camera(i)
            depth = range_to_z(raw.depth, k) if ds.depth_is_range else raw.depth
            out.append((ds.item_ids[i], make_frame(raw.rgb, depth, k)))
    t = samples / "scenes" / "tabletop_rgbd"
    rgb, depth, cam = read_frame(t / "color.png", t / "depth.png", t / "camera.json")
    out.append(("tabletop_rgbd", make_frame(rgb, depth, CameraIntrinsics.from_dict(cam))))
    return out


def test_every_real_sample_frame_still_gets_grasps(samples, default_predictor):
    from egagrasp.pipeline.planner import GraspPlanner

    frames = _sample_frames(samples)
    assert len(frames) == 16
    for name, frame in frames:
        plan = GraspPlanner(default_predictor, frame.intrinsics, top_k=3,
                            approach="camera").plan(frame)
        assert plan.support["object"] is True, (name, plan.support)
        assert plan.support["area_cm2"] >= 10 * plan.support["min_area_cm2"], name
        assert plan.grasps, (name, plan.dropped)
