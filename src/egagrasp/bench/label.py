"""Labelling speed (``egagrasp bench label``): the browser scripted as a labeller clicks.

A real ``egagrasp label`` app (uvicorn in a thread on 127.0.0.1) over a copy of a frame
folder, a real headless Chromium driven through WebDriver (Debian's ``chromium`` and
``chromium-driver``; nothing is downloaded).  Per frame the script does what a user with
suggestions does: look at the suggestions, accept the best (``a``), reject the next
(``r``), draw one grasp with three clicks, go on (``n``).  Before every one of these seven
actions it waits ``think_s`` (a person reading the frame, aiming, deciding: 1.5 s by default)
and after it until the page is idle (frame and suggestions shown, every change saved).

Two passes, each on a fresh copy with a fresh server (so suggestions are computed, not
cached): the human-paced one and the machine-only one (no think time).  The files written
are checked afterwards: two grasps and one rejected suggestion per frame.

The helpers (:func:`open_browser`, :class:`LabelerPage`, :func:`make_frames`) are also what
tests/label drives the page with.
"""

from __future__ import annotations

import os
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["CHROMEDRIVER", "CHROMIUM", "LabelerPage", "bench_label", "browser_available",
           "make_frames", "open_browser", "run_session"]

CHROMIUM = os.environ.get("EGAGRASP_CHROMIUM", "/usr/bin/chromium")
CHROMEDRIVER = os.environ.get("EGAGRASP_CHROMEDRIVER", "/usr/bin/chromedriver")
#: the page's window: a laptop screen
WINDOW = (1366, 768)
#: actions per frame: look, a, r, three clicks, n
ACTIONS_PER_FRAME = 7


def browser_available() -> str | None:
    """None when headless Chromium can be driven here, else why not (with the fix)."""
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not os.access(p, os.X_OK)]
    if missing:
        return (f"{' and '.join(missing)} not found: install Debian's chromium and "
                "chromium-driver (bash scripts/system-deps.sh)")
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed: pip install 'egagrasp[test]'"
    return None


def open_browser(width: int = WINDOW[0], height: int = WINDOW[1]) -> Any:
    """A headless Chromium WebDriver session with a ``width``×``height`` window (the
    system's chromedriver: Selenium Manager is never asked to download anything)."""
    why = browser_available()
    if why:
        from egagrasp.errors import MissingDependencyError

        raise MissingDependencyError(why)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-extensions", "--no-first-run", f"--window-size={width},{height}"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_script_timeout(30)
    return driver


class LabelerPage:
    """The labelling page in a WebDriver session: keys, clicks at image pixels (through the
    page's ``window.labeler`` mapping), waits until the page is idle."""

    def __init__(self, driver: Any, url: str) -> None:
        self.driver, self.url = driver, url

    def open(self, frame: int | None = None, timeout_s: float = 30.0) -> LabelerPage:
        self.driver.get(self.url + "/" + ("" if frame is None else f"#{frame}"))
        t_end = time.monotonic() + timeout_s
        # the same page with another #frame does not reload: wait for the page to go there
        while frame is not None and self.js("return window.labeler ? window.labeler.state."
                                            "index : -1") != frame:
            if time.monotonic() > t_end:
                raise TimeoutError(f"the page did not open frame {frame}")
            time.sleep(0.01)
        self.wait_idle(max(1.0, t_end - time.monotonic()))
        return self

    def reload(self, timeout_s: float = 30.0) -> None:
        self.driver.refresh()
        self.wait_idle(timeout_s)

    def js(self, script: str, *args: Any) -> Any:
        return self.driver.execute_script(script, *args)

    def wait_idle(self, timeout_s: float = 30.0) -> float:
        """Seconds until the frame, its suggestions and every save are done."""
        t0 = time.perf_counter()
        while True:
            ok = self.js("return !!(window.labeler && window.labeler.idle())")
            if ok:
                return time.perf_counter() - t0
            if time.perf_counter() - t0 > timeout_s:
                raise TimeoutError(f"the page was not idle within {timeout_s} s: "
                                   f"{self.js('return document.body.innerText')[:300]!r}")
            time.sleep(0.01)

    def wait_for(self, script: str, timeout_s: float = 10.0) -> Any:
        """The first true value ``script`` returns, polled; TimeoutError after ``timeout_s``."""
        t_end = time.monotonic() + timeout_s
        while not (value := self.js(script)):
            if time.monotonic() > t_end:
                raise TimeoutError(f"not true within {timeout_s} s: {script}")
            time.sleep(0.01)
        return value

    def key(self, key: str) -> None:
        from selenium.webdriver.common.action_chains import ActionChains

        ActionChains(self.driver).send_keys(key).perform()

    def client(self, x: float, y: float) -> tuple[int, int]:
        cx, cy = self.js("return window.labeler.imageToClient(arguments[0], arguments[1])",
                         float(x), float(y))
        return int(round(cx)), int(round(cy))

    def click_image(self, x: float, y: float) -> tuple[float, float]:
        """Click at image pixel (x, y); returns the image pixel the click landed on (the
        viewport has whole pixels)."""
        from selenium.webdriver.common.actions.action_builder import ActionBuilder

        cx, cy = self.client(x, y)
        actions = ActionBuilder(self.driver, duration=0)  # no simulated mouse travel
        actions.pointer_action.move_to_location(cx, cy)
        actions.pointer_action.click()
        actions.perform()
        return tuple(self.js("return window.labeler.clientToImage(arguments[0], arguments[1])",
                             cx, cy))

    def drag_image(self, start: tuple[float, float], end: tuple[float, float]) -> None:
        from selenium.webdriver.common.actions.action_builder import ActionBuilder

        (x0, y0), (x1, y1) = self.client(*start), self.client(*end)
        actions = ActionBuilder(self.driver, duration=0)  # no simulated mouse travel
        p = actions.pointer_action
        p.move_to_location(x0, y0)
        p.pointer_down()
        for k in range(1, 6):
            p.move_to_location(int(round(x0 + (x1 - x0) * k / 5)),
                               int(round(y0 + (y1 - y0) * k / 5)))
        p.pointer_up()
        actions.perform()

    def state(self) -> dict[str, Any]:
        """The page's frame index, grasps, rejected and open suggestions, save error and
        uncaught script errors (``errors``)."""
        return self.js("const L = window.labeler.state; return {index: L.index, grasps: "
                       "L.grasps, rejected: L.rejected, labelled: L.labelled, saveError: "
                       "L.saveError, width: L.info && L.info.width, height: L.info && "
                       "L.info.height, open: window.labeler.openSuggestions(), errors: "
                       "window.labelerErrors}")

    def free_spot(self, size: float) -> tuple[float, float]:
        """An image point with no grasp or suggestion within ``size`` px (where a first
        click starts a new grasp instead of selecting one)."""
        return tuple(self.js("return window.labeler.freeSpot(arguments[0])", float(size)))


def _shifted(rgb: np.ndarray, depth: np.ndarray, intrinsics: Any, dx: float, dy: float,
             flip: bool) -> tuple[np.ndarray, np.ndarray, Any]:
    """The frame moved by (dx, dy) px (and mirrored), with the intrinsics that say so."""
    import cv2

    from egagrasp.camera import CameraIntrinsics

    h, w = depth.shape
    m = np.float32([[1, 0, dx], [0, 1, dy]])
    rgb2 = cv2.warpAffine(rgb, m, (w, h), flags=cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_REPLICATE)
    depth2 = cv2.warpAffine(np.nan_to_num(depth, nan=0.0), m, (w, h),
                            flags=cv2.INTER_NEAREST, borderValue=0.0)
    k = intrinsics
    cx, cy = k.cx + dx, k.cy + dy
    if flip:
        rgb2, depth2, cx = rgb2[:, ::-1].copy(), depth2[:, ::-1].copy(), w - 1 - cx
    depth2[depth2 <= 0] = np.nan
    return rgb2, depth2, CameraIntrinsics(w, h, k.fx, k.fy, cx, cy)


def make_frames(scene_dir: str | os.PathLike, out: str | os.PathLike, n: int = 10,
                size: tuple[int, int] | None = None) -> list[Any]:
    """``n`` frames in ``out`` (frame-folder layout) made from one RGB-D scene folder
    (color.png, depth.png, camera.json: ``scenes/tabletop_rgbd``) by small shifts and
    mirroring; ``size`` (W, H) resizes first (tests use half size)."""
    import cv2

    from egagrasp.camera import CameraIntrinsics
    from egagrasp.data.frames import write_frame
    from egagrasp.engine.predict import read_frame

    scene = Path(scene_dir)
    rgb, depth, cam = read_frame(scene / "color.png", scene / "depth.png",
                                 scene / "camera.json")
    k = CameraIntrinsics.from_dict(cam)
    if size is not None:
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        k = k.resized(*size)
    step = depth.shape[1] / 40
    frames = []
    for i in range(n):
        dx, dy = step * ((i // 2) % 5 - 2), step * 0.5 * ((i // 2) % 3 - 1)
        r, d, kk = _shifted(rgb, depth, k, dx, dy, flip=bool(i % 2))
        frames.append(write_frame(out, r, d, kk))
    return frames


#: the scripted actions of a frame, in order (the first frame has no "n" before it)
ACTIONS = ("a", "r", "finger 1", "finger 2", "jaw", "n")


def run_session(folder: str | os.PathLike, predictor: Any, think_s: float = 1.5,
                frames: int | None = None, driver: Any = None,
                sleep: Callable[[float], None] = time.sleep) -> dict[str, Any]:
    """One labelling pass over ``folder`` (module doc); returns the timings: ``total_s``
    (wall), ``tool_s`` (every action's WebDriver call plus the wait until the page is idle:
    what a labeller waits for), ``script_s`` (the script's own look-ups of where to click)
    and per action the median seconds (``action_s``)."""
    from egagrasp.label.app import ServerThread, create_app

    app = create_app(folder, predictor=predictor, user="bench")
    store = app.state.store
    n = len(store) if frames is None else min(frames, len(store))
    own = driver is None
    driver = driver or open_browser()
    times: dict[str, list[float]] = {name: [] for name in ("open", *ACTIONS)}
    try:
        with ServerThread(app) as server:
            page = LabelerPage(driver, server.url)
            t_start = time.perf_counter()
            page.open(0, timeout_s=120)
            times["open"].append(time.perf_counter() - t_start)

            def act(name: str, do: Callable[[], Any]) -> None:
                sleep(think_s)
                t = time.perf_counter()
                do()
                page.wait_idle(120)
                times[name].append(time.perf_counter() - t)

            for i in range(n):
                if i:
                    act("n", lambda: page.key("n"))
                sleep(think_s)  # look at the frame and its suggestions
                act("a", lambda: page.key("a"))
                act("r", lambda: page.key("r"))
                size = 0.06 * page.state()["width"]
                x, y = page.free_spot(size)
                act("finger 1", lambda x=x, y=y, s=size: page.click_image(x - s / 2, y))
                act("finger 2", lambda x=x, y=y, s=size: page.click_image(x + s / 2, y))
                act("jaw", lambda x=x, y=y, s=size: page.click_image(x, y + s / 4))
            total = time.perf_counter() - t_start
            final = page.state()
            error = final["saveError"] or "; ".join(final["errors"])
    finally:
        if own:
            driver.quit()
    if error:
        raise RuntimeError(f"the page did not save: {error}")
    for i in range(n):  # what was measured is real work: check the files
        info = store.info(i)
        if len(info["grasps"]) != 2 or len(info["rejected"]) != 1:
            raise RuntimeError(f"frame {info['name']}: expected 2 grasps and 1 rejected "
                               f"suggestion, got {len(info['grasps'])} and "
                               f"{len(info['rejected'])}")
    think_total = think_s * (ACTIONS_PER_FRAME * n - 1)
    tool = sum(sum(v) for v in times.values())
    return {"frames": n, "think_s": think_s, "total_s": total,
            "frames_per_min": 60 * n / total, "tool_s": tool, "tool_s_per_frame": tool / n,
            "script_s": total - think_total - tool,
            "wait_s_max": max(max(v) for v in times.values() if v),
            "action_s": {k: statistics.median(v) for k, v in times.items() if v}}


def bench_label(frames_dir: str | os.PathLike | None = None,
                samples: str | os.PathLike | None = None, n: int = 10,
                think_s: float = 1.5, weights: str | None = None, predictor: Any = None,
                progress: Callable[[str], None] | None = None
                ) -> tuple[list[dict[str, Any]], str]:
    """Both passes (human-paced with ``think_s``, then machine-only) on copies of
    ``frames_dir`` (default: ``n`` frames made from the samples' tabletop scene)."""
    from egagrasp.bench.report import describe_machine
    from egagrasp.models.hub import DEFAULT_WEIGHTS

    weights = weights or DEFAULT_WEIGHTS
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    import torch

    gpu = "" if torch.cuda.is_available() else ", no GPU"
    if predictor is None:
        from egagrasp.pipeline.factories import load_predictor

        predictor = load_predictor(weights)
    rows = []
    with tempfile.TemporaryDirectory(prefix="egagrasp-bench-label-") as tmp:
        src = Path(tmp) / "frames"
        if frames_dir is None:
            base = Path(samples or os.environ.get("EGAGRASP_SAMPLES", "../shared/data"))
            make_frames(base / "scenes" / "tabletop_rgbd", src, n)
            what = f"{n} frames of 1280×720 made from `scenes/tabletop_rgbd` (shifted, mirrored)"
        else:
            shutil.copytree(frames_dir, src, ignore=shutil.ignore_patterns(
                "*_grasps.txt", "*_labels.json"))
            what = f"the frames of {frames_dir} (labels removed in the copy)"
        for k, think in enumerate((think_s, 0.0) if think_s > 0 else (0.0,)):
            if progress:
                progress(f"labelling pass, think time {think} s per action …")
            copy = Path(tmp) / f"pass-{k}"
            shutil.copytree(src, copy)
            rows.append(run_session(copy, predictor, think_s=think, frames=n))
    lines = [
        "## Labelling speed (`egagrasp bench label`)",
        "",
        f"Machine: {describe_machine()}{gpu}; 1-min load average at start {load:.2f}; "
        f"headless Chromium through WebDriver, window {WINDOW[0]}×{WINDOW[1]}.",
        "",
        f"A real `egagrasp label` (suggestions: {weights}, top 5, on the CPU) on {what}. Per "
        "frame the script looks at the suggestions, accepts the best (`a`), rejects the next "
        "(`r`), draws one grasp with three clicks and goes on (`n`): 7 actions, each after "
        "the think time and followed by a wait until the page is idle (frame and "
        "suggestions shown, change saved). Tool time = the actions and those waits (what a "
        "labeller waits for); script time = the script's own look-ups of where to click "
        "(neither think nor tool time). The files are checked afterwards (2 grasps + 1 "
        "rejected suggestion per frame).",
        "",
        "| think time per action | frames | total s | frames / min | tool s per frame | "
        "script s per frame | longest wait s |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {r['think_s']:g} s | {r['frames']} | {r['total_s']:.1f} | "
                     f"{r['frames_per_min']:.1f} | {r['tool_s_per_frame']:.2f} | "
                     f"{r['script_s'] / r['frames']:.2f} | {r['wait_s_max']:.2f} |")
    lines += [
        "",
        "Median ms from a key or click until the page is idle again (the WebDriver call "
        "included; `n`: the next frame shown with its suggestions; open: the first page load):",
        "",
        "| think time per action | open | " + " | ".join(f"`{a}`" if len(a) == 1 else a
                                                      for a in ACTIONS) + " |",
        "|---:|" + "---:|" * (len(ACTIONS) + 1),
    ]
    for r in rows:
        lines.append(f"| {r['think_s']:g} s | " + " | ".join(
            f"{1000 * r['action_s'][k]:.0f}" if k in r["action_s"] else "–"
            for k in ("open", *ACTIONS)) + " |")
    return rows, "\n".join(lines)
