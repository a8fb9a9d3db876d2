"""The labelling web app (FastAPI): the page and the JSON API over a :class:`LabelStore`.

>>> app = create_app("frames/", predictor=load_predictor("ggcnn2-dr"), user="alice")
>>> uvicorn.run(app, host="127.0.0.1", port=8765)          # what ``egagrasp label`` does

Endpoints (frames are known by index only; no name or path comes from the client):

* ``GET /`` → the page (``static/index.html``, no external resources).
* ``GET /api/frames`` → ``{"frames": [{"index", "name", "labelled", "n_grasps", "refused"?,
  "reason"?, "file"?}], "labelled", "total", "suggestions": bool, "user", "session"}``
  (``refused``: why a frame is not offered, :meth:`~egagrasp.label.store.LabelStore.screen`;
  ``session``: a token the page appends to image addresses: cached while this server runs,
  never across a restart on another folder).
* ``GET /api/frames/{i}`` → name, ``width``/``height``, saved ``grasps`` (with ``origin``),
  ``rejected`` suggestions, ``user``/``time`` of the last change, progress.
* ``GET /api/frames/{i}/rgb.png``, ``…/depth.png`` (colour-mapped, holes transparent).
* ``GET /api/frames/{i}/suggestions`` → ``{"enabled", "suggestions": [{"rank", "x", "y",
  "angle", "opening", "jaw"}], "error"?}`` (computed on first request, then cached).
* ``PUT /api/frames/{i}/grasps`` body ``{"grasps": [{"x", "y", "angle", "opening", "jaw",
  "origin", "from"?}], "rejected": [{…}]}`` → the frame as ``GET`` returns it.
* ``DELETE /api/frames/{i}/grasps`` → back to "not labelled" (undo of a first change).

Every 4xx leaves the files as they were: 404 unknown frame, 400 a body that is not JSON
(``NaN``/``Infinity`` included) or nests deeper than 64 levels, 413 a body over 1 MiB, 422
any other invalid content (see :func:`egagrasp.label.store.parse_put_body`; a grasp the
shared check :func:`egagrasp.data.checks.check_grasp` refuses included, with ``field``
``grasps[i]``), 403 a frame with a file that resolves to outside the folder (a link: never
served) and any request whose ``Host`` or ``Origin`` is not this server's (DNS rebinding: a
page of another site that resolves its name to 127.0.0.1).  A write that fails answers 507
(no space: full disk, quota, file-size limit) or 403 (read-only folder), naming the file; the
store refuses to start on a folder it cannot write.

A frame the shared frame check refuses (:meth:`egagrasp.label.store.LabelStore.check`:
camera file unreadable or implausible for the image, depth without a valid pixel or not in
plausible metres, colour and depth of different sizes) answers 422 on ``GET /api/frames/{i}``
(the page shows it in its error line), ``depth.png`` and ``PUT …/grasps`` (nothing written),
and its suggestions are ``[]`` with the refusal as ``error`` (the model does not run on it);
``rgb.png`` serves the colour file as it is; a file that cannot be decoded answers 500.  Error
answers are ``{"detail": message}`` plus, where known, ``file`` (relative to the folder),
``field`` (the key or request field) and ``reason`` (what a dataset counts the frame as).
"""

from __future__ import annotations

import asyncio
import getpass
import ipaddress
import json
import os
import secrets
import threading
import time
from collections.abc import Iterable
from importlib import resources
from typing import Any
from urllib.parse import urlsplit

from egagrasp.errors import EgaGraspError, require
from egagrasp.label.store import LIMITS, LabelStore, StoreError

__all__ = ["ServerThread", "create_app", "default_user", "predictor_suggest"]

#: what is read and dropped of a body that is too large before answering 413
DRAIN_BYTES, DRAIN_S = 16 << 20, 2.0


def default_user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):  # no passwd entry (containers)
        return os.environ.get("USER", "unknown")


def predictor_suggest(predictor: Any, top_k: int = 5):
    """``suggest(frame_files) -> grasps (K, 5)`` of a :class:`~egagrasp.engine.predict.
    Predictor` (camera-aware models get the frame's intrinsics)."""
    from egagrasp.engine.predict import camera_kwargs

    def suggest(ff: Any) -> Any:
        rgb, depth, intrinsics = ff.read()
        return predictor.predict(rgb, depth, top_k=top_k,
                                 **camera_kwargs(predictor, intrinsics)).grasps

    return suggest


def page_html() -> bytes:
    return resources.files("egagrasp.label").joinpath("static/index.html").read_bytes()


#: names every labelling server answers to (with the host it is bound to)
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")
WILDCARDS = ("0.0.0.0", "::", "")


def _name(host: str) -> str:
    """A host name as compared: lower case, no trailing dot, IPv6 without brackets."""
    return host.strip().lower().rstrip(".").removeprefix("[").removesuffix("]")


def split_host(value: str) -> tuple[str, int | None] | None:
    """``Host`` header → (name, port or None); None when it is not ``name[:port]``."""
    value = value.strip()
    if value.startswith("["):  # [IPv6]:port
        name, sep, rest = value[1:].partition("]")
        if not sep or (rest and not (rest.startswith(":") and rest[1:].isdigit())):
            return None
        return _name(name), int(rest[1:]) if rest else None
    name, sep, port = value.rpartition(":")
    if not sep:
        return (_name(value), None) if value else None
    if not port.isdigit() or ":" in name or not name:
        return None
    return _name(name), int(port)


def allowed_host_names(hosts: Iterable[str]) -> tuple[frozenset[str], bool]:
    """(names a request's Host may carry, whether any IP address may): the loopback names,
    the bound ``hosts`` and, when one is a wildcard (0.0.0.0, ::), every IP literal (a
    rebinding attack needs a domain name; the machine's addresses are not known here)."""
    hosts = [str(h) for h in hosts]
    names = frozenset({*LOOPBACK_NAMES, *(_name(h) for h in hosts if h not in WILDCARDS)})
    return names, any(h in WILDCARDS for h in hosts)


class HostCheck:
    """ASGI middleware: 403 (JSON, naming the header) for a request whose ``Host`` is not
    one of this server's names, or whose ``Origin`` (sent by browsers with every write and
    every cross-origin read) is not this server's own origin — what a page of another site
    sends when it makes the browser talk to 127.0.0.1 through DNS rebinding."""

    def __init__(self, app: Any, names: frozenset[str], any_ip: bool) -> None:
        self.app, self.names, self.any_ip = app, names, any_ip

    def allowed(self, name: str) -> bool:
        if name in self.names:
            return True
        if not self.any_ip:
            return False
        try:
            ipaddress.ip_address(name)
        except ValueError:
            return False
        return True

    def refusal(self, headers: dict[bytes, bytes]) -> str | None:
        host = headers.get(b"host", b"").decode("latin-1")
        where = split_host(host)
        if where is None or not self.allowed(where[0]):
            return (f"refused: Host {host!r} is not a name of this server (allowed: "
                    f"{', '.join(sorted(self.names))}"
                    + (", any IP address" if self.any_ip else "")
                    + "; egagrasp label --allow-host NAME adds one)")
        origin = headers.get(b"origin")
        if origin is None:
            return None
        text = origin.decode("latin-1")
        try:
            u = urlsplit(text)
            theirs = (u.scheme, _name(u.hostname or ""), u.port or 80)
        except ValueError:
            theirs = None
        if theirs != ("http", where[0], where[1] or 80):
            return (f"refused: Origin {text!r} is not this server's origin "
                    f"(http://{host}): requests of other sites' pages are not answered")
        return None

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            headers: dict[bytes, bytes] = {}
            for k, v in scope.get("headers", []):
                headers.setdefault(k.lower(), v)
            why = self.refusal(headers)
            if why:
                body = json.dumps({"detail": why}).encode()
                await send({"type": "http.response.start", "status": 403, "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode())]})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)


def create_app(folder: str | os.PathLike | LabelStore, predictor: Any = None,
               user: str | None = None, top_k: int = 5, suggestions_from: str | None = None,
               hosts: Iterable[str] = ("127.0.0.1",)) -> Any:
    """The FastAPI app of the labelling tool over the frame folder ``folder`` (module doc).

    Args:
        folder: a frame folder (:mod:`egagrasp.data.frames`); it must be writable.  Or a
            :class:`LabelStore` already made (``egagrasp label`` screens the frames with it
            before the model is loaded); ``predictor``, ``user`` and ``suggestions_from``
            then replace its own where given.
        predictor: a :class:`~egagrasp.engine.predict.Predictor` for the suggestions, or None.
        user: recorded in each sidecar (default: the login name).
        top_k: suggestions per frame.
        suggestions_from: what the sidecar names as the suggestions' source (weights).
        hosts: the host the server is bound to and other names it is reached by; requests
            whose ``Host`` is none of these nor 127.0.0.1/localhost/::1 are refused (403).
    """
    fastapi = require("fastapi", "serve")
    from fastapi.responses import JSONResponse, Response
    from starlette.concurrency import run_in_threadpool
    from starlette.requests import ClientDisconnect

    suggest = None if predictor is None else predictor_suggest(predictor, top_k)
    if isinstance(folder, LabelStore):
        store = folder
        if suggest is not None:
            store.suggest = suggest
        if user is not None:
            store.user = str(user)
        if suggestions_from is not None:
            store.suggestions_from = suggestions_from
    else:
        store = LabelStore(folder, user or default_user(), suggest, suggestions_from)
    app = fastapi.FastAPI(title="egagrasp label", version="1")
    app.state.store = store
    names, any_ip = allowed_host_names(hosts)
    app.state.allowed_hosts = names
    app.add_middleware(HostCheck, names=names, any_ip=any_ip)
    html = page_html()
    max_body = LIMITS["max_body_bytes"]

    @app.exception_handler(StoreError)
    async def store_error(request: Any, exc: StoreError) -> Any:
        # the message, and the file / field / reason at fault where the store knows them
        return JSONResponse(exc.to_dict(), exc.status)

    @app.exception_handler(EgaGraspError)
    async def file_error(request: Any, exc: EgaGraspError) -> Any:
        # a frame file that cannot be read: the page shows the message (it names the file)
        return JSONResponse({"detail": str(exc)}, 500)

    @app.exception_handler(OSError)
    async def os_error(request: Any, exc: OSError) -> Any:
        # reading a frame file failed below the readers (EIO, a file gone meanwhile)
        return JSONResponse({"detail": f"cannot read {exc.filename or 'a frame file'}: "
                             f"{exc.strerror or exc}"}, 500)

    @app.get("/")
    def page() -> Any:
        return Response(html, media_type="text/html; charset=utf-8",
                        headers={"Cache-Control": "no-cache"})

    @app.get("/api/frames")
    def frames() -> dict[str, Any]:
        return {"frames": store.summary(), **store.progress(),
                "suggestions": store.suggest is not None, "user": store.user,
                "folder": str(store.folder), "session": session}

    @app.get("/api/frames/{i}")
    def frame(i: int) -> dict[str, Any]:
        return store.info(i)

    # the page asks for images as …/rgb.png?session=TOKEN: cached while this server runs,
    # never mixed up with another folder's frame of the same index after a restart
    session = secrets.token_hex(8)

    def png(data: bytes) -> Any:
        return Response(data, media_type="image/png",
                        headers={"Cache-Control": "private, max-age=3600"})

    @app.get("/api/frames/{i}/rgb.png")
    def rgb(i: int) -> Any:
        return png(store.rgb_png(i))

    @app.get("/api/frames/{i}/depth.png")
    def depth(i: int) -> Any:
        return png(store.depth_png(i))

    @app.get("/api/frames/{i}/suggestions")
    def suggestions(i: int) -> dict[str, Any]:
        return store.suggestions(i)

    async def drain(request: Any) -> None:
        """Read and drop what is left of a refused body (constant memory, bounded in bytes
        and time), so the client reads the answer instead of a broken pipe."""
        async def read() -> None:
            n = 0
            async for chunk in request.stream():
                n += len(chunk)
                if n > DRAIN_BYTES:
                    break

        try:
            await asyncio.wait_for(read(), DRAIN_S)
        except (TimeoutError, ClientDisconnect):
            pass

    async def put_grasps(i: int, request: Any) -> Any:
        store.frame(i)  # 404 before the body is read
        too_large = JSONResponse({"detail": f"request body exceeds the limit of {max_body} "
                                  "bytes"}, 413)
        length = request.headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > max_body):
            await drain(request)
            return too_large
        chunks, size = [], 0
        try:
            async for chunk in request.stream():
                size += len(chunk)
                if size > max_body:  # chunked or longer than it said: stop keeping it
                    await drain(request)
                    return too_large
                chunks.append(chunk)
        except ClientDisconnect:
            return JSONResponse({"detail": "the client disconnected"}, 400)
        return await run_in_threadpool(store.save, i, b"".join(chunks))

    put_grasps.__annotations__["request"] = fastapi.Request
    app.add_api_route("/api/frames/{i}/grasps", put_grasps, methods=["PUT"],
                      response_model=None)

    @app.delete("/api/frames/{i}/grasps")
    def delete_grasps(i: int) -> dict[str, Any]:
        return store.clear(i)

    return app


class ServerThread:
    """A uvicorn server for ``app`` in a daemon thread on ``host`` and a free port (or
    ``port``): what the tests and ``egagrasp bench label`` run the page with.

    >>> with ServerThread(app) as server:
    ...     urllib.request.urlopen(server.url + "/api/frames")
    """

    def __init__(self, app: Any, host: str = "127.0.0.1", port: int = 0,
                 start_timeout_s: float = 20.0) -> None:
        import socket

        uvicorn = require("uvicorn", "serve")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.port = self.sock.getsockname()[1]
        self.url = f"http://{host}:{self.port}"
        self.server = uvicorn.Server(uvicorn.Config(app, log_level="warning",
                                                    lifespan="off"))
        self.thread = threading.Thread(target=self.server.run,
                                       kwargs={"sockets": [self.sock]}, daemon=True)
        self.thread.start()
        t_end = time.monotonic() + start_timeout_s
        while not self.server.started:
            if time.monotonic() > t_end or not self.thread.is_alive():
                self.close()
                raise RuntimeError("the uvicorn server did not start")
            time.sleep(0.02)

    def close(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)
        self.sock.close()

    def __enter__(self) -> ServerThread:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
