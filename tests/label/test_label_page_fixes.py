"""The page script's glitches found in review (issue 24's leftovers), each tested where it
shows: from Python what the page is served and what the server answers it; in headless
Chromium what a labeller sees.

1. A frame that cannot be shown kept the previous frame's image and green grasps on screen
   under its own name, and its red ``cannot load frame`` stayed after going to a good frame
   (the old test had to reload the page to clear it).
2. ``Ctrl+Z`` skipped the loading guard that ``z`` obeys: it undid while a frame loaded (its
   save racing the frame's read-back) and on a frame that could not be shown.
3. An image the server refused (the depth overlay, the colour image) said only ``cannot load
   /api/…``, never the server's message; the colour image's rejection went unhandled when the
   frame's own request failed first.

And with item 1 of the leftovers (the start-up check): ``n``/``p``/``u`` and the first frame
shown skip the frames the server does not offer (``refused`` in the frame list).
"""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from egagrasp.label.app import page_html

REFUSED = 1  # the frame whose camera file says fx = 1e-6


@pytest.fixture
def folder(frames_dir):
    path = frames_dir / f"frame_{REFUSED:06d}_camera.json"
    cam = json.loads(path.read_text())
    cam.update(fx=1e-6, fy=1e-6)
    path.write_text(json.dumps(cam))
    return frames_dir


def get(url):
    try:
        with urllib.request.urlopen(url, timeout=120) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def test_the_served_page_has_the_fixed_handlers(folder, serve):
    base, _ = serve(folder)
    status, html = get(base + "/")
    assert status == 200 and html == page_html()
    text = html.decode()
    assert "if (!L.loading) undo();" in text  # Ctrl+Z obeys the loading guard
    assert "L.info = null; L.img = null; L.grasps = [];" in text  # nothing stale on screen
    assert "L.loadError = null;" in text  # cleared by every goto
    assert "img.catch(() => {});" in text  # no unhandled rejection
    assert "then((out) => out.detail" in text  # an image's refusal shows the server's words
    assert "!L.frames[j].refused" in text  # navigation skips refused frames


def test_what_the_page_shows_of_a_refused_image_is_in_the_servers_answer(folder, serve):
    """The page's image loader asks again for the JSON of a failed image: it is there."""
    base, _ = serve(folder)
    status, body = get(f"{base}/api/frames/{REFUSED}/depth.png")
    assert status == 422
    out = json.loads(body)
    assert "fx = 1e-06 px is implausible" in out["detail"]
    assert out["file"] == f"frame_{REFUSED:06d}_camera.json"
    frames = json.loads(get(base + "/api/frames")[1])["frames"]
    assert [bool(f.get("refused")) for f in frames] == [False, True, False]


def _wait(page, script, timeout_s=30.0):
    return page.wait_for(script, timeout_s)


@pytest.mark.slow
def test_the_page_skips_refused_frames_and_leaves_nothing_stale(folder, serve, browser,
                                                                tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    from egagrasp.bench.label import LabelerPage

    base, _ = serve(folder)
    page = LabelerPage(browser, base).open()
    assert page.state()["index"] == 0
    # n skips the refused frame, p comes back over it
    page.key("n")
    _wait(page, "return window.labeler.state.index === 2 && window.labeler.idle()")
    page.key("p")
    _wait(page, "return window.labeler.state.index === 0 && window.labeler.idle()")

    # a change on frame 0, then the refused frame by its address
    page.key("e")
    page.wait_idle()
    assert (folder / "frame_000000_grasps.txt").is_file()
    page.js(f"location.hash = '#{REFUSED}'")
    status = "return document.getElementById('status').textContent"
    _wait(page, status + ".includes('fx = 1e-06')")
    shown = page.js("const L = window.labeler.state; return {img: L.img === null, info: "
                    "L.info === null, grasps: L.grasps.length, cls: document.getElementById("
                    "'status').className}")
    assert shown == {"img": True, "info": True, "grasps": 0, "cls": "err"}, shown

    # back on a good frame: the refusal is gone without a reload
    page.js("location.hash = '#0'")
    _wait(page, "return window.labeler.state.index === 0 && window.labeler.idle()")
    assert page.js("return document.getElementById('status').className") == "ok"
    assert "cannot load" not in page.js(status)

    # Ctrl+Z while the frame loads does nothing (z never did)
    n_history = page.js("return window.labeler.state.history[0].length")
    page.js("window.labeler.state.loading = true")
    ActionChains(browser).key_down(Keys.CONTROL).send_keys("z").key_up(Keys.CONTROL).perform()
    time.sleep(0.3)
    assert page.js("return window.labeler.state.history[0].length") == n_history
    page.js("window.labeler.state.loading = false")
    page.wait_idle()
    assert (folder / "frame_000000_grasps.txt").is_file()
    # … and undoes once the frame is there
    ActionChains(browser).key_down(Keys.CONTROL).send_keys("z").key_up(Keys.CONTROL).perform()
    page.wait_idle()
    assert not (folder / "frame_000000_grasps.txt").is_file()

    # the depth overlay refused by the server (its file went bad): the server's words
    depth = folder / "frame_000000_depth.png"
    cv2.imwrite(str(depth), np.zeros_like(cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)))
    page.key("d")
    toast = _wait(page, "const t = document.getElementById('toast').textContent; "
                        "return t.includes('valid pixel') && t")
    assert "frame_000000_depth.png" in toast, toast

    assert page.js("return window.labelerErrors") == []


@pytest.mark.slow
def test_a_frame_refused_on_all_its_requests_leaves_no_unhandled_error(folder, serve, browser,
                                                                        tmp_path):
    """Its colour image (never fetched before: not offered, so not prefetched) and its
    info are both refused (403, a link to outside the folder)."""
    from egagrasp.bench.label import LabelerPage

    outside = tmp_path / "elsewhere.png"
    rgb = folder / "frame_000002_RGB.png"
    outside.write_bytes(rgb.read_bytes())
    rgb.unlink()
    rgb.symlink_to(outside)
    base, _ = serve(folder)
    page = LabelerPage(browser, base).open()
    assert page.state()["index"] == 0
    page.js("location.hash = '#2'")
    _wait(page, "return document.getElementById('status').textContent"
                ".includes('outside the frame folder')")
    time.sleep(0.5)
    assert page.js("return window.labelerErrors") == []
