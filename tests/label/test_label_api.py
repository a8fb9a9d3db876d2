"""The labelling API over real HTTP against a real uvicorn server on 127.0.0.1: frames,
images, suggestions of the packaged model, saving; every malformed request is answered 4xx
and writes nothing (the folder's bytes and mtimes are compared)."""

from __future__ import annotations

import http.client
import json
import urllib.error
import urllib.request
from urllib.parse import urlsplit

import cv2
import numpy as np
import pytest

G = {"x": 200.0, "y": 150.0, "angle": 0.5, "opening": 40.0, "jaw": 20.0}


def call(url, method="GET", body=None, raw=None, headers=None):
    """(status, decoded JSON or raw bytes) of one request; every request is bounded."""
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    req = urllib.request.Request(url, data=data, method=method, headers={
        "Content-Type": "application/json", **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            out, status, kind = r.read(), r.status, r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as e:
        out, status, kind = e.read(), e.code, e.headers.get("Content-Type", "")
    return status, (json.loads(out or b"{}") if "json" in kind else out)


def test_frames_images_and_saving(frames_dir, serve, frame_size):
    base, _ = serve(frames_dir)
    status, out = call(base + "/api/frames")
    assert status == 200 and out["total"] == 3 and out["labelled"] == 0
    assert [f["name"] for f in out["frames"]] == ["frame_000000", "frame_000001",
                                                  "frame_000002"]
    assert not out["suggestions"]
    status, info = call(base + "/api/frames/1")
    assert status == 200 and (info["width"], info["height"]) == frame_size
    assert info["grasps"] == [] and not info["labelled"]
    for kind, channels in (("rgb", 3), ("depth", 4)):
        status, png = call(base + f"/api/frames/1/{kind}.png")
        img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
        assert status == 200 and img.shape == (frame_size[1], frame_size[0], channels)
    assert (call(base + "/api/frames/1/depth.png")[1][:4]) == b"\x89PNG"
    depth = cv2.imdecode(np.frombuffer(call(base + "/api/frames/1/depth.png")[1], np.uint8),
                         cv2.IMREAD_UNCHANGED)
    assert (depth[..., 3] == 0).any() and (depth[..., 3] == 255).any()  # holes transparent
    assert call(base + "/api/frames/1/suggestions") == (200, {"enabled": False,
                                                            "suggestions": []})
    status, page = call(base + "/")
    assert status == 200 and b"window.labeler" in page
    assert b"http://" not in page and b"https://" not in page  # nothing from outside

    put = {"grasps": [{**G, "origin": "drawn"}], "rejected": []}
    status, info = call(base + "/api/frames/1/grasps", "PUT", put)
    assert status == 200 and info["labelled"] and info["progress"] == {"labelled": 1,
                                                                       "total": 3}
    assert info["grasps"] == [pytest.approx({**G, "origin": "drawn"}, abs=1e-3)]  # 0.01°
    assert info["user"] == "tester"
    line = (frames_dir / "frame_000001_grasps.txt").read_bytes()
    assert line == b"200.00;150.00;-28.65;40.00;20.00\r\n"  # Jacquard: degrees clockwise
    assert call(base + "/api/frames")[1]["frames"][1] == {"index": 1, "name": "frame_000001",
                                                          "labelled": True, "n_grasps": 1}
    status, info = call(base + "/api/frames/1/grasps", "DELETE")
    assert status == 200 and not info["labelled"]
    assert not (frames_dir / "frame_000001_grasps.txt").exists()


def test_suggestions_of_the_packaged_model(frames_dir, serve, predictor, frame_size):
    base, app = serve(frames_dir, predictor, suggestions_from="ggcnn2-dr")
    status, out = call(base + "/api/frames/0/suggestions")
    assert status == 200 and out["enabled"] and "error" not in out
    s = out["suggestions"]
    assert 1 <= len(s) <= 5 and [g["rank"] for g in s] == list(range(len(s)))
    for g in s:
        assert 0 <= g["x"] < frame_size[0] and 0 <= g["y"] < frame_size[1] and g["opening"] > 0
    assert call(base + "/api/frames/0/suggestions")[1] == out  # cached: the same answer
    g = s[0]
    put = {"grasps": [{**{k: g[k] for k in G}, "origin": "suggestion",
                       "from": {k: g[k] for k in G}}], "rejected": [{k: s[1][k] for k in G}]}
    assert call(base + "/api/frames/0/grasps", "PUT", put)[0] == 200
    side = json.loads((frames_dir / "frame_000000_labels.json").read_text())
    assert side["suggestions_from"] == "ggcnn2-dr" and side["grasps"][0]["origin"] == "suggestion"
    assert side["rejected"] == [{k: s[1][k] for k in G}]


def chunked_put(url: str, chunks) -> int:
    u = urlsplit(url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=60)
    try:
        conn.request("PUT", u.path, body=iter(chunks), encode_chunked=True,
                     headers={"Content-Type": "application/json"})
        return conn.getresponse().status
    except (BrokenPipeError, ConnectionResetError):
        return 413  # the server answered and closed before the whole body was sent
    finally:
        conn.close()


BIG = {"grasps": [{**G, "origin": "drawn"}] * 400, "rejected": [G] * 400}


@pytest.mark.parametrize("path, method, body, status", [
    ("/api/frames/3/grasps", "PUT", {"grasps": []}, 404),
    ("/api/frames/-1/grasps", "PUT", {"grasps": []}, 404),
    ("/api/frames/1/grasps/../../3/grasps", "PUT", {"grasps": []}, 404),
    ("/api/frames/..%2F..%2Fetc/grasps", "PUT", {"grasps": []}, 404),
    ("/api/frames/frame_000001/grasps", "PUT", {"grasps": []}, 422),
    ("/api/frames/3", "GET", None, 404),
    ("/api/frames/7/rgb.png", "GET", None, 404),
    ("/api/frames/7/suggestions", "GET", None, 404),
    ("/api/frames/5/grasps", "DELETE", None, 404),
    ("/api/frames/0/grasps", "PUT", b"{not json", 400),
    ("/api/frames/0/grasps", "PUT", b'{"grasps": [{"x": NaN, "y": 1, "angle": 0, '
     b'"opening": 5, "jaw": 5, "origin": "drawn"}]}', 400),
    ("/api/frames/0/grasps", "PUT", b'{"grasps": [], "rejected": [{"x": -Infinity}]}', 400),
    ("/api/frames/0/grasps", "PUT", b"", 400),
    ("/api/frames/0/grasps", "PUT", {"grasps": "all"}, 422),
    ("/api/frames/0/grasps", "PUT", {"rejected": []}, 422),
    ("/api/frames/0/grasps", "PUT", {"grasps": [{**G}]}, 422),
    ("/api/frames/0/grasps", "PUT", {"grasps": [{**G, "x": "1", "origin": "drawn"}]}, 422),
    ("/api/frames/0/grasps", "PUT", {"grasps": [{**G, "opening": 0, "origin": "drawn"}]},
     422),
    ("/api/frames/0/grasps", "PUT", {"grasps": [{**G, "jaw": 1e6, "origin": "drawn"}]}, 422),
    ("/api/frames/0/grasps", "PUT", {"grasps": [{**G, "x": 5000, "origin": "drawn"}]}, 422),
    ("/api/frames/0/grasps", "PUT", {"grasps": [{**G, "origin": "drawn"}] * 501}, 422),
    ("/api/frames/0/grasps", "PUT", {"grasps": [{**G, "origin": "drawn"}], "name":
                                     "../../x"}, 422),
    ("/api/frames/0/grasps", "PUT", {**BIG, "pad": "x" * (1 << 20)}, 413),
])
def test_malformed_requests_write_nothing(frames_dir, serve, snapshot, path, method, body,
                                         status):
    base, _ = serve(frames_dir)
    # a labelled frame 0: its files must keep their bytes and mtimes
    assert call(base + "/api/frames/0/grasps", "PUT",
                {"grasps": [{**G, "origin": "drawn"}], "rejected": [G]})[0] == 200
    before = snapshot(frames_dir)
    raw = body if isinstance(body, bytes) else None
    got, out = call(base + path, method, None if raw is not None else body, raw=raw)
    assert got == status, out
    assert isinstance(out, dict) and out.get("detail")
    assert snapshot(frames_dir) == before
    assert not list(frames_dir.parent.rglob(".*.tmp"))  # no temp file left either


def test_large_or_chunked_bodies_are_cut_off_at_1_mib(frames_dir, serve, snapshot):
    base, _ = serve(frames_dir)
    before = snapshot(frames_dir)
    url = base + "/api/frames/2/grasps"
    # a chunked body without a Content-Length, cut off once it passes the limit
    assert chunked_put(url, [b'{"grasps": [], "pad": "', *[b"x" * 65536] * 20, b'"}']) == 413
    assert snapshot(frames_dir) == before
    assert chunked_put(url, [b'{"grasps": ', b"[]}"]) == 200  # a small chunked body is fine
    assert (frames_dir / "frame_000002_grasps.txt").read_bytes() == b""


def test_an_unreadable_frame_file_is_reported_not_fatal(frames_dir, serve, predictor):
    (frames_dir / "frame_000002_depth.png").write_bytes(b"not a png")
    base, _ = serve(frames_dir, predictor)
    status, out = call(base + "/api/frames/2/depth.png")
    assert status == 500 and "frame_000002_depth.png" in out["detail"]
    status, out = call(base + "/api/frames/2/suggestions")  # the page says why there are none
    assert status == 200 and out["suggestions"] == [] and "frame_000002_depth.png" in out["error"]
    assert call(base + "/api/frames/1/suggestions")[1]["suggestions"]  # the others still work
