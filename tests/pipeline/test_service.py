"""The HTTP service: a real uvicorn server on 127.0.0.1 (a free port) answering real HTTP
requests from a client in the test; malformed requests get 4xx with a message."""

from __future__ import annotations

import base64
import json
import urllib.error
import urllib.request
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest

pytest.importorskip("fastapi")
uvicorn = pytest.importorskip("uvicorn")

from server_helpers import start_server  # noqa: E402

from egagrasp.pipeline.service import create_app, encode_array  # noqa: E402

TIMEOUT = 30.0  # s per request: every request is bounded


@pytest.fixture(scope="module")
def server(height_predictor):
    app = create_app(height_predictor, top_k=3)
    srv, thread, sock = start_server(app)
    yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    srv.should_exit = True
    thread.join(10)
    sock.close()


def request(url, body=None, raw=None, headers=None):
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json",
                                                          **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=TIMEOUT) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"{}")


@pytest.fixture(scope="module")
def frame_body(tabletop_dir):
    rgb = cv2.imread(str(tabletop_dir / "color.png"))
    depth = cv2.imread(str(tabletop_dir / "depth.png"), cv2.IMREAD_UNCHANGED)
    cam = json.loads((tabletop_dir / "camera.json").read_text())
    # half resolution keeps the test light: halve the intrinsics too (pixel centres)
    rgb = cv2.resize(rgb, (640, 360), interpolation=cv2.INTER_AREA)
    depth = cv2.resize(depth, (640, 360), interpolation=cv2.INTER_NEAREST)
    intr = {"fx": cam["fx"] / 2, "fy": cam["fy"] / 2, "cx": (cam["cx"] + 0.5) / 2 - 0.5,
            "cy": (cam["cy"] + 0.5) / 2 - 0.5, "width": 640, "height": 360}
    png = lambda a: base64.b64encode(cv2.imencode(".png", a)[1].tobytes()).decode()  # noqa: E731
    return {"rgb": {"format": "png", "data": png(rgb)},
            "depth": {"format": "png", "data": png(depth), "scale": 0.001},
            "intrinsics": intr}, rgb, depth


def test_health_and_info(server):
    assert request(server + "/health") == (200, {"status": "ok"})
    status, info = request(server + "/info")
    assert status == 200 and info["preprocessing"]["input_size"] == 224


def test_grasps_for_a_real_frame(server, frame_body):
    body, _, depth = frame_body
    status, out = request(server + "/grasps", body)
    assert status == 200, out
    assert out["image_size"] == [640, 360] and not out["calibrated"]
    assert 1 <= len(out["grasps"]) <= 3
    lo, hi = np.nanmin(np.where(depth > 0, depth, np.nan)) / 1000, depth.max() / 1000
    for g in out["grasps"]:
        u, v = g["pixel"]
        assert 0 <= u < 640 and 0 <= v < 360
        assert lo - 1e-3 <= g["p_camera"][2] <= hi + 1e-3
        assert set(g) >= {"pixel", "p_camera", "yaw", "width_m", "score"}
    # the same frame as raw float metres (NaN holes) and top_k
    d = np.where(depth > 0, depth / 1000.0, np.nan).astype(np.float32)
    raw = {**body, "depth": encode_array(d), "top_k": 1}
    status, out2 = request(server + "/grasps", raw)
    assert status == 200 and len(out2["grasps"]) == 1
    assert out2["grasps"][0]["pixel"] == out["grasps"][0]["pixel"]


def test_concurrent_requests(server, frame_body):
    body = frame_body[0]
    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(lambda _: request(server + "/grasps", body), range(6)))
    assert [s for s, _ in results] == [200] * 6
    first = results[0][1]["grasps"]
    assert all(r[1]["grasps"] == first for r in results)  # same frame, same answer


def test_malformed_requests_are_rejected(server, frame_body):
    body, rgb, depth = frame_body
    url = server + "/grasps"
    mm = encode_array(depth.astype(np.float32))  # float depth in millimetres
    cases = [
        ({k: v for k, v in body.items() if k != "intrinsics"}, 422, "intrinsics"),
        ({k: v for k, v in body.items() if k != "depth"}, 422, "depth is required"),
        ({**body, "depth": {**body["depth"], "scale": None}}, 422, "depth.scale"),
        ({**body, "depth": mm}, 422, "millimetres"),
        ({**body, "rgb": {"format": "png", "data": "not base64!"}}, 422, "base64"),
        ({**body, "rgb": {"format": "png", "data": base64.b64encode(b"xx").decode()}}, 422,
         "not a PNG"),
        ({**body, "rgb": encode_array(rgb[:100])}, 422, "align depth to colour"),
        ({**body, "rgb": encode_array(rgb[..., 0])}, 422, "H×W×3"),
        ({**body, "rgb": encode_array(rgb.astype(np.float32))}, 422, "dtype"),
        ({**body, "intrinsics": {**body["intrinsics"], "fx": "big"}}, 422, "intrinsics.fx"),
        ({**body, "intrinsics": {**body["intrinsics"], "width": 1280}}, 422, "width"),
        ({**body, "top_k": 0}, 422, "top_k"),
        ({**body, "colour": 1}, 422, "unknown field"),
        ({**body, "depth": {"format": "raw", "data": body["depth"]["data"],
                            "dtype": "float32", "shape": [360, 640]}}, 422, "bytes do not"),
    ]
    for case, code, message in cases:
        status, out = request(url, case)
        assert status == code, (message, out)
        assert message in json.dumps(out, ensure_ascii=False), (message, out)
    status, out = request(url, raw=b"{not json")
    assert status == 400 and "not valid JSON" in out["detail"]
    status, out = request(url, raw=b"[1, 2]")
    assert status == 422
    big = {**body, "depth": encode_array(np.zeros((5000, 10), np.float32) + 0.5)}
    status, out = request(url, big)
    assert status == 413 and "larger than the service allows" in out["detail"]
    status, out = request(url, raw=b"{}", headers={"Content-Length": str(1 << 30)})
    assert status == 413
