"""Fault injection, HTTP service: malformed, oversized and absurd requests, built on the fly
and sent to a real uvicorn server on 127.0.0.1.  Every one must be answered 4xx with a
reason in ``detail`` — never 500, never 200 — and a valid request still gets 200 (the
control).  A full service answers 503 with ``Retry-After``, and a waiting request's body is
not read before it gets a slot."""

from __future__ import annotations

import base64
import io
import json
import socket
import struct
import time
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

pytest.importorskip("fastapi")
uvicorn = pytest.importorskip("uvicorn")

from egagrasp.pipeline.service import ServiceLimits, create_app, encode_array  # noqa: E402

pytestmark = pytest.mark.fault

from server_helpers import start_server  # noqa: E402

TIMEOUT = 30.0
H, W = 96, 128
INTR = {"fx": 100.0, "fy": 100.0, "cx": 63.5, "cy": 47.5}


@pytest.fixture(scope="module")
def server(height_predictor):
    srv, thread, sock = start_server(create_app(height_predictor, top_k=3))
    yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    srv.should_exit = True
    thread.join(10)
    sock.close()


def post(url, data: bytes, headers=None):
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json",
                                                          **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=TIMEOUT) as r:
            return r.status, json.loads(r.read()), r.headers
    except urllib.error.HTTPError as e:
        raw = e.read()
        try:
            out = json.loads(raw or b"{}")
        except ValueError:
            out = {"raw": raw.decode("latin1")}
        return e.code, out, e.headers


# ------------------------------------------------------------------- corrupt inputs


def frame():
    """A depth frame of a table 0.8 m away with a box on it, and its colour image."""
    depth = np.full((H, W), 0.8, np.float32)
    depth[30:60, 40:70] = 0.72
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[30:60, 40:70] = (200, 60, 40)
    return rgb, depth


def b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def png(a) -> str:
    return b64(cv2.imencode(".png", a)[1].tobytes())


def npy_bytes(a) -> str:
    buf = io.BytesIO()
    np.save(buf, a)
    return b64(buf.getvalue())


def npy_header(header: str, body: bytes = b"", version: int = 1) -> str:
    """A .npy file with a hand-written header dict (its claims need not be true)."""
    h = header.encode("latin1")
    pre = 10 if version == 1 else 12
    h += b" " * ((-(pre + len(h) + 1)) % 64) + b"\n"
    size = struct.pack("<H", len(h)) if version == 1 else struct.pack("<I", len(h))
    return b64(b"\x93NUMPY" + bytes([version, 0]) + size + h + body)


def hdr(descr: str, shape: str, fortran: str = "False") -> str:
    return f"{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {shape}, }}"


def png_claiming(w: int, h: int) -> str:
    """The first bytes of a PNG whose IHDR claims w×h (no image data)."""
    ihdr = struct.pack(">II", w, h) + b"\x08\x02\x00\x00\x00"
    return b64(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr + b"\0" * 4)


def good_body() -> dict:
    rgb, depth = frame()
    return {"rgb": {"format": "png", "data": png(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))},
            "depth": encode_array(depth), "intrinsics": dict(INTR)}


def with_(path: str, value) -> dict:
    body = good_body()
    *parents, last = path.split(".")
    d = body
    for k in parents:
        d = d[k]
    d[last] = value
    return body


def raw_depth(shape, data: bytes = b"\0" * 16, dtype="float32") -> dict:
    return with_("depth", {"format": "raw", "data": b64(data), "shape": shape,
                           "dtype": dtype})


def text_json(body: dict, token: str, literal: str) -> bytes:
    return json.dumps(body).replace(f'"{token}"', literal).encode()


def small(h: int, w: int, intr=None) -> dict:
    body = {"depth": encode_array(np.full((h, w), 0.8, np.float32)),
            "rgb": encode_array(np.zeros((h, w, 3), np.uint8)),
            "intrinsics": intr or {"fx": max(h, w) * 0.8, "fy": max(h, w) * 0.8,
                                   "cx": (w - 1) / 2, "cy": (h - 1) / 2}}
    return body


# (case id, body (dict → JSON, bytes as is), expected status, text in detail)
CASES = [
    # .npy headers that lie: checked against the body length before any allocation
    ("npy claims 10^12 elements", with_("depth", {"format": "npy", "data": npy_header(
        hdr("<f8", "(1000000000000,)"))}), 422, "shape must be [H, W]"),
    ("npy claims 10^6 x 10^6", with_("depth", {"format": "npy", "data": npy_header(
        hdr("<f4", "(1000000, 1000000)"))}), 413, "larger than the service allows"),
    ("npy claims 4096 x 3072 in 0 bytes", with_("depth", {"format": "npy", "data": npy_header(
        hdr("<f4", "(3072, 4096)"))}), 422, "the .npy header says"),
    ("npy short body", with_("depth", {"format": "npy", "data": npy_header(
        hdr("<f4", f"({H}, {W})"), b"\0" * 100)}), 422, "the .npy header says"),
    ("npy long body", with_("depth", {"format": "npy", "data": npy_header(
        hdr("<f4", f"({H}, {W})"), b"\0" * (4 * H * W + 8))}), 422, "the .npy header says"),
    ("npy bool shape", with_("depth", {"format": "npy", "data": npy_header(
        hdr("<f4", "(True, True)"), b"\0" * 4)}), 422, "integer sizes"),
    ("npy zero side", with_("depth", {"format": "npy", "data": npy_header(
        hdr("<f4", f"(0, {W})"))}), 422, "positive"),
    ("npy negative side", with_("depth", {"format": "npy", "data": npy_header(
        hdr("<f4", f"(-{H}, {W})"))}), 422, "positive"),
    ("npy object dtype", with_("depth", {"format": "npy", "data": npy_header(
        hdr("|O", f"({H}, {W})"), b"\0" * 8 * H * W)}), 422, "not an image"),
    ("npy structured dtype", with_("depth", {"format": "npy", "data": npy_header(
        f"{{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': ({H}, {W}), }}",
        b"\0" * 4 * H * W)}), 422, "not an image"),
    ("npy complex dtype", with_("depth", {"format": "npy", "data": npy_header(
        hdr("<c8", f"({H}, {W})"), b"\0" * 8 * H * W)}), 422, "not an image"),
    ("npy code in the header", with_("depth", {"format": "npy", "data": npy_header(
        "__import__('os').system('true')")}), 422, "not a .npy array"),
    ("npy header not a dict", with_("depth", {"format": "npy", "data": npy_header(
        "[1, 2, 3]")}), 422, "not a .npy array"),
    ("npy version 3", with_("depth", {"format": "npy", "data": npy_header(
        hdr("<f4", f"({H}, {W})"), b"\0" * 4 * H * W, version=3)}), 422, "not a .npy array"),
    ("npy truncated magic", with_("depth", {"format": "npy", "data": b64(b"\x93NUM")}), 422,
     "not a .npy array"),
    ("npy 5 channels", with_("rgb", {"format": "npy", "data": npy_header(
        hdr("|u1", f"({H}, {W}, 5)"), b"\0" * 5 * H * W)}), 422, "channels"),
    # raw shape fields
    ("raw shape of bools", raw_depth([True, True, 3]), 422, "integer sizes"),
    ("raw shape of floats", raw_depth([96.0, 128.0]), 422, "integer sizes"),
    ("raw shape 10^12", raw_depth([10**12, 1]), 413, "larger than the service allows"),
    ("raw shape 1-D", raw_depth([10**12]), 422, "shape must be [H, W]"),
    ("raw shape 4-D", raw_depth([H, W, 1, 1]), 422, "shape must be [H, W]"),
    ("raw shape negative", raw_depth([-H, W]), 422, "positive"),
    ("raw shape string", raw_depth(f"{H}x{W}"), 422, "shape must be [H, W]"),
    ("raw shape null", raw_depth(None), 422, "shape must be [H, W]"),
    ("raw shape 100 channels", with_("rgb", {"format": "raw", "data": b64(b"\0" * 16),
                                             "shape": [H, W, 100], "dtype": "uint8"}), 422,
     "channels"),
    ("raw dtype object", raw_depth([H, W], dtype="object"), 422, "dtype"),
    ("raw dtype list", raw_depth([H, W], dtype=["float32"]), 422, "dtype"),
    ("raw bytes do not match", raw_depth([H, W]), 422, "bytes do not hold"),
    # frame size
    ("1x1 frame", small(1, 1), 422, "smaller than the service allows"),
    ("1x4096 frame", small(1, 4096), 422, "smaller than the service allows"),
    ("31x31 frame", small(31, 31), 422, "smaller than the service allows"),
    ("PNG claiming 100000^2", with_("rgb", {"format": "png", "data": png_claiming(
        100000, 100000)}), 413, "larger than the service allows"),
    ("PNG claiming 1x1", with_("rgb", {"format": "png", "data": png_claiming(1, 1)}), 422,
     "smaller than the service allows"),
    ("PNG truncated", with_("rgb", {"format": "png", "data": png_claiming(W, H)}), 422,
     "cannot be decoded"),
    ("JPEG truncated", with_("rgb", {"format": "jpeg", "data": b64(b"\xff\xd8\xff\xe0\0\x10")}),
     422, "not a JPEG"),
    ("TIFF truncated", with_("depth", {"format": "tiff", "data": b64(b"II*\0\x08\0\0\0")}), 422,
     "TIFF"),
    # intrinsics
    ("cx 1e12", with_("intrinsics.cx", 1e12), 422, "outside the image"),
    ("cx negative", with_("intrinsics.cx", -5.0), 422, "outside the image"),
    ("cy at the height", with_("intrinsics.cy", float(H)), 422, "outside the image"),
    ("fx 1e-3", with_("intrinsics.fx", 1e-3), 422, "implausible"),
    ("fx 1e6", with_("intrinsics.fx", 1e6), 422, "implausible"),
    ("fy 0", with_("intrinsics.fy", 0), 422, "implausible"),
    ("fx negative", with_("intrinsics.fx", -100.0), 422, "implausible"),
    ("fx true", with_("intrinsics.fx", True), 422, "intrinsics.fx"),
    ("fx string", with_("intrinsics.fx", "100"), 422, "intrinsics.fx"),
    ("fx null", with_("intrinsics.fx", None), 422, "intrinsics.fx"),
    ("width true", with_("intrinsics.width", True), 422, "intrinsics.width"),
    ("intrinsics a list", with_("intrinsics", [1, 2, 3, 4]), 422, "intrinsics"),
    # JSON itself: not JSON → 400
    ("garbage", b"{not json", 400, "not valid JSON"),
    ("empty body", b"", 400, "not valid JSON"),
    ("invalid UTF-8", b'{"top_k": "\xff\xfe"}', 400, "not valid JSON"),
    ("NaN literal", text_json(with_("intrinsics.fx", "T"), "T", "NaN"), 400, "NaN"),
    ("Infinity literal", text_json(with_("intrinsics.cx", "T"), "T", "Infinity"), 400,
     "Infinity"),
    ("-Infinity scale", text_json(with_("depth.scale", "T"), "T", "-Infinity"), 400,
     "Infinity"),
    ("1e999", text_json(with_("intrinsics.fy", "T"), "T", "1e999"), 400, "1e999"),
    ("nested 100000 deep", b"[" * 100000 + b"]" * 100000, 400, "not valid JSON"),
    # JSON, wrong content → 422
    ("a list", b"[1, 2]", 422, "JSON object"),
    ("a string", b'"grasp"', 422, "JSON object"),
    ("null", b"null", 422, "JSON object"),
    ("top_k true", with_("top_k", True), 422, "top_k"),
    ("top_k 1000", with_("top_k", 1000), 422, "top_k"),
    ("scale true", with_("depth", {"format": "png", "data": png(np.full((H, W), 800,
                                                                        np.uint16)),
                                   "scale": True}), 422, "depth.scale"),
    ("scale 1e9", with_("depth", {"format": "png", "data": png(np.full((H, W), 800,
                                                                       np.uint16)),
                                  "scale": 1e9}), 422, "depth.scale"),
    ("depth in millimetres", with_("depth", encode_array(np.full((H, W), 800.0,
                                                                 np.float32))), 422,
     "millimetres"),
    ("depth all NaN", with_("depth", encode_array(np.full((H, W), np.nan, np.float32))), 422,
     "no valid pixel"),
    ("rgb format unknown", with_("rgb.format", "bmp"), 422, "rgb.format"),
    ("rgb a string", with_("rgb", "AAAA"), 422, "rgb must be an object"),
    ("base64 broken", with_("rgb.data", "not base64!"), 422, "base64"),
    ("unknown field", with_("colour", 1), 422, "unknown field"),
]


def _data(body) -> bytes:
    return body if isinstance(body, bytes) else json.dumps(body).encode()


def test_the_control_is_answered(server):
    status, out, _ = post(server + "/grasps", _data(good_body()))
    assert status == 200, out
    assert out["image_size"] == [W, H] and out["grasps"]
    rgb, depth = frame()  # .npy depth (what np.save writes) is fine too
    status, out, _ = post(server + "/grasps", _data(with_("depth", {
        "format": "npy", "data": npy_bytes(depth)})))
    assert status == 200, out
    status, out, _ = post(server + "/grasps", _data(with_("depth", {
        "format": "npy", "data": npy_bytes(np.asfortranarray(depth))})))
    assert status == 200, out


@pytest.mark.parametrize("body, code, reason", [c[1:] for c in CASES],
                         ids=[c[0] for c in CASES])
def test_malformed_requests_are_4xx(server, body, code, reason):
    status, out, _ = post(server + "/grasps", _data(body))
    assert status == code, (status, out)
    assert reason in out.get("detail", ""), out


def _raw_http(port: int, head: bytes) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT) as s:
        s.sendall(head)
        return s.recv(65536)


def test_missing_or_huge_content_length(server):
    port = int(server.rsplit(":", 1)[1])
    chunked = _raw_http(port, b"POST /grasps HTTP/1.1\r\nHost: t\r\nContent-Type: "
                        b"application/json\r\nTransfer-Encoding: chunked\r\n\r\n2\r\n{}\r\n"
                        b"0\r\n\r\n")
    assert chunked.startswith(b"HTTP/1.1 411")
    huge = _raw_http(port, b"POST /grasps HTTP/1.1\r\nHost: t\r\nContent-Type: "
                     b"application/json\r\nContent-Length: 1099511627776\r\n\r\n{")
    assert huge.startswith(b"HTTP/1.1 413")


def test_a_full_service_answers_503_and_reads_no_waiting_body(height_predictor):
    limits = ServiceLimits(max_pending=1, max_queued=1)
    srv, thread, sock = start_server(create_app(height_predictor, limits=limits))
    port = sock.getsockname()[1]
    url = f"http://127.0.0.1:{port}/grasps"
    body = _data(good_body())
    head = (b"POST /grasps HTTP/1.1\r\nHost: t\r\nContent-Type: application/json\r\n"
            b"Content-Length: %d\r\n\r\n" % len(body))
    try:
        # two clients that send their headers and hold back the body: the first takes the
        # one slot, the second waits in the one-place line
        held = []
        for _ in range(2):
            s = socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT)
            s.sendall(head + body[:10])
            held.append(s)
            time.sleep(0.2)
        status, out, headers = post(url, body)
        for _ in range(50):  # until both held requests are in (a slot, the line)
            if status == 503:
                break
            time.sleep(0.1)
            status, out, headers = post(url, body)
        assert status == 503 and headers.get("Retry-After") == "1", (status, out)
        assert "full" in out["detail"]
        for s in held:  # complete the held requests: both are answered
            s.sendall(body[10:])
        answers = [s.recv(65536) for s in held]
        assert all(a.startswith(b"HTTP/1.1 200") for a in answers), answers
        for s in held:
            s.close()
        status, _, _ = post(url, body)  # free again
        assert status == 200
    finally:
        srv.should_exit = True
        thread.join(10)
        sock.close()
