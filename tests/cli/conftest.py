"""Fixtures of the CLI tests: a tiny EGA-Net checkpoint with random weights (the plumbing,
not the grasp quality, is under test) and an ONNX cache inside the test's folder."""

from __future__ import annotations

import pytest

from helpers import save_tiny_eganet

#: network input side of the tiny checkpoint (small: the tests run on 2 loaded CPU cores)
SIZE = 128


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    return save_tiny_eganet(tmp_path_factory.mktemp("weights") / "eganet_tiny.pt", SIZE)


@pytest.fixture(autouse=True)
def onnx_cache(tmp_path, monkeypatch):
    """--backend onnxruntime exports into $EGAGRASP_CACHE: keep it out of ~/.cache."""
    monkeypatch.setenv("EGAGRASP_CACHE", str(tmp_path / "cache"))
