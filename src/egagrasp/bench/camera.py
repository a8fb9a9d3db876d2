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


def bench_camera(samples: str | Path, weights: str | None = None, repeats: int = 3,
                 model: Any = None) -> tuple[list[dict[str, Any]], str]:
    """Rows (one per frame) and the markdown section of ``egagrasp bench camera``
    (``model``: the opened ``weights``, when the caller has it)."""
    from egagrasp import models
    from egagrasp.bench.report import describe_machine
    from egagrasp.engine.predict import Predictor
    from egagrasp.models.hub import DEFAULT_WEIGHTS
    from egagrasp.topdown import fit_table, topdown_view

    weights = weights or DEFAULT_WEIGHTS
    net = model if model is not None else models.open_model(weights, log=None)
    prep = net.preprocessing
    if prep.view != "topdown":
        raise ValueError(f"{weights} is not a camera-aware (topdown) model")
    predictor = Predictor(net)
    rows = []
    for label, rgb, depth, k, is_range in _frames(Path(samples)):
        rgb_in = rgb if "rgb" in prep.channels else None
        view = topdown_view(depth, k, rgb_in, prep.resolution, is_range, ground=prep.ground)
        times_view, times_pred, times_table, parts = [], [], [], []
        predictor.predict(rgb_in, depth, top_k=5, camera=k, depth_is_range=is_range)  # warm
        for _ in range(max(1, repeats)):
            t = time.perf_counter()
            fit_table(depth, k, is_range)  # capture's set-up check (plane only, no view)
            times_table.append(1000 * (time.perf_counter() - t))
            t = time.perf_counter()
            topdown_view(depth, k, rgb_in, prep.resolution, is_range, ground=prep.ground)
            times_view.append(1000 * (time.perf_counter() - t))
            p = predictor.predict(rgb_in, depth, top_k=5, camera=k, depth_is_range=is_range)
            times_pred.append(p.ms_total)
            parts.append((p.ms_preprocess, p.ms_network, p.ms_postprocess))
        med = [statistics.median(x) for x in zip(*parts, strict=True)]
        rows.append({"frame": label, "source": f"{k.width}×{k.height}",
                     "view": f"{view.shape[1]}×{view.shape[0]}",
                     "tilt_deg": round(view.plane.tilt_deg, 1),
                     "distance_m": round(view.plane.distance, 3),
                     "ms_table": round(statistics.median(times_table), 1),
                     "ms_view": round(statistics.median(times_view), 1),
                     "ms_predict": round(statistics.median(times_pred), 1),
                     "ms_preprocess": round(med[0], 1), "ms_network": round(med[1], 1),
                     "ms_postprocess": round(med[2], 1)})
    md = [f"Machine: {describe_machine()}.  Weights `{weights}` (PyTorch, optimized), median "
          f"of {repeats} runs after a warm-up; *view* = deproject + plane fit + splat + fill, "
          "*predict* = view + network on the whole view + grasps back to the frame; "
          "*table check* = `capture`'s plane fit alone (`topdown.fit_table`).", "",
          "| frame | source | view | table tilt / distance | table check (ms) | view (ms) | "
          "predict (ms): prep + network + post |", "|---|---|---|---|---:|---:|---|"]
    for r in rows:
        md.append(f"| {r['frame']} | {r['source']} | {r['view']} | {r['tilt_deg']}° / "
                  f"{r['distance_m']} m | {r['ms_table']} | {r['ms_view']} | "
                  f"**{r['ms_predict']}**: "
                  f"{r['ms_preprocess']} + {r['ms_network']} + {r['ms_postprocess']} |")
    return rows, "\n".join(md)
