"""A real uvicorn server on a free loopback port, in a thread: what the service tests talk to."""

from __future__ import annotations

import socket
import threading
import time


def start_server(app, timeout: float = 20.0):
    """(server, thread, socket) of ``app`` served on 127.0.0.1 (a port the OS chose); stop it
    with ``server.should_exit = True`` and ``thread.join()``."""
    import uvicorn

    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))  # loopback only
    srv = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=srv.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    t_end = time.monotonic() + timeout
    while not srv.started:
        if time.monotonic() > t_end or not thread.is_alive():
            raise RuntimeError("the uvicorn server did not start")
        time.sleep(0.05)
    return srv, thread, sock
