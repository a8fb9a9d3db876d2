"""Shared fixtures: the real sample files in ../shared/data (EGAGRASP_SAMPLES)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def samples_dir() -> Path:
    return Path(os.environ.get("EGAGRASP_SAMPLES", ROOT.parent / "shared" / "data")).resolve()


@pytest.fixture(scope="session")
def samples() -> Path:
    """Root of the sample data; missing → fail in CI, skip on a user's machine."""
    d = samples_dir()
    if not (d / "cornell").is_dir():
        msg = f"sample data not found at {d} (set EGAGRASP_SAMPLES)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    return d


@pytest.fixture(scope="session")
def cornell_root(samples: Path) -> Path:
    return samples / "cornell"


@pytest.fixture(scope="session")
def jacquard_root(samples: Path) -> Path:
    return samples / "jacquard"


@pytest.fixture(scope="session")
def tabletop_dir(samples: Path) -> Path:
    return samples / "scenes" / "tabletop_rgbd"


@pytest.fixture(scope="module")
def tabletop_frame(tabletop_dir: Path):
    """The shared real 1280×720 RGB-D frame: (rgb, depth in m, CameraIntrinsics), read once
    per test module."""
    from egagrasp.camera import CameraIntrinsics
    from egagrasp.engine.predict import read_frame

    rgb, depth, cam = read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                                 tabletop_dir / "camera.json")
    return rgb, depth, CameraIntrinsics.from_dict(cam)
