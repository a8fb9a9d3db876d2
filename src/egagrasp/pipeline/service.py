"""HTTP grasp service: an RGB-D frame (+ intrinsics) in, ranked grasps as JSON out.

>>> app = create_app(Predictor(models.load("best.pt")))
>>> uvicorn.run(app, host="127.0.0.1", port=8000)      # what ``egagrasp serve`` does

Endpoints:

* ``GET /health`` → ``{"status": "ok"}``.
* ``GET /info`` → the model, its preprocessing and the service limits.
* ``POST /grasps`` — JSON body::

      {"rgb":   {"format": "png" | "jpeg" | "npy" | "raw", "data": "<base64>",
                 "shape": [H, W, 3], "dtype": "uint8"},            # shape/dtype: raw only
       "depth": {"format": "png" | "tiff" | "npy" | "raw", "data": "<base64>",
                 "shape": [H, W], "dtype": "uint16" | "float32",   # raw only
                 "scale": 0.001},          # metres per unit: required for integer depth
       "intrinsics": {"fx": …, "fy": …, "cx": …, "cy": …},       # pixels (width/height
                                                                    # optional, checked)
       "top_k": 5}

  → ``{"grasps": [{"rank", "score", "pixel": [u, v], "p_camera": [x, y, z], "yaw",
  "width_m", "angle", "opening_px", "jaw_px", "depth_m", …, "p_base" (calibrated)}], …}``.
  Float depth is metres (NaN or 0 = no reading); integer depth is in units of ``scale``.

Input is validated before anything is allocated from it (``.npy`` headers and raw
``shape`` fields against the body length and the pixel limits, PNG/JPEG/TIFF sizes from
their headers), then encodings, dtypes, depth units and values, the minimum frame size and
the intrinsics (principal point inside the image, focal lengths 0.2–5× the longer image side):
the checks every entry point shares (:mod:`egagrasp.data.checks`), in the same words.  A
valid frame with nothing standing on the support is answered 200 with no grasp and
``support.message`` "no object above the support: …" (the planner's check).
A bad request is answered 4xx with a message in ``detail``, never 500: 400 for a body that
is not JSON (``NaN``/``Infinity`` included), 411 without ``Content-Length``, 413 for a body
or an image over the limits, 422 for valid JSON with invalid content, 503 (with
``Retry-After``) when the service is full.

Memory is bounded: at most ``ServiceLimits.max_pending`` requests are read, decoded and
planned at a time (each decoded in the thread pool); up to ``max_queued`` more wait for a
slot *before their body is read*, and any further request is drained and answered 503.
The network runs one frame at a time (a lock), which on a CPU is also the fastest.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import io
import json
import math
import struct
import threading
from typing import Any, Literal

import cv2
import numpy as np

from egagrasp.camera import CameraIntrinsics
from egagrasp.data import checks
from egagrasp.errors import require
from egagrasp.hardware.protocols import make_frame
from egagrasp.hardware.robot import loads_finite_json

from .planner import GraspPlanner

__all__ = ["RequestError", "ServiceLimits", "create_app", "decode_depth", "decode_rgb",
           "encode_array"]


class RequestError(ValueError):
    """A bad request; ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: int = 422) -> None:
        super().__init__(message)
        self.status = status


class ServiceLimits:
    """Request limits.

    Args:
        max_body_bytes: largest request body (413 above).
        max_side, max_pixels: largest image side and pixel count (413 above).
        min_side: smallest image side (422 below): a network needs a real frame.
        max_top_k: largest ``top_k``.
        max_pending: requests read, decoded and planned at once (memory ≈ this many
            requests); ≥ 1.
        max_queued: requests waiting for a slot (their body not read yet); beyond, 503.
        focal_range: allowed fx, fy as multiples of the longer image side (0.2–5: a
            horizontal field of view from about 136° down to 11°).
    """

    def __init__(self, max_body_bytes: int = 64 << 20, max_side: int = 4096,
                 max_pixels: int = 4096 * 3072, max_top_k: int = 50, min_side: int = 32,
                 max_pending: int = 4, max_queued: int = 32,
                 focal_range: tuple[float, float] = (0.2, 5.0)) -> None:
        self.max_body_bytes, self.max_side = int(max_body_bytes), int(max_side)
        self.max_pixels, self.max_top_k = int(max_pixels), int(max_top_k)
        self.min_side = int(min_side)
        self.max_pending, self.max_queued = int(max_pending), int(max_queued)
        self.focal_range = (float(focal_range[0]), float(focal_range[1]))
        if self.max_pending < 1 or self.max_queued < 0:
            raise ValueError(f"need max_pending ≥ 1 and max_queued ≥ 0, got "
                             f"{self.max_pending}, {self.max_queued}")
        if not 1 <= self.min_side <= self.max_side:
            raise ValueError(f"need 1 ≤ min_side ≤ max_side, got {self.min_side}, "
                             f"{self.max_side}")

    def to_dict(self) -> dict[str, Any]:
        return {"max_body_bytes": self.max_body_bytes, "max_side": self.max_side,
                "max_pixels": self.max_pixels, "min_side": self.min_side,
                "max_top_k": self.max_top_k, "max_pending": self.max_pending,
                "max_queued": self.max_queued, "focal_range": list(self.focal_range)}

    def check_size(self, name: str, w: int, h: int) -> None:
        if w < 1 or h < 1:
            raise RequestError(f"{name} is empty ({w}×{h})")
        if max(w, h) > self.max_side or w * h > self.max_pixels:
            raise RequestError(f"{name} is {w}×{h}: larger than the service allows "
                               f"(side ≤ {self.max_side}, ≤ {self.max_pixels} pixels)", 413)
        if min(w, h) < self.min_side:
            raise RequestError(f"{name} is {w}×{h}: smaller than the service allows (both "
                               f"sides ≥ {self.min_side} pixels)")


# ------------------------------------------------------------------------------ decoding


def encode_array(a: np.ndarray) -> dict[str, Any]:
    """A NumPy array as a ``raw`` image field (what a Python client sends)."""
    a = np.ascontiguousarray(a)
    return {"format": "raw", "data": base64.b64encode(a.tobytes()).decode("ascii"),
            "shape": list(a.shape), "dtype": str(a.dtype)}


def _b64(field: dict[str, Any], name: str) -> bytes:
    data = field.get("data")
    if not isinstance(data, str) or not data:
        raise RequestError(f"{name}.data must be a non-empty base64 string")
    try:
        return base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise RequestError(f"{name}.data is not valid base64") from None


def _png_size(buf: bytes) -> tuple[int, int] | None:
    if buf[:8] == b"\x89PNG\r\n\x1a\n" and len(buf) >= 24 and buf[12:16] == b"IHDR":
        return struct.unpack(">II", buf[16:24])
    return None


def _jpeg_size(buf: bytes) -> tuple[int, int] | None:
    if buf[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 < len(buf):
        if buf[i] != 0xFF:
            return None
        marker, length = buf[i + 1], struct.unpack(">H", buf[i + 2:i + 4])[0]
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE,
                      0xCF):
            h, w = struct.unpack(">HH", buf[i + 5:i + 9])
            return w, h
        i += 2 + length
    return None


def _check_shape(shape: Any, name: str, limits: ServiceLimits) -> tuple[int, ...]:
    """A declared array shape (H, W) or (H, W, C), checked before anything is allocated:
    integers (not booleans), positive, C ≤ 4, H×W within the limits."""
    if not (isinstance(shape, (list, tuple)) and len(shape) in (2, 3)
            and all(isinstance(s, int) and not isinstance(s, bool) for s in shape)):
        raise RequestError(f"{name}.shape must be [H, W] or [H, W, C] with integer sizes, "
                           f"got {shape!r}")
    if any(s < 1 for s in shape):
        raise RequestError(f"{name}.shape must be positive, got {list(shape)}")
    if len(shape) == 3 and shape[2] > 4:
        raise RequestError(f"{name}.shape has {shape[2]} channels (at most 4)")
    limits.check_size(name, shape[1], shape[0])
    return tuple(shape)


def _raw(field: dict[str, Any], buf: bytes, name: str, allowed: tuple[str, ...],
         limits: ServiceLimits) -> np.ndarray:
    dtype, shape = field.get("dtype"), field.get("shape")
    if not isinstance(dtype, str) or dtype not in allowed:
        raise RequestError(f"{name}.dtype must be one of {', '.join(allowed)} for raw data, "
                           f"got {dtype!r}")
    shape = _check_shape(shape, name, limits)
    n = math.prod(shape) * np.dtype(dtype).itemsize
    if len(buf) != n:
        raise RequestError(f"{name}: {len(buf)} bytes do not hold a {dtype} array of shape "
                           f"{list(shape)} ({n} bytes)")
    return np.frombuffer(buf, dtype=dtype).reshape(shape)


def _npy(buf: bytes, name: str, limits: ServiceLimits) -> np.ndarray:
    """A ``.npy`` body read from its header (never ``np.load``): the header's shape and
    dtype are checked against the limits and the body length before the array is made (a
    view of the request bytes, nothing is allocated)."""
    fmt = np.lib.format
    f = io.BytesIO(buf)
    try:
        version = fmt.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = fmt.read_array_header_2_0(f)
        else:
            raise ValueError(f"unsupported .npy version {version[0]}.{version[1]}")
    except (ValueError, OSError, EOFError, SyntaxError, TypeError) as exc:
        raise RequestError(f"{name}: not a .npy array ({exc})") from None
    if dtype.hasobject or dtype.kind not in "uif" or dtype.shape or dtype.names:
        raise RequestError(f"{name}: a .npy array of {dtype} is not an image (need uint8, "
                           "uint16 or float)")
    shape = _check_shape(shape, name, limits)
    offset = f.tell()
    n = math.prod(shape) * dtype.itemsize
    if len(buf) - offset != n:
        raise RequestError(f"{name}: the .npy header says {dtype} {list(shape)} ({n} bytes) "
                           f"but the data has {len(buf) - offset} bytes")
    return np.frombuffer(buf, dtype=dtype, count=math.prod(shape), offset=offset).reshape(
        shape, order="F" if fortran else "C")


def _imdecode(buf: bytes, flags: int) -> np.ndarray | None:
    try:
        return cv2.imdecode(np.frombuffer(buf, np.uint8), flags)
    except cv2.error:
        return None


def decode_rgb(field: Any, limits: ServiceLimits) -> np.ndarray:
    """The ``rgb`` field → H×W×3 uint8 RGB."""
    if not isinstance(field, dict):
        raise RequestError("rgb must be an object {format, data, …}")
    fmt = field.get("format", "png")
    buf = _b64(field, "rgb")
    if fmt in ("png", "jpeg", "jpg"):
        size = _png_size(buf) or _jpeg_size(buf)
        if size is None:
            raise RequestError(f"rgb.data is not a {fmt.upper()} image")
        limits.check_size("rgb", *size)
        img = _imdecode(buf, cv2.IMREAD_COLOR)
        if img is None or img.ndim != 3:
            raise RequestError(f"rgb.data cannot be decoded as {fmt.upper()}")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if fmt == "raw":
        a = _raw(field, buf, "rgb", ("uint8",), limits)
    elif fmt == "npy":
        a = _npy(buf, "rgb", limits)
    else:
        raise RequestError(f"rgb.format must be png, jpeg, npy or raw, got {fmt!r}")
    if a.ndim != 3 or a.shape[2] != 3:
        raise RequestError(f"rgb must be H×W×3, got shape {list(a.shape)}")
    if a.dtype != np.uint8:
        raise RequestError(f"rgb must be uint8 (0–255), got {a.dtype}")
    limits.check_size("rgb", a.shape[1], a.shape[0])
    return a


def decode_depth(field: Any, limits: ServiceLimits, scale: float | None = None) -> np.ndarray:
    """The ``depth`` field → H×W float32 metres (NaN = no reading)."""
    if not isinstance(field, dict):
        raise RequestError("depth must be an object {format, data, …}")
    fmt = field.get("format", "png")
    buf = _b64(field, "depth")
    scale = field.get("scale", scale)
    if fmt == "png":
        size = _png_size(buf)
        if size is None:
            raise RequestError("depth.data is not a PNG image")
        limits.check_size("depth", *size)
        a = _imdecode(buf, cv2.IMREAD_UNCHANGED)
        if a is None:
            raise RequestError("depth.data cannot be decoded as PNG")
    elif fmt == "tiff":
        import tifffile

        try:
            with tifffile.TiffFile(io.BytesIO(buf)) as tif:
                page = tif.pages[0]  # one page only: a multi-page file is no depth image
                shape = page.shape
                if len(shape) not in (2, 3) or (len(shape) == 3 and shape[2] > 4):
                    raise RequestError(f"depth TIFF has shape {list(shape)}: need H×W")
                limits.check_size("depth", shape[1], shape[0])
                a = page.asarray()
        except RequestError:
            raise
        except Exception as exc:
            raise RequestError(f"depth.data is not a readable TIFF ({exc})") from None
    elif fmt == "raw":
        a = _raw(field, buf, "depth", ("uint16", "float32", "float64"), limits)
    elif fmt == "npy":
        a = _npy(buf, "depth", limits)
    else:
        raise RequestError(f"depth.format must be png, tiff, npy or raw, got {fmt!r}")
    a = np.asarray(a)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim != 2:
        raise RequestError(f"depth must have one channel (H×W), got shape {list(a.shape)}")
    limits.check_size("depth", a.shape[1], a.shape[0])
    try:  # the checks every entry point shares (egagrasp.data.checks)
        d = checks.depth_to_metres(a, scale, "depth")
        return checks.check_depth(d, "depth", negative="refuse",
                                  fix="send metres, or integer depth with depth.scale")
    except checks.InputError as exc:
        raise RequestError(str(exc)) from None


def _intrinsics(d: Any, w: int, h: int, limits: ServiceLimits) -> CameraIntrinsics:
    """Intrinsics of a w×h image: finite numbers, principal point inside the image
    (−0.5 … size − 0.5, pixel centres), fx and fy within ``limits.focal_range`` × the longer
    side."""
    try:  # the checks every entry point shares (egagrasp.data.checks)
        return checks.check_intrinsics(d, w, h, focal_range=limits.focal_range)
    except (checks.InputError, ValueError) as exc:
        raise RequestError(str(exc)) from None


def parse_body(raw: bytes) -> dict[str, Any]:
    """The request body as a JSON object: 400 if it is not JSON (``NaN``/``Infinity``
    included: not JSON), 422 if it is JSON but not an object."""
    try:
        body = loads_finite_json(raw)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        msg = str(exc) if not isinstance(exc, json.JSONDecodeError) else exc.msg + \
            f" (line {exc.lineno}, column {exc.colno})"
        raise RequestError(f"the body is not valid JSON: {msg}", 400) from None
    if not isinstance(body, dict):
        raise RequestError(f"the body must be a JSON object, got {type(body).__name__}")
    return body


class _Slots:
    """``max_pending`` request slots and a waiting line of ``max_queued`` (event-loop side
    only: every call runs on the server's one event loop)."""

    def __init__(self, pending: int, queued: int) -> None:
        self.pending, self.queued = pending, queued
        self.busy = self.waiting = 0
        self._free: asyncio.Condition | None = None

    async def acquire(self) -> bool:
        """Take a slot (waiting in line if needed); False when the line is full too."""
        if self._free is None:
            self._free = asyncio.Condition()
        if self.busy >= self.pending:
            if self.waiting >= self.queued:
                return False
            self.waiting += 1
            try:
                async with self._free:
                    await self._free.wait_for(lambda: self.busy < self.pending)
                    self.busy += 1
            finally:
                self.waiting -= 1
            return True
        self.busy += 1
        return True

    async def release(self) -> None:
        self.busy -= 1
        async with self._free:
            self._free.notify(1)


# ----------------------------------------------------------------------------------- app


def create_app(predictor: Any, T_base_camera: np.ndarray | None = None, top_k: int = 5,
               limits: ServiceLimits | None = None, approach: Literal["auto", "vertical",
                                                                       "camera"] = "auto",
               info: dict[str, Any] | None = None, reuse_plane: bool = True) -> Any:
    """The FastAPI application (module doc).

    Args:
        predictor: a :class:`~egagrasp.engine.predict.Predictor`.
        T_base_camera: a fixed camera's pose in the robot base frame; adds ``p_base``.
        top_k: default number of grasps per request.
        limits: :class:`ServiceLimits`.
        approach: the planner's approach (see :class:`~egagrasp.pipeline.planner.GraspPlanner`).
        info: extra entries for ``GET /info`` (e.g. the weights file).
        reuse_plane: keep the support plane fitted to one request's frame for the next
            requests from the same camera (the same intrinsics and image size), refitting
            only where a frame fails the cheap check of :class:`egagrasp.topdown.PlaneCache`
            (the response's ``table.plane`` says ``kept`` or ``fitted``); False = fit every
            frame (clients whose camera or table moves between requests).
    """
    fastapi = require("fastapi", "serve")
    from fastapi.responses import JSONResponse

    limits = limits or ServiceLimits()
    lock = threading.Lock()
    default_k = int(top_k)
    prep = getattr(predictor, "preprocessing", None)
    app = fastapi.FastAPI(title="egagrasp grasp service", version="1",
                          description="Ranked parallel-jaw grasps from one RGB-D frame.")

    @app.middleware("http")
    async def body_limit(request: Any, call_next: Any) -> Any:
        if request.method == "POST":
            length = request.headers.get("content-length")
            if length is None:
                return JSONResponse({"detail": "send a Content-Length header"}, 411)
            if not length.isdigit() or int(length) > limits.max_body_bytes:
                return JSONResponse({"detail": f"request body of {length} bytes exceeds the "
                                     f"limit of {limits.max_body_bytes} bytes"}, 413)
        return await call_next(request)

    @app.exception_handler(RequestError)
    async def bad_request(request: Any, exc: RequestError) -> Any:
        return JSONResponse({"detail": str(exc)}, exc.status)

    @app.get("/health")
    def health() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/info")
    def get_info() -> dict[str, Any]:
        return {"model": type(getattr(predictor, "model", predictor)).__name__,
                "preprocessing": prep.to_dict() if prep is not None else None,
                "calibrated": T_base_camera is not None, "top_k": default_k,
                "limits": limits.to_dict(), **(info or {})}

    slots = _Slots(limits.max_pending, limits.max_queued)
    # one kept plane for all requests (planning is serialised by ``lock``); a request from
    # another camera refits it (the cache's key)
    table: Any = False
    if reuse_plane:
        from egagrasp.topdown import PlaneCache

        table = PlaneCache()

    def answer(raw: list[bytes]) -> dict[str, Any]:
        body = parse_body(raw.pop())  # the bytes are dropped once parsed
        unknown = sorted(set(body) - {"rgb", "depth", "intrinsics", "top_k"})
        if unknown:
            raise RequestError(f"unknown field(s) {unknown}; expected rgb, depth, intrinsics, "
                               "top_k")
        k = body.get("top_k", default_k)
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= limits.max_top_k:
            raise RequestError(f"top_k must be an integer in [1, {limits.max_top_k}], got {k!r}")
        if (prep is None or "rgb" in prep.channels) and "rgb" not in body:
            raise RequestError("rgb is required by this model")
        if "depth" not in body:  # 3-D grasps need depth whatever the network's input
            raise RequestError("depth is required (grasps are deprojected with it)")
        if "intrinsics" not in body:
            raise RequestError("intrinsics {fx, fy, cx, cy} are required")
        rgb = decode_rgb(body.pop("rgb"), limits) if "rgb" in body else None
        intr_in = body["intrinsics"] if isinstance(body["intrinsics"], dict) else {}
        depth = decode_depth(body.pop("depth"), limits, intr_in.get("depth_scale"))
        if rgb is not None and rgb.shape[:2] != depth.shape:
            raise RequestError(f"rgb is {rgb.shape[1]}×{rgb.shape[0]} but depth is "
                               f"{depth.shape[1]}×{depth.shape[0]}: align depth to colour")
        h, w = depth.shape
        intrinsics = _intrinsics(body["intrinsics"], w, h, limits)
        try:
            frame = make_frame(rgb, depth, intrinsics)
        except ValueError as exc:
            raise RequestError(str(exc)) from None
        del rgb, depth
        planner = GraspPlanner(predictor, intrinsics, T_base_camera, top_k=k, approach=approach,
                               reuse_plane=table)
        with lock:
            try:
                plan = planner.plan(frame)
            except ValueError as exc:
                raise RequestError(str(exc)) from None
        out = plan.to_dict()
        out["image_size"] = [w, h]
        return out

    async def grasps(request: Any) -> Any:
        from starlette.concurrency import run_in_threadpool
        from starlette.requests import ClientDisconnect

        if not await slots.acquire():
            try:  # read and drop the body (constant memory) so the client sees the answer
                async for _ in request.stream():
                    pass
            except ClientDisconnect:
                pass
            return JSONResponse(
                {"detail": f"the service is full ({limits.max_pending} requests in progress, "
                           f"{limits.max_queued} waiting): retry later"}, 503,
                headers={"Retry-After": "1"})
        try:
            try:
                chunks = [c async for c in request.stream()]
            except ClientDisconnect:
                return JSONResponse({"detail": "the client disconnected"}, 400)
            raw = [b"".join(chunks)]
            del chunks
            return await run_in_threadpool(answer, raw)
        finally:
            await slots.release()

    # the body is read here (not by FastAPI), so a slot is taken before it is in memory
    grasps.__annotations__["request"] = fastapi.Request
    app.add_api_route("/grasps", grasps, methods=["POST"], response_model=None, openapi_extra={
        "requestBody": {"required": True,
                        "content": {"application/json": {"schema": {"type": "object"}}}}})

    return app
