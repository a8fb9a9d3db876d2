"""The camera-aware path on real frames: how long building the metric top-down view takes and
how long a whole prediction takes, for the shared sample frames of three cameras.

``egagrasp bench camera`` (median of ``repeats`` runs after one warm-up; the default weights).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any


def _frames(samples: Path) -> list[tuple[str, Any, Any, Any, bool]]:
    """(label, rgb, depth, intrinsics, depth_is_range) of one frame per camera."""
    from egagrasp.camera import CameraIntrinsics
    from egagrasp.data import io
    from egagrasp.data.cornell import CornellDataset
    from egagrasp.data.jacquard import JacquardDataset
    from egagrasp.engine.predict import read_frame

    d = samples / "scenes" / "tabletop_rgbd"
    rgb, depth, cam = read_frame(d / "color.png", d / "depth.png", d / "camera.json")
    out = [("tabletop, RealSense-class 1280×720", rgb, depth, CameraIntrinsics.from_dict(cam),
            False)]
    c = samples / "cornell" / "01"
    out.append(("Cornell pcd0100, Kinect 640×480 (range)", io.read_rgb(c / "pcd0100r.png"),
                io.read_depth(c / "pcd0100d.tiff"),
                CameraIntrinsics.from_dict(CornellDataset.default_camera), True))
    j = sorted((samples / "jacquard").glob("*/*_perfect_depth.tiff"))[0]
    out.append((f"Jacquard {j.parent.name[:8]}…, render 1024²",
                io.read_rgb(str(j).replace("perfect_depth.tiff", "RGB.png")), io.read_depth(j),
                CameraIntrinsics.from_dict(JacquardDataset.default_camera), False))
    return out


def _median(xs: list[float]) -> float:
    return round(statistics.median(xs), 1)


def _time_kept(t: dict[str, list[float]], build: Any, predictor: Any, kept: Any,
               rgb: Any, depth: Any, k: Any, is_range: bool) -> None:
    """Time the view and the prediction of a frame whose plane ``kept`` holds (appended to
    ``t["view_kept"]``, ``t["predict_kept"]``, ms)."""
    prep = predictor.preprocessing
    t0 = time.perf_counter()
    build(depth, k, rgb, prep.resolution, is_range, ground=prep.ground, table=kept)
    t["view_kept"].append(1000 * (time.perf_counter() - t0))
    p = predictor.predict(rgb, depth, top_k=5, camera=k, depth_is_range=is_range, table=kept)
    t["predict_kept"].append(p.ms_total)


def bench_camera(samples: str | Path, weights: str | None = None, repeats: int = 3,
                 model: Any = None) -> tuple[list[dict[str, Any]], str]:
    """Rows (one per frame) and the markdown section of ``egagrasp bench camera``
    (``model``: the opened ``weights``, when the caller has it).

    Every figure is measured for the current view (:mod:`egagrasp.topdown`) and for the
    frozen copy of the view before issue 26 (:mod:`egagrasp.bench.topdown_reference`) in the
    same run, interleaved (the order alternating between repeats), so their ratio holds on a
    busy machine too; the old predict is the same predictor with the old view patched in.
    The new view and predict are also timed with the frame's plane kept
    (:class:`egagrasp.topdown.PlaneCache`, as the planner of a fixed camera does: the cheap
    check instead of the fit), alternating before and after the fitted ones."""
    from egagrasp import models, topdown
    from egagrasp.bench import topdown_reference as old
    from egagrasp.bench.report import describe_machine
    from egagrasp.engine.predict import Predictor
    from egagrasp.models.hub import DEFAULT_WEIGHTS

    weights = weights or DEFAULT_WEIGHTS
    net = model if model is not None else models.open_model(weights, log=None)
    prep = net.preprocessing
    if prep.view != "topdown":
        raise ValueError(f"{weights} is not a camera-aware (topdown) model")
    predictor = Predictor(net)
    new_view = topdown.topdown_view
    # a fixed camera's planner keeps the plane (topdown.PlaneCache): each frame is timed
    # again with the plane fitted to it kept, i.e. only the cheap check instead of the fit
    kept = topdown.PlaneCache()
    impls = {"old": (old.fit_table, old.topdown_view), "new": (topdown.fit_table, new_view)}
    rows = []
    try:
        for label, rgb, depth, k, is_range in _frames(Path(samples)):
            rgb_in = rgb if "rgb" in prep.channels else None
            view = new_view(depth, k, rgb_in, prep.resolution, is_range, ground=prep.ground)
            t: dict[str, list[float]] = {f"{w}_{v}": [] for w in ("table", "view", "predict")
                                         for v in impls}
            t.update(view_kept=[], predict_kept=[])
            kept.clear()
            new_view(depth, k, rgb_in, prep.resolution, is_range, ground=prep.ground,
                     table=kept)  # fits and keeps this frame's plane
            parts = []
            for which in impls:  # warm both
                topdown.topdown_view = impls[which][1]
                predictor.predict(rgb_in, depth, top_k=5, camera=k, depth_is_range=is_range)
            for i in range(max(1, repeats)):
                for which in (("old", "new") if i % 2 == 0 else ("new", "old")):
                    if which == "new" and i % 2:  # kept before or after fitted, alternating
                        _time_kept(t, new_view, predictor, kept, rgb_in, depth, k, is_range)
                    fit, build = impls[which]
                    t0 = time.perf_counter()
                    fit(depth, k, is_range)  # capture's set-up check (plane only, no view)
                    t1 = time.perf_counter()
                    build(depth, k, rgb_in, prep.resolution, is_range, ground=prep.ground)
                    t2 = time.perf_counter()
                    t[f"table_{which}"].append(1000 * (t1 - t0))
                    t[f"view_{which}"].append(1000 * (t2 - t1))
                    topdown.topdown_view = build
                    p = predictor.predict(rgb_in, depth, top_k=5, camera=k,
                                          depth_is_range=is_range)
                    t[f"predict_{which}"].append(p.ms_total)
                    if which == "new":
                        parts.append((p.ms_preprocess, p.ms_network, p.ms_postprocess))
                    topdown.topdown_view = new_view
                    if which == "new" and not i % 2:
                        _time_kept(t, new_view, predictor, kept, rgb_in, depth, k, is_range)
            if kept.last.get("plane") != "kept":
                raise RuntimeError(f"{label}: the kept plane failed its own frame's check "
                                   f"({kept.last.get('why')})")
            med = [statistics.median(x) for x in zip(*parts, strict=True)]
            row = {"frame": label, "source": f"{k.width}×{k.height}",
                   "view": f"{view.shape[1]}×{view.shape[0]}",
                   "tilt_deg": round(view.plane.tilt_deg, 1),
                   "distance_m": round(view.plane.distance, 3)}
            for key, xs in t.items():
                row[f"ms_{key}"] = _median(xs)
            for key in ("table", "view", "predict"):
                row[f"ms_{key}"] = row[f"ms_{key}_new"]  # the current figures
                row[f"ratio_{key}"] = round(statistics.median(t[f"{key}_new"])
                                            / statistics.median(t[f"{key}_old"]), 3)
            row.update({"ms_preprocess": round(med[0], 1), "ms_network": round(med[1], 1),
                        "ms_postprocess": round(med[2], 1)})
            rows.append(row)
    finally:
        topdown.topdown_view = new_view
    md = [f"Machine: {describe_machine()}.  Weights `{weights}` (PyTorch, optimized), median "
          f"of {repeats} runs after a warm-up; *view* = deproject + plane fit + splat + fill, "
          "*predict* = view + network on the whole view + grasps back to the frame; "
          "*table check* = `capture`'s plane fit alone (`topdown.fit_table`).  *old* = the "
          "view before issue 26 (`egagrasp.bench.topdown_reference`, kept as the reference), "
          "*new* = `egagrasp.topdown`, measured in the same run, interleaved; new/old = the "
          "ratio of the medians.  *plane kept* = the new view and predict of the same "
          "frame with its plane kept (`topdown.PlaneCache`, what `run` and `serve` do for "
          "a fixed camera: the cheap check of the kept plane instead of the fit), measured "
          "in the same run.", "",
          "| frame | source | view | table tilt / distance | table check old → new (ms) | "
          "view old → new (ms) | view new/old | view new, plane fitted → kept (ms) | "
          "predict old → new (ms) | predict new, plane kept (ms) | new predict: "
          "prep + network + post |", "|---|---|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        md.append(f"| {r['frame']} | {r['source']} | {r['view']} | {r['tilt_deg']}° / "
                  f"{r['distance_m']} m | {r['ms_table_old']} → {r['ms_table_new']} | "
                  f"{r['ms_view_old']} → **{r['ms_view_new']}** | {r['ratio_view']:.3f} | "
                  f"{r['ms_view_new']} → **{r['ms_view_kept']}** | "
                  f"{r['ms_predict_old']} → **{r['ms_predict_new']}** | "
                  f"**{r['ms_predict_kept']}** | "
                  f"{r['ms_preprocess']} + {r['ms_network']} + {r['ms_postprocess']} |")
    return rows, "\n".join(md)
