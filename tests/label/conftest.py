"""Fixtures of the labelling tests: a small real frame folder (the shared tabletop frame at
half size, shifted and mirrored), the packaged default model for the suggestions, a real
uvicorn server on 127.0.0.1 and, for the browser tests, headless Chromium."""

from __future__ import annotations

import shutil

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")

#: the frames' size (half the camera's): light on 2 loaded CPU cores
SIZE = (640, 360)


@pytest.fixture(scope="session")
def source_frames(tabletop_dir, tmp_path_factory):
    from egagrasp.bench.label import make_frames

    out = tmp_path_factory.mktemp("frames-src")
    make_frames(tabletop_dir, out, n=3, size=SIZE)
    return out


@pytest.fixture
def frames_dir(source_frames, tmp_path):
    """A fresh copy of the frame folder for each test."""
    dst = tmp_path / "frames"
    shutil.copytree(source_frames, dst)
    return dst


@pytest.fixture(scope="session")
def predictor():
    """The packaged default weights (ggcnn2-dr: small, camera-aware, depth only)."""
    from egagrasp.cli.run_cmd import load_predictor

    return load_predictor("ggcnn2-dr")


@pytest.fixture
def serve():
    """``serve(folder, predictor=None, **options) -> (base url, app)``: a real server for the
    test, stopped after it."""
    from egagrasp.label.app import ServerThread, create_app

    servers = []

    def start(folder, predictor=None, **options):
        app = create_app(folder, predictor=predictor, user=options.pop("user", "tester"),
                         **options)
        servers.append(ServerThread(app))
        return servers[-1].url, app

    yield start
    for s in servers:
        s.close()


@pytest.fixture(scope="module")
def browser():
    from egagrasp.bench.label import browser_available, open_browser

    why = browser_available()
    if why:
        pytest.skip(f"browser tests need headless Chromium: {why}")
    driver = open_browser()
    yield driver
    driver.quit()


def _snapshot(folder):
    return {p.relative_to(folder).as_posix(): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def snapshot():
    """``snapshot(folder) -> {file name: (bytes, mtime_ns)}`` of every file in ``folder``:
    what "nothing was written" is checked against."""
    return _snapshot


@pytest.fixture
def frame_size():
    """(W, H) of the test frames."""
    return SIZE
