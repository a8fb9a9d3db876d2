"""Fault injection, the labelling tool and the shared input checks (issue 24, the readers it
missed), over real HTTP against a real uvicorn server on 127.0.0.1 and real frame folders
(the shared tabletop frame at half size):

* a frame the shared frame check refuses (:mod:`egagrasp.data.checks`: an implausible or
  unreadable camera file, a depth without a valid pixel or in the wrong units, colour and
  depth of different sizes) is answered 422 naming the file and the field, on the frame,
  its depth image and a save; its suggestions are ``[]`` with the refusal as ``error`` (the
  model never runs on it); the page shows the refusal in its error line;
* a grasp the shared grasp check refuses (centre more than 10 % of the image outside it,
  not finite, no size, larger than two image diagonals) is refused with 422 naming
  ``grasps[i]``; nothing is written; what is saved is what a dataset keeps.

Each fault has its control beside it (the clean frame or grasp answers 200), and "nothing
was written" is the folder's bytes and mtimes compared.
"""

from __future__ import annotations

import http.client
import json
import time
from urllib.parse import urlsplit

import cv2
import numpy as np
import pytest

from egagrasp.data import io
from egagrasp.data.frames import find_frames

pytestmark = pytest.mark.fault

G = {"x": 200.0, "y": 150.0, "angle": 0.5, "opening": 40.0, "jaw": 20.0}
PUT = {"grasps": [{**G, "origin": "drawn"}], "rejected": []}
VICTIM = 1  # the frame each case damages (it has its own frame_000001_camera.json)


def request(base, path, method="GET", body=None):
    """(status, JSON or raw bytes) of one request."""
    u = urlsplit(base)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=120)
    try:
        data = None if body is None else (body if isinstance(body, bytes)
                                          else json.dumps(body).encode())
        conn.request(method, path, body=data, headers={"Content-Type": "application/json"})
        r = conn.getresponse()
        raw = r.read()
        kind = r.getheader("Content-Type", "")
        return r.status, (json.loads(raw or b"{}") if "json" in kind else raw)
    finally:
        conn.close()


def _camera(folder, **changes):
    """Rewrite the victim's own camera file with ``changes`` (None: remove the key)."""
    path = folder / f"frame_{VICTIM:06d}_camera.json"
    cam = json.loads(path.read_text())
    for k, v in changes.items():
        if v is None:
            cam.pop(k, None)
        else:
            cam[k] = v
    path.write_text(json.dumps(cam))


def _camera_text(folder, text):
    (folder / f"frame_{VICTIM:06d}_camera.json").write_text(text)


def _depth(folder, f):
    path = folder / f"frame_{VICTIM:06d}_depth.png"
    units = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert units.dtype == np.uint16
    cv2.imwrite(str(path), f(units))


CAM = f"frame_{VICTIM:06d}_camera.json"
DEPTH = f"frame_{VICTIM:06d}_depth.png"

#: case → (damage(folder), the file named, the field named, reason, words of the refusal)
FRAME_CASES = {
    "principal point far outside": (
        lambda d: _camera(d, cx=-5000), CAM, "cx", "intrinsics_implausible",
        "cx = -5000 is outside the image"),
    "focal length 1e-6 px": (
        lambda d: _camera(d, fx=1e-6, fy=1e-6), CAM, "fx", "intrinsics_implausible",
        "fx = 1e-06 px is implausible"),
    "a camera file for another image size": (
        lambda d: _camera(d, width=1280, height=720), CAM, "width", "size_mismatch",
        "width = 1280 but the image is 640×360"),
    "a camera file that is a JSON array": (
        lambda d: _camera_text(d, "[315.7, 315.6, 287.0, 175.0]"), CAM, None,
        "unreadable_file", "must hold a JSON object"),
    "a camera file that is not JSON": (
        lambda d: _camera_text(d, '{"fx": 315.7,'), CAM, None, "unreadable_file",
        "cannot read camera file"),
    "a camera file nested 100 000 levels deep": (
        lambda d: _camera_text(d, "[" * 100_000 + "]" * 100_000), CAM, None,
        "unreadable_file", "nests deeper than 64 levels"),
    "a camera file without fx": (
        lambda d: _camera(d, fx=None), CAM, None, "unreadable_file", "lacks intrinsics"),
    "a depth of zeros": (
        lambda d: _depth(d, np.zeros_like), DEPTH, None, "depth_without_pixels",
        "has no valid pixel"),
    "depth_scale 1 (millimetres read as metres)": (
        lambda d: _camera(d, depth_scale=1.0), DEPTH, None, "depth_implausible",
        "looks like millimetres"),
    "a depth of another size than the colour": (
        lambda d: _depth(d, lambda u: cv2.resize(u, (320, 180),
                                                 interpolation=cv2.INTER_NEAREST)),
        DEPTH, None, "size_mismatch", "320×180"),
}


@pytest.mark.parametrize("case", list(FRAME_CASES))
def test_a_frame_the_shared_check_refuses_is_a_422_naming_the_file(
        case, frames_dir, serve, predictor, snapshot):
    damage, file, field, reason, words = FRAME_CASES[case]
    damage(frames_dir)
    base, _ = serve(frames_dir, predictor)
    before = snapshot(frames_dir)
    for path in (f"/api/frames/{VICTIM}", f"/api/frames/{VICTIM}/depth.png"):
        status, out = request(base, path)
        assert status == 422 and isinstance(out, dict), (case, path, status)
        assert words in out["detail"] and file in out["detail"], (case, out)
        assert out["file"] == file and out.get("field") == field, (case, out)
        assert out.get("reason") == reason, (case, out)
    # no suggestions on nonsense: the refusal instead (the network never runs on it)
    status, out = request(base, f"/api/frames/{VICTIM}/suggestions")
    assert status == 200 and out["suggestions"] == [] and out["enabled"], (case, out)
    assert words in out["error"] and out["file"] == file, (case, out)
    # no labels for it either, and nothing written
    status, out = request(base, f"/api/frames/{VICTIM}/grasps", "PUT", PUT)
    assert status == 422 and words in out["detail"], (case, status, out)
    assert snapshot(frames_dir) == before
    # control: the clean frames of the same folder and server
    for i in (0, 2):
        assert request(base, f"/api/frames/{i}")[0] == 200, (case, i)
        assert request(base, f"/api/frames/{i}/depth.png")[0] == 200, (case, i)


def test_the_clean_frames_get_suggestions_and_a_fixed_frame_is_served(frames_dir, serve,
                                                                      predictor):
    """Control: every clean frame passes the check and gets suggestions; a refusal is not
    kept once the file is fixed (the check follows the files)."""
    base, _ = serve(frames_dir, predictor)
    for i in range(3):
        status, out = request(base, f"/api/frames/{i}/suggestions")
        assert status == 200 and out["suggestions"] and "error" not in out, (i, out)
    cam = frames_dir / CAM
    good = cam.read_bytes()
    _camera(frames_dir, cx=-5000)
    assert request(base, f"/api/frames/{VICTIM}")[0] == 422
    time.sleep(0.01)  # a new mtime even on coarse file systems
    cam.write_bytes(good)
    status, out = request(base, f"/api/frames/{VICTIM}")
    assert status == 200 and out["index"] == VICTIM, out


def test_unlabelling_a_refused_frame_still_works(frames_dir, serve, snapshot):
    """DELETE needs no usable frame: a label saved before the camera file went bad can be
    removed (and is the only thing removed)."""
    base, _ = serve(frames_dir)
    assert request(base, f"/api/frames/{VICTIM}/grasps", "PUT", PUT)[0] == 200
    _camera(frames_dir, cx=-5000)
    before = snapshot(frames_dir)
    status, out = request(base, f"/api/frames/{VICTIM}/grasps", "DELETE")
    assert status == 200 and not out["labelled"], out
    assert set(before) - set(snapshot(frames_dir)) == {
        f"frame_{VICTIM:06d}_grasps.txt", f"frame_{VICTIM:06d}_labels.json"}


# ----------------------------------------------------------------------------- grasps


def _put(base, *grasps, i=0):
    body = {"grasps": [{**G, **g, "origin": "drawn"} for g in grasps], "rejected": []}
    return request(base, f"/api/frames/{i}/grasps", "PUT", body)


#: case → (the grasps sent, the field named, reason, words); the frames are 640×360
GRASP_CASES = {
    "centre 15 % left of the image": (
        [{"x": -96.0}], "grasps[0]", "outside_image", "centre more than 10 % of the image"),
    "centre 14 % below the image": (
        [{"y": 410.0}], "grasps[0]", "outside_image", "centre more than 10 % of the image"),
    "the second of two outside": (
        [{}, {"x": 740.0}], "grasps[1]", "outside_image",
        "grasps[1] is not a valid grasp"),
}


@pytest.mark.parametrize("case", list(GRASP_CASES))
def test_a_grasp_the_shared_check_refuses_is_not_saved(case, frames_dir, serve, snapshot):
    grasps, field, reason, words = GRASP_CASES[case]
    base, _ = serve(frames_dir)
    before = snapshot(frames_dir)
    status, out = _put(base, *grasps)
    assert status == 422, (case, status, out)
    assert words in out["detail"] and field in out["detail"], (case, out)
    assert out["field"] == field and out["reason"] == reason, (case, out)
    assert "640×360" in out["detail"], out  # the image it was checked against
    assert snapshot(frames_dir) == before


def _body(**grasp) -> bytes:
    return json.dumps({"grasps": [{**G, **grasp, "origin": "drawn"}], "rejected": []}).encode()


@pytest.mark.parametrize("raw, words", [
    (_body(opening=0.0), "grasps[0].opening"),
    (_body(jaw=5000.0), "two image diagonals"),
    (_body(x=123.25).replace(b"123.25", b"1e309"), "finite"),  # overflows to inf
], ids=["no opening", "oversized jaw", "infinite x"])
def test_other_bad_grasps_are_refused_naming_the_field(raw, words, frames_dir, serve,
                                                       snapshot):
    base, _ = serve(frames_dir)
    before = snapshot(frames_dir)
    status, out = request(base, "/api/frames/0/grasps", "PUT", raw)
    assert status == 422 and words in out["detail"] and "grasps[0]" in out["detail"], out
    assert snapshot(frames_dir) == before


def test_what_the_tool_saves_is_what_a_dataset_keeps(frames_dir, serve):
    """Control and consistency: grasps just inside the 10 % margin are saved, and the
    dataset's label check (the same shared check) keeps every one of them."""
    base, _ = serve(frames_dir)
    near = [{"x": -60.0}, {"x": 695.0}, {"y": -33.0}, {"y": 392.0}, {}]
    status, out = _put(base, *near)
    assert status == 200 and len(out["grasps"]) == len(near), out
    ff = find_frames(frames_dir)[0]
    saved = ff.read_grasps()
    report = io.LabelReport(ff.grasps)
    kept = io.check_labels(saved, ff.shape(), report)
    assert len(kept) == len(near) and not report.skipped, report.skipped


# ------------------------------------------------------------------------------- page


@pytest.mark.slow
def test_the_page_shows_the_refusal_in_its_error_line(frames_dir, serve, browser):
    """The page opened on a refused frame says why in its error line (red), naming the
    file and the value; a clean frame shows no error."""
    _camera(frames_dir, cx=-5000)
    base, _ = serve(frames_dir)
    browser.get(base + f"/#{VICTIM}")
    text = "return document.getElementById('status').textContent"
    deadline = time.monotonic() + 30
    while "cx = -5000" not in (browser.execute_script(text) or ""):
        assert time.monotonic() < deadline, browser.execute_script(text)
        time.sleep(0.05)
    shown = browser.execute_script(text)
    assert shown.startswith("cannot load frame:") and CAM in shown, shown
    assert "outside the image" in shown, shown
    assert browser.execute_script("return document.getElementById('status').className") \
        == "err"
    assert browser.execute_script("return window.labelerErrors") == []
    # control: a fresh page on a clean frame has no error
    browser.get(base + "/#0")
    browser.refresh()
    deadline = time.monotonic() + 30
    while not browser.execute_script("return !!(window.labeler && window.labeler.idle())"):
        assert time.monotonic() < deadline, browser.execute_script(text)
        time.sleep(0.05)
    assert browser.execute_script("return window.labeler.state.saveError") is None
