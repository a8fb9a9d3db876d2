"""``egagrasp capture``: frames of a camera into a frame folder (:mod:`egagrasp.data.frames`).

    egagrasp capture --camera realsense --out frames/ --count 20 --every 3
    egagrasp capture --camera replay:../shared/data/scenes/tabletop_rgbd --out work/tabletop
    egagrasp capture --camera sim --sim-kinds everyday --out sim-frames --count 30

The folder is what ``egagrasp label``, ``predict`` (``--rgb/--depth/--camera``), ``run
--camera replay:DIR`` and ``train --dataset folder`` read.  Frames are numbered after the
highest one already there, so capturing again adds to a folder.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any


def add_parser(sub: argparse._SubParsersAction) -> None:
    from egagrasp.cli.run_cmd import CAMERAS, add_sim_cell_arguments

    p = sub.add_parser(
        "capture", help="write camera frames into a folder for labelling and fine-tuning",
        description="Capture RGB-D frames (RGB PNG, 16-bit depth PNG in depth_scale units, "
        "camera.json with the intrinsics) into a frame folder that label, predict, run "
        "--camera replay:DIR and train --dataset folder read. See docs/training.md.")
    p.add_argument("--camera", required=True, help=CAMERAS)
    p.add_argument("--out", required=True, help="frame folder (created; frames are added)")
    p.add_argument("--count", type=int, default=None,
                   help="frames to write (default 1, or until Ctrl-C with --every)")
    p.add_argument("--every", type=float, default=None, metavar="S",
                   help="seconds between frames (default: as fast as the camera gives them)")
    p.add_argument("--depth-scale", type=float, default=0.001,
                   help="metres per unit of the 16-bit depth PNG (default 0.001: mm)")
    p.add_argument("--resolution", default="1280x720", help="RealSense colour WxH")
    p.add_argument("--fps", type=int, default=30, help="RealSense frame rate")
    add_sim_cell_arguments(p)
    p.add_argument("--json", action="store_true", help="print the written frames as JSON")
    p.set_defaults(func=run)


def capture(camera: Any, out: str, count: int | None, every: float | None = None,
            depth_scale: float = 0.001, before_frame: Any = None,
            progress: Any = None) -> list[Any]:
    """Read ``count`` frames (None: until Ctrl-C) from ``camera`` into the frame folder
    ``out``, one every ``every`` seconds; ``before_frame()`` runs before each read (the
    simulator builds a new scene).  Returns the written :class:`FrameFiles`."""
    from egagrasp.data.frames import write_frame

    written: list[Any] = []
    t_next = time.monotonic()
    try:
        while count is None or len(written) < count:
            if every:
                time.sleep(max(0.0, t_next - time.monotonic()))
                t_next = max(t_next + every, time.monotonic())
            if before_frame is not None:
                before_frame()
            frame = camera.read()
            ff = write_frame(out, frame.rgb, frame.depth, frame.intrinsics,
                             depth_scale=depth_scale)
            written.append(ff)
            if progress is not None:
                progress(ff, frame)
    except KeyboardInterrupt:
        if count is not None:
            print(f"interrupted after {len(written)} of {count} frame(s)", file=sys.stderr)
    except StopIteration:  # a replay folder without looping ran out of frames
        pass
    return written


def table_check(frame: Any) -> dict[str, Any]:
    """The fitted table of ``frame`` as the camera sees it (``distance_m``, ``tilt_deg``)
    and, where its tilt is outside what the packaged default was trained on, a ``warning``;
    ``{"error": …}`` where no table can be fitted."""
    from egagrasp.models.hub import DEFAULT_WEIGHTS, TRAINED_VIEWS
    from egagrasp.topdown import fit_table, table_summary

    try:
        plane = fit_table(frame.depth, frame.intrinsics)
    except ValueError as exc:
        return {"distance_m": None, "tilt_deg": None, "error": str(exc)}
    table = table_summary(plane, TRAINED_VIEWS[DEFAULT_WEIGHTS])
    if table["warning"]:
        table["warning"] = f"{DEFAULT_WEIGHTS} (the default): {table['warning']}"
    return table


def run(args: Any) -> int:
    import json

    from egagrasp.cli.run_cmd import open_camera, open_sim_cell

    if args.count is not None and args.count < 1:
        raise ValueError(f"--count must be ≥ 1, got {args.count}")
    if args.every is not None and not args.every >= 0:
        raise ValueError(f"--every must be ≥ 0 seconds, got {args.every}")
    if not 1e-6 <= args.depth_scale <= 0.1:
        raise ValueError(f"--depth-scale must be metres per unit in [1e-6, 0.1], got "
                         f"{args.depth_scale}")
    count = args.count if args.count is not None else (None if args.every else 1)
    kind = args.camera.partition(":")[0]
    cell = open_sim_cell(args) if kind == "sim" else None
    camera = None
    try:
        camera = open_camera(args.camera, args, {}, cell)
        if kind == "replay":
            camera.loop = False
            if count is None or count > len(camera):
                count = len(camera) if count is None else count
        before = None
        if cell is not None:  # every simulated frame is a new scene of the cell's objects
            first = [True]

            def before() -> None:
                if not first[0]:
                    cell.new_scene()
                first[0] = False

        table: dict[str, Any] = {}

        def report(ff: Any, frame: Any) -> None:
            first = not table
            if first:  # where is the table: a set-up check on the first frame
                table.update(table_check(frame))
                if table.get("warning"):
                    print(f"warning: {table['warning']}", file=sys.stderr, flush=True)
            if not args.json:
                lo, hi = frame.depth_range()
                line = (f"{ff.folder / ff.prefix}: {frame.intrinsics.width}×"
                        f"{frame.intrinsics.height}, depth {lo:.3f}–{hi:.3f} m")
                if first and table.get("tilt_deg") is not None:
                    line += (f"; table (fitted) {100 * table['distance_m']:.1f} cm away, "
                             f"camera tilted {table['tilt_deg']:.1f}°")
                print(line, flush=True)

        written = capture(camera, args.out, count, args.every, args.depth_scale, before,
                          report)
    finally:
        for thing in (camera, cell):
            if thing is not None:
                thing.close()
    if args.json:
        print(json.dumps({"out": str(args.out), "frames": [f.prefix for f in written],
                          "table": table or None}, indent=1))
    else:
        print(f"wrote {len(written)} frame(s) to {args.out}; label them with: egagrasp label "
              f"{args.out}")
    return 0 if written else 1
