"""The planner of a fixed camera keeps the fitted table plane (issue 26,
:class:`egagrasp.topdown.PlaneCache`): on by default where the planner is given the camera
(``run``, ``serve``), off for the simulator's policies and with ``reuse_plane=False``; the
grasps of a kept plane's frame are those of a fresh fit (tests/test_plane_reuse.py has the
tolerances for new frames)."""

from __future__ import annotations

import base64
import json
import urllib.request

import cv2
import numpy as np
import pytest

from egagrasp.pipeline.planner import GraspPlanner
from egagrasp.topdown import PlaneCache


@pytest.fixture(scope="module")
def default_predictor():
    from egagrasp import models
    from egagrasp.engine.predict import Predictor
    from egagrasp.models.hub import DEFAULT_WEIGHTS

    return Predictor(models.open_model(DEFAULT_WEIGHTS, log=None))


def test_the_planner_keeps_the_plane_and_plans_as_with_a_fresh_fit(tabletop, default_predictor):
    frame = tabletop.read()
    planner = GraspPlanner(default_predictor, tabletop.intrinsics, top_k=3)
    assert isinstance(planner.table, PlaneCache)
    first, again = planner.plan(frame), planner.plan(frame)
    assert first.table["plane"] == "fitted" and again.table["plane"] == "kept"
    fresh = GraspPlanner(default_predictor, tabletop.intrinsics, top_k=3, reuse_plane=False)
    assert fresh.table is None
    ref = fresh.plan(frame)
    assert ref.table["plane"] == "fitted"
    assert again.grasps and len(again.grasps) == len(ref.grasps)
    for a, b in zip(again.grasps, ref.grasps, strict=True):
        np.testing.assert_array_equal(a.grasp, b.grasp)
        np.testing.assert_array_equal(a.pose.p_camera, b.pose.p_camera)
    assert {k: v for k, v in again.table.items() if k != "plane"} == \
        {k: v for k, v in ref.table.items() if k != "plane"}
    # the depth shifted by 3 cm: the table moved, the planner refits
    moved = type(frame)(frame.rgb, frame.depth + 0.03, frame.intrinsics)
    assert planner.plan(moved).table["plane"] == "fitted"
    assert "lie within" in planner.table.last["why"]


def test_who_keeps_a_plane(height_predictor, tabletop):
    from egagrasp.sim.policies import ModelPolicy

    k = tabletop.intrinsics
    assert GraspPlanner(height_predictor).table is None  # each frame's own intrinsics
    assert ModelPolicy(height_predictor).table is None  # the simulator's independent trials
    assert isinstance(GraspPlanner(height_predictor, k).table, PlaneCache)
    assert GraspPlanner(height_predictor, k, reuse_plane=False).table is None
    assert isinstance(GraspPlanner(height_predictor, reuse_plane=True).table, PlaneCache)
    shared = PlaneCache()
    assert GraspPlanner(height_predictor, k, reuse_plane=shared).table is shared


def test_a_crop_models_support_check_keeps_the_plane(tabletop, height_predictor):
    frame = tabletop.read()
    planner = GraspPlanner(height_predictor, tabletop.intrinsics, top_k=3)
    a, b = planner.plan(frame), planner.plan(frame)
    assert planner.table.fitted == 1 and planner.table.kept == 1
    assert a.support == b.support and a.support["object"] is True


def test_run_has_a_refit_option():
    from egagrasp.cli.main import build_parser

    args = build_parser().parse_args(["run", "--camera", "replay:x", "--refit-table"])
    assert args.refit_table is True
    assert build_parser().parse_args(["run", "--camera", "replay:x"]).refit_table is False


def _post(url, body):
    req = urllib.request.Request(url, data=json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())


@pytest.mark.parametrize("reuse", [True, False])
def test_serve_keeps_the_plane_between_requests(tabletop_dir, reuse):
    """``create_app(reuse_plane=…)``, as ``egagrasp serve`` builds it (``--refit-table``
    turns the reuse off)."""
    pytest.importorskip("fastapi")
    pytest.importorskip("uvicorn")
    from server_helpers import start_server

    from egagrasp.cli import serve_cmd
    from egagrasp.cli.main import build_parser

    # the app the command builds (the packaged default, loaded as `serve` loads it)
    app = serve_cmd.build_app(build_parser().parse_args(
        ["serve"] + ([] if reuse else ["--refit-table"])))

    rgb = cv2.imread(str(tabletop_dir / "color.png"))
    depth = cv2.imread(str(tabletop_dir / "depth.png"), cv2.IMREAD_UNCHANGED)
    cam = json.loads((tabletop_dir / "camera.json").read_text())
    png = lambda a: base64.b64encode(cv2.imencode(".png", a)[1].tobytes()).decode()  # noqa: E731
    body = {"rgb": {"format": "png", "data": png(rgb)},
            "depth": {"format": "png", "data": png(depth), "scale": 0.001},
            "intrinsics": {k: cam[k] for k in ("fx", "fy", "cx", "cy", "width", "height")},
            "top_k": 2}
    srv, thread, sock = start_server(app)
    try:
        url = f"http://127.0.0.1:{sock.getsockname()[1]}/grasps"
        first, second = _post(url, body), _post(url, body)
    finally:
        srv.should_exit = True
        thread.join(10)
        sock.close()
    assert first["table"]["plane"] == "fitted"
    assert second["table"]["plane"] == ("kept" if reuse else "fitted")
    assert second["grasps"] == first["grasps"]
