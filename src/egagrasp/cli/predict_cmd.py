"""``egagrasp predict``: ranked grasps of one camera frame, in pixels and in camera metres.

    egagrasp predict --rgb color.png --depth depth.png --camera camera.json [--weights W]
        [--backend torch|onnxruntime] [--top-k K] [--out fig.png] [--json]

Thin: :func:`egagrasp.models.open_model` → :class:`~egagrasp.engine.predict.Predictor` on the
files read by :func:`~egagrasp.engine.predict.read_frame`.  With intrinsics (``--camera``) and
depth the ranked grasps go through :class:`~egagrasp.pipeline.planner.GraspPlanner` (depth at
the grasp centre → ``p_camera``, metric width), the planner behind ``egagrasp run`` and
``egagrasp serve``, so all three print the same grasps — and the same "no object above the
support" for a frame where nothing stands on the table.  The files are checked as ``serve``
checks a request (:mod:`egagrasp.data.checks`): 8-bit or millimetre depth, a depth without a
valid pixel and intrinsics that do not fit the image are refused, naming the file.

The ``--weights/--model/--model-option/--backend`` options every command that runs a network
shares are in :mod:`egagrasp.cli.weights_options` (re-exported here for older imports).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from egagrasp.cli.weights_options import add_weights_arguments, open_weights  # noqa: F401


def backend_name(predictor: Any) -> str:
    """The runtime that runs ``predictor``'s network: its backend's ``name``
    (``onnxruntime`` for an ``.onnx`` file, whatever ``--backend`` said) or ``torch``."""
    backend = predictor.backend
    name = getattr(backend, "name", None)
    if isinstance(name, str):
        return name
    from egagrasp.engine.predict import TorchBackend

    return "torch" if isinstance(backend, TorchBackend) else type(backend).__name__


def weights_label(spec: Any) -> str:
    """The weights that ran, for figure titles: a packaged name as it is (``eganet-s-sim``),
    a file by its name (``best.pt``)."""
    from pathlib import Path

    from egagrasp.models.hub import PACKAGED

    s = str(spec)
    return s if s in PACKAGED else Path(s).name


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "predict", help="ranked grasps of one RGB-D frame (pixels; camera metres with "
        "--camera)",
        description="Run a grasp network on one camera frame and print its ranked grasps: "
        "pixel centre, angle, opening and score, and with --camera the grasp centre in the "
        "camera frame (m, OpenCV axes: x right, y down, z forward) and the metric opening.")
    p.add_argument("--rgb", help="colour image (PNG/JPEG)")
    p.add_argument("--depth", help="depth image: float TIFF (m) or uint16 PNG (mm, or units "
                   "of camera.json's depth_scale)")
    p.add_argument("--camera", help="camera.json: fx, fy, cx, cy (px), optional width, height, "
                   "depth_scale")
    add_weights_arguments(p)
    p.add_argument("--workspace", default=None, metavar="BOX|m:BOX|MASK",
                   help="search only here: a pixel box x0,y0,x1,y1 of the image, a box in "
                        "metres m:x0,y0,x1,y1 (camera frame: x right, y down, at the "
                        "measured depth; needs --depth and --camera) or a mask image "
                        "(non-zero = allowed); default the whole frame")

    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--top-k", type=int, default=5, help="ranked grasps to report (default 5)")
    p.add_argument("--threshold", type=float, default=None,
                   help="minimum quality of a peak (default: post-processing's 0.2)")
    p.add_argument("--out", default=None, help="also draw the prediction into this PNG")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object with a ranked 'grasps' list (angle in rad)")
    p.set_defaults(func=run)


def workspace_mask(spec: str | None, shape: tuple[int, int], depth: Any = None,
                   camera: dict | None = None) -> Any:
    """``--workspace``: a pixel box ``x0,y0,x1,y1``, a metric box ``m:x0,y0,x1,y1`` (camera
    frame, metres: the pixels whose deprojected point lies in it) or a mask image → H×W bool
    (None = all)."""
    if spec is None:
        return None
    import numpy as np

    if spec.startswith("m:"):
        try:
            x0, y0, x1, y1 = (float(v) for v in spec[2:].split(","))
        except ValueError:
            raise ValueError(f"--workspace {spec!r}: a metric box is m:x0,y0,x1,y1 (metres)") \
                from None
        if not (x1 > x0 and y1 > y0) or not np.isfinite([x0, y0, x1, y1]).all():
            raise ValueError(f"--workspace {spec!r}: need x1 > x0 and y1 > y0")
        if depth is None or camera is None:
            raise ValueError("--workspace m:… needs --depth and --camera (the pixels' 3-D "
                             "points)")
        from egagrasp.camera import CameraIntrinsics, deproject

        h, w = shape
        v, u = np.mgrid[0:h, 0:w]
        p = deproject(u, v, depth, CameraIntrinsics.from_dict({"width": w, "height": h,
                                                               **camera}))
        with np.errstate(invalid="ignore"):
            mask = (p[..., 0] >= x0) & (p[..., 0] <= x1) & (p[..., 1] >= y0) & \
                (p[..., 1] <= y1)
        if not mask.any():
            raise ValueError(f"--workspace {spec}: no pixel of the frame lies in that box")
        return mask

    parts = spec.split(",")
    if len(parts) == 4:
        try:
            x0, y0, x1, y1 = (float(v) for v in parts)
        except ValueError:
            raise ValueError(f"--workspace {spec!r}: a box is four numbers x0,y0,x1,y1") from None
        from egagrasp.topdown import Workspace

        return Workspace(box_px=(x0, y0, x1, y1)).source_mask(shape)
    import cv2

    m = cv2.imread(spec, cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise ValueError(f"--workspace {spec}: neither a box x0,y0,x1,y1 nor a readable "
                         "mask image")
    if m.shape != tuple(shape):
        raise ValueError(f"--workspace mask {spec} is {m.shape[1]}×{m.shape[0]} but the frame "
                         f"is {shape[1]}×{shape[0]}")
    return np.asarray(m > 0)


def predict_frame(predictor: Any, rgb: Any, depth: Any, camera: dict | None,
                  top_k: int, workspace: Any = None) -> tuple[Any, dict[str, Any]]:
    """(prediction, JSON-ready dict) of one frame: through the planner when ``camera`` and
    ``depth`` are given (``p_camera``, ``width_m``), else pixels only (those keys None)."""
    if camera is not None and depth is not None:
        from egagrasp.camera import CameraIntrinsics
        from egagrasp.hardware.protocols import Frame
        from egagrasp.pipeline.planner import GraspPlanner

        h, w = depth.shape[:2]
        intrinsics = CameraIntrinsics.from_dict({"width": w, "height": h, **camera})
        plan = GraspPlanner(predictor, intrinsics, top_k=top_k, approach="camera",
                            workspace_mask=workspace).plan(Frame(rgb, depth, intrinsics))
        return plan.prediction, plan.to_dict()
    pred = predictor.predict(rgb, depth, top_k=top_k)
    grasps = [{"rank": i, "score": round(float(s), 5),
               "pixel": [round(float(g[0]), 2), round(float(g[1]), 2)],
               "angle": round(float(g[2]), 5), "opening_px": round(float(g[3]), 2),
               "jaw_px": round(float(g[4]), 2), "p_camera": None, "width_m": None}
              for i, (g, s) in enumerate(zip(pred.grasps, pred.scores, strict=True))]
    w = pred.window
    return pred, {
        "grasps": grasps, "dropped": [], "calibrated": False,
        "window": {"x0": w.x0, "y0": w.y0, "size": w.size, "output": w.output},
        "timing_ms": {"preprocess": round(pred.ms_preprocess, 1),
                      "network": round(pred.ms_network, 1),
                      "postprocess": round(pred.ms_postprocess, 1),
                      "total": round(pred.ms_total, 1)}}


def no_grasp_reason(out: dict[str, Any]) -> str:
    """Why :func:`predict_frame`'s answer ``out`` holds no grasp, in one line
    (:func:`egagrasp.plan.no_grasp_reason`, the planner's own wording)."""
    from egagrasp.plan import no_grasp_reason as reason

    return reason(out)


def describe(g: dict[str, Any]) -> str:
    """One line of a grasp dict of :func:`predict_frame`."""
    u, v = g["pixel"]
    text = (f"u={u:.1f} v={v:.1f} px, angle {math.degrees(g['angle']):.1f}°, opening "
            f"{g['opening_px']:.1f} px, score {g['score']:.3f}")
    if g.get("p_camera") is not None:
        x, y, z = g["p_camera"]
        text += (f"; p_camera = ({x:+.3f}, {y:+.3f}, {z:.3f}) m, opening "
                 f"{100 * g['width_m']:.1f} cm")
    return text


def run(args: argparse.Namespace) -> int:
    from egagrasp.engine.predict import Predictor, read_frame

    if args.rgb is None and args.depth is None:
        raise ValueError("nothing to predict on: give --rgb and/or --depth (and --camera for "
                         "camera coordinates)")
    if args.top_k < 1:
        raise ValueError(f"--top-k must be at least 1, got {args.top_k}")
    # read_frame refuses what every entry point refuses (egagrasp.data.checks): 8-bit or
    # millimetre depth, no valid depth pixel, intrinsics implausible for the image
    rgb, depth, camera = read_frame(args.rgb, args.depth, args.camera)
    model = open_weights(args)
    post = {} if args.threshold is None else {"threshold": float(args.threshold)}
    predictor = Predictor(model, device=args.device, postprocess=post)
    predictor.warmup()  # so the printed network time is that of a warm network
    shape = (rgb if rgb is not None else depth).shape[:2]
    pred, out = predict_frame(predictor, rgb, depth, camera, args.top_k,
                              workspace_mask(args.workspace, shape, depth, camera))
    backend = backend_name(predictor)
    if args.out:
        from egagrasp import viz

        viz.plot_prediction(rgb, depth, pred, path=args.out, n_grasps=args.top_k,
                            title=f"{weights_label(args.weights)} ({backend}): "
                            f"{args.rgb or args.depth}", fx=(camera or {}).get("fx"))
    shape = (rgb if rgb is not None else depth).shape
    out = {"weights": str(args.weights), "backend": backend,
           "image_size": [int(shape[1]), int(shape[0])], **out, "figure": args.out}
    if (out.get("table") or {}).get("warning"):
        print(f"warning: {out['table']['warning']}", file=sys.stderr)
    if args.json:
        print(json.dumps(out))
        return 0
    if not out["grasps"]:
        print(f"no grasp: {no_grasp_reason(out)}")
    for g in out["grasps"]:
        print(f"{g['rank'] + 1}. {describe(g)}")
    if camera is None:
        print("(give --camera camera.json for camera coordinates)")
    table = out.get("table")
    if table:
        print(f"table (fitted): {100 * table['distance_m']:.1f} cm from the camera, which "
              f"is tilted {table['tilt_deg']:.1f}° from looking straight down on it")
    t = out["timing_ms"]
    print(f"time: {t['preprocess']:.1f} ms preprocessing, {t['network']:.1f} ms network "
          f"({backend}), {t['postprocess']:.1f} ms post-processing")
    if args.out:
        print(f"wrote {args.out}")
    return 0
