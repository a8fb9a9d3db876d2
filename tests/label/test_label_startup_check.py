"""``egagrasp label DIR`` checks every frame of DIR at start-up with the frame checks every
entry point shares (:mod:`egagrasp.data.checks`), cheaply (camera files, image headers, the
depth decoded), says which frames it will not offer and why, and refuses to start only when
no frame is usable.  Real files in ``tmp_path`` (the shared tabletop frame at half size),
the real CLI, and the real uvicorn server of the other label tests."""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from egagrasp.cli.main import main
from egagrasp.label.app import ServerThread
from egagrasp.label.store import LabelStore

#: frame → (damage(folder), the file named, the reason, words of the refusal)
BAD = {
    1: (lambda d: _depth(d, 1, lambda u: (u // 8).astype(np.uint8)), "frame_000001_depth.png",
        "depth_implausible", "depth PNGs must be 16-bit"),
    2: (lambda d: _depth(d, 2, np.zeros_like), "frame_000002_depth.png",
        "depth_without_pixels", "has no valid pixel"),
    3: (lambda d: _camera(d, 3, fx=1e-6), "frame_000003_camera.json",
        "intrinsics_implausible", "fx = 1e-06 px is implausible"),
}


def _depth(folder, i, f):
    path = folder / f"frame_{i:06d}_depth.png"
    units = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert units.dtype == np.uint16 and (units > 0).any()
    cv2.imwrite(str(path), f(units))


def _camera(folder, i, **changes):
    """Frame ``i``'s own camera file, with ``changes`` (written from the folder's when the
    frame has none)."""
    own = folder / f"frame_{i:06d}_camera.json"
    cam = json.loads((own if own.is_file() else folder / "camera.json").read_text())
    cam.update(changes)
    own.write_text(json.dumps(cam))


@pytest.fixture
def four_frames(tabletop_dir, frame_size, tmp_path):
    """frame 0 good; 1: an 8-bit depth PNG; 2: depth all zeros; 3: its camera's fx 1e-6."""
    from egagrasp.bench.label import make_frames

    out = tmp_path / "frames"
    make_frames(tabletop_dir, out, n=4, size=frame_size)
    for damage, *_ in BAD.values():
        damage(out)
    return out


def get(url):
    try:
        with urllib.request.urlopen(url, timeout=120) as r:
            return r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), exc.headers.get("Content-Type", "")


def test_label_counts_and_names_the_frames_it_will_not_offer_and_serves_the_good_one(
        four_frames, monkeypatch, capsys):
    import uvicorn

    seen = {}

    def serve_for_real(app, **kw):  # what uvicorn.run would serve, on a free port
        with ServerThread(app) as server:
            seen["frames"] = json.loads(get(server.url + "/api/frames")[1])
            seen["good"] = get(server.url + "/api/frames/0")
            seen["good_rgb"] = get(server.url + "/api/frames/0/rgb.png")
            seen["bad"] = {i: get(f"{server.url}/api/frames/{i}") for i in BAD}

    monkeypatch.setattr(uvicorn, "run", serve_for_real)
    assert main(["label", str(four_frames), "--weights", "none", "--port", "8124"]) == 0
    err = capsys.readouterr().err
    assert "warning: 3 of 4 frames are not offered" in err, err
    lines = {ln.split(":")[0].strip(): ln for ln in err.splitlines() if ln.startswith("  ")}
    assert set(lines) == {f"frame_{i:06d}" for i in BAD}, err
    for i, (_, file, reason, words) in BAD.items():
        line = lines[f"frame_{i:06d}"]
        assert file in line and f"({reason})" in line and words in line, line
    assert "frame_000000" not in lines
    assert "labelling 1 of 4 frames" in err and "http://127.0.0.1:8124/" in err

    # the good frame is served; the list marks the others refused, with the same reasons
    status, body, _ = seen["good"]
    assert status == 200 and json.loads(body)["name"] == "frame_000000"
    status, body, kind = seen["good_rgb"]
    assert status == 200 and kind == "image/png" and body.startswith(b"\x89PNG")
    rows = {r["index"]: r for r in seen["frames"]["frames"]}
    assert "refused" not in rows[0]
    for i, (_, file, reason, words) in BAD.items():
        assert rows[i]["file"] == file and rows[i]["reason"] == reason, rows[i]
        assert words in rows[i]["refused"]
        status, body, _ = seen["bad"][i]
        assert status == 422 and words in json.loads(body)["detail"]


def test_label_refuses_to_start_when_no_frame_is_usable(four_frames, monkeypatch, capsys):
    import uvicorn

    _depth(four_frames, 0, np.zeros_like)
    monkeypatch.setattr(uvicorn, "run", lambda *a, **kw: pytest.fail("the server started"))
    loaded = []
    monkeypatch.setattr("egagrasp.cli.run_cmd.load_predictor",
                        lambda *a, **kw: loaded.append(a))
    assert main(["label", str(four_frames), "--port", "8125"]) == 2
    err = capsys.readouterr().err
    assert "no frame of" in err and "refuse all 4" in err, err
    for i, (_, file, reason, _words) in {0: (None, "frame_000000_depth.png",
                                              "depth_without_pixels", None), **BAD}.items():
        assert f"frame_{i:06d}: {file} ({reason})" in err, err
    assert loaded == []  # refused before the model is loaded


def test_the_start_up_check_decodes_no_colour_image(four_frames, monkeypatch):
    """Cheap: colour sizes come from the PNG header; only the depth is decoded."""
    from egagrasp.data import io

    store = LabelStore(four_frames, "tester")
    monkeypatch.setattr(io, "read_rgb", lambda *a, **kw: pytest.fail("colour decoded"))
    refused = store.screen_all()
    assert [r["index"] for r in refused] == list(BAD)
    # a colour image of another size than the depth is found from the header alone
    rgb = four_frames / "frame_000000_RGB.png"
    small = cv2.resize(cv2.imread(str(rgb)), (320, 180))
    cv2.imwrite(str(rgb), small)
    problem = store.screen(0)
    assert problem is not None and problem.reason == "size_mismatch", problem
    assert "320×180" in str(problem)
