"""The store without a web server: request bodies checked, sidecars written and merged."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from egagrasp.label.store import LabelStore, StoreError, parse_put_body

SHAPE = (360, 640)
G = {"x": 100.0, "y": 80.0, "angle": 0.3, "opening": 40.0, "jaw": 20.0}


def body(**fields):
    return json.dumps(fields).encode()


def test_a_valid_body_is_parsed_and_angles_wrapped():
    raw = body(grasps=[{**G, "origin": "drawn"},
                       {**G, "angle": 2.0, "origin": "suggestion", "from": G}],
               rejected=[G])
    grasps, records, rejected = parse_put_body(raw, SHAPE)
    assert grasps.shape == (2, 5)
    assert grasps[1, 2] == pytest.approx(2.0 - math.pi)
    assert records == [{"origin": "drawn"}, {"origin": "suggestion", "from": G}]
    assert rejected == [G]
    assert parse_put_body(b'{"grasps": []}', SHAPE)[0].shape == (0, 5)


@pytest.mark.parametrize("raw, status, words", [
    (b"not json", 400, "not JSON"),
    (b'{"grasps": [{"x": NaN}]}', 400, "NaN"),
    (b'{"grasps": [], "rejected": [{"x": Infinity}]}', 400, "Infinity"),
    (b"[]", 422, "object"),
    (b"{}", 422, "grasps is missing"),
    (body(grasps=[], extra=1), 422, "unknown field"),
    (body(grasps={}), 422, "must be a list"),
    (body(grasps=[[1, 2, 3, 4, 5]]), 422, "must be an object"),
    (body(grasps=[{**G}]), 422, "origin"),
    (body(grasps=[{**G, "origin": "robot"}]), 422, "origin"),
    (body(grasps=[{**G, "x": "1", "origin": "drawn"}]), 422, "must be a number"),
    (body(grasps=[{**G, "x": True, "origin": "drawn"}]), 422, "must be a number"),
    (body(grasps=[{**G, "y": 10 ** 400, "origin": "drawn"}]), 422, "finite"),
    (b'{"grasps": [{"x": 1e999, "y": 1, "angle": 0, "opening": 9, "jaw": 9, "origin": '
     b'"drawn"}]}', 422, "finite"),
    (body(grasps=[{k: v for k, v in G.items() if k != "jaw"} | {"origin": "drawn"}]), 422,
     "jaw is missing"),
    (body(grasps=[{**G, "opening": 0, "origin": "drawn"}]), 422, "opening"),
    (body(grasps=[{**G, "opening": -5, "origin": "drawn"}]), 422, "opening"),
    (body(grasps=[{**G, "opening": 3000, "origin": "drawn"}]), 422, "two image diagonals"),
    (body(grasps=[{**G, "jaw": 0, "origin": "drawn"}]), 422, "jaw"),
    (body(grasps=[{**G, "x": -400, "origin": "drawn"}]), 422, "far outside"),
    (body(grasps=[{**G, "y": 10000, "origin": "drawn"}]), 422, "far outside"),
    (body(grasps=[{**G, "angle": 100, "origin": "drawn"}]), 422, "angle"),
    (body(grasps=[{**G, "origin": "drawn", "colour": "red"}]), 422, "unknown key"),
    (body(grasps=[{**G, "origin": "suggestion", "from": {"x": 1}}]), 422, "from.y"),
    (body(grasps=[{**G, "origin": "drawn"}] * 501), 422, "at most 500"),
    (body(grasps=[], rejected=[G] * 501), 422, "at most 500"),
    (b" " * ((1 << 20) + 1), 413, "exceeds"),
])
def test_malformed_bodies_are_refused_with_their_status(raw, status, words):
    with pytest.raises(StoreError, match=words) as exc:
        parse_put_body(raw, SHAPE)
    assert exc.value.status == status


def test_save_keeps_other_tools_sidecar_keys_and_clear_restores_unlabelled(frames_dir):
    store = LabelStore(frames_dir, "alice")
    ff = store.frames[1]
    ff.write_sidecar({"robot": {"trial": 3}})
    info = store.save(1, body(grasps=[{**G, "origin": "drawn"}], rejected=[G]))
    assert info["labelled"] and info["user"] == "alice" and info["grasps"][0]["origin"] == "drawn"
    side = ff.read_sidecar()
    assert side["robot"] == {"trial": 3} and side["user"] == "alice"
    assert side["grasps"] == [{"origin": "drawn"}] and side["rejected"] == [G]
    assert np.allclose(ff.read_grasps(), [[100, 80, 0.3, 40, 20]], atol=1e-2)
    assert store.progress() == {"labelled": 1, "total": 3}
    info = store.clear(1)
    assert not info["labelled"] and not ff.grasps.exists()
    assert ff.read_sidecar() == {"robot": {"trial": 3}}
    store.save(1, body(grasps=[]))  # nothing graspable: an empty file, still labelled
    assert ff.grasps.read_bytes() == b"" and store.info(1)["labelled"]
    store.clear(1)
    ff.sidecar.unlink()
    store.save(1, body(grasps=[]))
    store.clear(1)
    assert not ff.sidecar.exists()  # nothing of another tool's: the sidecar goes


def test_origins_read_as_unknown_when_the_sidecar_does_not_match(frames_dir):
    store = LabelStore(frames_dir, "bob")
    store.frames[0].write_grasps(np.array([[10, 10, 0, 20, 10], [30, 30, 0, 20, 10]]))
    store.frames[0].write_sidecar({"grasps": [{"origin": "drawn"}]})  # one record for two
    assert [g["origin"] for g in store.info(0)["grasps"]] == ["unknown", "unknown"]


def test_unknown_frames_and_empty_folders(tmp_path, frames_dir):
    store = LabelStore(frames_dir, "bob")
    for i in (-1, 3, True, "0"):
        with pytest.raises(StoreError, match="no frame") as exc:
            store.info(i)
        assert exc.value.status == 404
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(StoreError, match="no frames"):
        LabelStore(empty, "x")


def test_suggestions_are_cached_and_errors_reported(frames_dir):
    calls = []

    def suggest(ff):
        calls.append(ff.prefix)
        if ff.prefix.endswith("2"):
            raise ValueError("this model needs depth")
        return np.array([[50, 60, 0.1, 30, 15], [np.nan, 0, 0, 1, 1]])

    store = LabelStore(frames_dir, "bob", suggest)
    first = store.suggestions(0)
    assert store.suggestions(0) is first and calls == ["frame_000000"]
    assert first["suggestions"] == [{"rank": 0, "x": 50.0, "y": 60.0, "angle": 0.1,
                                     "opening": 30.0, "jaw": 15.0}]  # the NaN row dropped
    assert store.suggestions(2) == {"enabled": True, "suggestions": [],
                                    "error": "this model needs depth"}
    assert LabelStore(frames_dir, "bob").suggestions(0) == {"enabled": False, "suggestions": []}


def test_frames_in_sub_folders_are_named_by_their_relative_path(frames_dir):
    import shutil

    sub = frames_dir / "day2"
    sub.mkdir()
    for p in frames_dir.glob("frame_000000_*"):
        shutil.copy(p, sub / p.name)
    shutil.copy(frames_dir / "camera.json", sub / "camera.json")
    store = LabelStore(frames_dir, "bob")
    assert [f["name"] for f in store.summary()] == ["frame_000000", "frame_000001",
                                                    "frame_000002", "day2/frame_000000"]
    store.save(3, body(grasps=[{**G, "origin": "drawn"}]))
    assert (sub / "frame_000000_grasps.txt").is_file()
    assert not (frames_dir / "frame_000000_grasps.txt").exists()
