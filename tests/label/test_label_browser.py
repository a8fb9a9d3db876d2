"""The page in a real headless Chromium (WebDriver, Debian's chromedriver) against the real
server with the packaged model's suggestions: keys and mouse clicks as a user gives them,
then the files on disk are read back."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from egagrasp.bench.label import LabelerPage
from egagrasp.data.frames import find_frames
from egagrasp.grasp.geometry import angle_difference

pytestmark = pytest.mark.slow


def saved(folder, i):
    ff = find_frames(folder)[i]
    return ff.read_grasps(), ff.read_sidecar()


def close(grasp, expected, px=1.0, deg=1.0):
    """``grasp`` (5,) within ``px`` pixels and ``deg`` degrees of ``expected`` (5,)."""
    g, e = np.asarray(grasp, float), np.asarray(expected, float)
    return (np.all(np.abs(g[[0, 1, 3, 4]] - e[[0, 1, 3, 4]]) <= px)
            and math.degrees(angle_difference(g[2], e[2])) <= deg)


def vec(d):
    return [d[k] for k in ("x", "y", "angle", "opening", "jaw")]


def test_accept_reject_draw_then_reload_shows_what_is_on_disk(frames_dir, serve, predictor,
                                                              browser):
    base, _ = serve(frames_dir, predictor, suggestions_from="ggcnn2-dr")
    page = LabelerPage(browser, base).open()
    state = page.state()
    assert state["index"] == 0 and not state["labelled"]
    suggestions = json.loads(browser.execute_script(
        "return fetch('/api/frames/0/suggestions').then(r => r.text())"))["suggestions"]
    assert len(suggestions) >= 2 and state["open"] == suggestions

    page.key("a")  # the first suggestion, selected by default
    page.wait_idle()
    page.key("r")  # the next one is now the default
    page.wait_idle()
    x, y = page.free_spot(40)
    assert not page.js("return window.labeler.hit(arguments[0], arguments[1])", x, y)
    f1 = page.click_image(x - 20, y - 6)  # finger 1 …
    f2 = page.click_image(x + 20, y + 6)  # … finger 2 …
    m = page.click_image(x - 3, y + 10)  # … and the jaw size
    page.wait_idle()

    # the drawn grasp, from the clicked points
    v = np.subtract(f2, f1)
    jaw = 2 * abs(v[0] * (m[1] - f1[1]) - v[1] * (m[0] - f1[0])) / np.hypot(*v)
    drawn = [(f1[0] + f2[0]) / 2, (f1[1] + f2[1]) / 2, math.atan2(-v[1], v[0]),
             np.hypot(*v), jaw]
    grasps, side = saved(frames_dir, 0)
    assert grasps.shape == (2, 5)
    assert close(grasps[0], vec(suggestions[0]))
    assert close(grasps[1], drawn)
    assert [g["origin"] for g in side["grasps"]] == ["suggestion", "drawn"]
    assert close(vec(side["grasps"][0]["from"]), vec(suggestions[0]), 1e-6, 1e-6)
    assert len(side["rejected"]) == 1 and close(vec(side["rejected"][0]), vec(suggestions[1]),
                                                1e-6, 1e-6)
    assert side["user"] == "tester" and side["suggestions_from"] == "ggcnn2-dr"
    assert "frame_000000" in page.js("return document.getElementById('bar').innerText")
    assert "1 / 3" in page.js("return document.getElementById('progress').innerText")

    page.reload()  # what the page shows now comes from the files
    state = page.state()
    assert state["index"] == 0 and state["labelled"] and state["saveError"] is None
    assert len(state["grasps"]) == 2 and [g["origin"] for g in state["grasps"]] == [
        "suggestion", "drawn"]
    for shown, on_disk in zip(state["grasps"], grasps, strict=True):
        assert close(vec(shown), on_disk, 0.01, 0.01)
    # the accepted and the rejected suggestions are not offered again
    assert state["open"] == suggestions[2:]
    assert state["errors"] == []


def test_drag_delete_undo_and_frames(frames_dir, serve, predictor, browser, snapshot):
    base, _ = serve(frames_dir, predictor)
    page = LabelerPage(browser, base).open(1)
    assert page.state()["index"] == 1
    page.key("2")  # select suggestion 2 and accept it
    page.key("a")
    page.wait_idle()
    (g,) = page.state()["grasps"]
    second = page.state()["open"]
    assert g["origin"] == "suggestion" and all(s["rank"] != 1 for s in second)

    page.drag_image((g["x"], g["y"]), (g["x"] + 15, g["y"] - 10))  # move it by its centre
    page.wait_idle()
    grasps, side = saved(frames_dir, 1)
    assert close(grasps[0], [g["x"] + 15, g["y"] - 10, g["angle"], g["opening"], g["jaw"]])
    assert side["grasps"][0]["origin"] == "adjusted"

    before = snapshot(frames_dir)
    page.key("\ue017")  # Delete: the moved grasp (selected after the drag)
    page.wait_idle()
    assert saved(frames_dir, 1)[0].shape == (0, 5)  # empty file: still labelled
    page.key("z")  # undo the delete …
    page.wait_idle()
    assert close(saved(frames_dir, 1)[0][0], grasps[0], 0.01, 0.01)
    page.key("z")  # … the move …
    page.key("z")  # … and the accept: back to not labelled, no file
    page.wait_idle()
    ff = find_frames(frames_dir)[1]
    assert not ff.grasps.exists() and not ff.sidecar.exists()
    assert set(before) - set(snapshot(frames_dir)) == {"frame_000001_grasps.txt",
                                                        "frame_000001_labels.json"}

    page.key("n")
    page.wait_idle()
    assert page.state()["index"] == 2
    x, y = page.free_spot(30)
    page.click_image(x, y)  # finger 1 of a grasp, then Escape: nothing drawn, nothing saved
    assert page.js("return window.labeler.state.draw !== null")
    page.key("\ue00c")
    assert page.js("return window.labeler.state.draw === null")
    page.wait_idle()
    assert page.state()["grasps"] == [] and not find_frames(frames_dir)[2].grasps.exists()
    page.key("e")  # looked at, nothing graspable
    page.wait_idle()
    assert find_frames(frames_dir)[2].grasps.read_bytes() == b""
    page.key("\ue012")  # ←
    page.wait_idle()
    assert page.state()["index"] == 1
    page.key("d")  # the depth overlay loads
    page.wait_for("return window.labeler.state.depthImg !== null")
    page.key("?")
    assert page.js("return !document.getElementById('help').classList.contains('hidden')")
    assert page.state()["errors"] == []
