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
from pathlib import Path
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


#: a camera that gives this many unusable frames in a row is broken: capture stops
MAX_SKIPPED_IN_A_ROW = 30


def capture(camera: Any, out: str, count: int | None, every: float | None = None,
            depth_scale: float = 0.001, before_frame: Any = None,
            progress: Any = None, skipped: Any = None) -> list[Any]:
    """Read ``count`` frames (None: until Ctrl-C) from ``camera`` into the frame folder
    ``out``, one every ``every`` seconds; ``before_frame()`` runs before each read (the
    simulator builds a new scene).  Returns the written :class:`FrameFiles`.

    A frame the shared checks refuse (:mod:`egagrasp.data.checks`: no valid depth pixel,
    millimetre or 8-bit depth, implausible intrinsics; a replay file that cannot be read) is
    not written: one line on stderr names it and why, and ``skipped`` (a Counter, if given)
    counts it by reason.  :data:`MAX_SKIPPED_IN_A_ROW` refusals in a row stop the capture
    (ValueError), as does depth that 16-bit units of ``depth_scale`` cannot hold."""
    from collections import Counter

    from egagrasp.data import checks
    from egagrasp.data.frames import write_frame
    from egagrasp.errors import DatasetError

    written: list[Any] = []
    skipped = Counter() if skipped is None else skipped
    in_a_row = 0
    t_next = time.monotonic()
    try:
        while count is None or len(written) < count:
            if every:
                time.sleep(max(0.0, t_next - time.monotonic()))
                t_next = max(t_next + every, time.monotonic())
            if before_frame is not None:
                before_frame()
            try:
                frame = camera.read()
                source = frame.meta.get("depth_source") or frame.meta.get("source") or \
                    "the camera"
                checks.check_frame(frame.rgb, frame.depth, frame.intrinsics,
                                   rgb_name=f"colour of {source}",
                                   depth_name=f"depth of {source}",
                                   camera_name=f"intrinsics of {source}")
            except DatasetError as exc:  # read_frame (replay) and the checks say which file
                skipped[getattr(exc, "reason", "unreadable_file")] += 1
                in_a_row += 1
                print(f"skipped a frame: {exc}", file=sys.stderr, flush=True)
                if in_a_row >= MAX_SKIPPED_IN_A_ROW:
                    raise ValueError(f"{in_a_row} frames in a row could not be used (the last: "
                                     f"{exc}): is the camera working?") from None
                continue
            in_a_row = 0
            _check_depth_units(frame.depth, depth_scale, source)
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


def _check_depth_units(depth: Any, depth_scale: float, source: str) -> None:
    """ValueError when 16-bit units of ``depth_scale`` cannot hold the frame's readings
    (written as holes: more than 1 % of them would be lost)."""
    import numpy as np

    top = 65535 * depth_scale
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0)
        lost = int((valid & (depth > top)).sum())
    if lost > 0.01 * max(int(valid.sum()), 1):
        raise ValueError(f"depth of {source} reaches {float(np.nanmax(depth)):.3f} m but 16-bit "
                         f"units of --depth-scale {depth_scale:g} hold at most {top:.3f} m: "
                         f"{lost} of {int(valid.sum())} readings would be written as holes "
                         "(use a larger --depth-scale, e.g. 0.001 for millimetres)")


def check_out(out: str | Path) -> Path:
    """``--out`` as a frame folder that frames can be added to, checked before anything is
    written: ValueError when it (or a folder above it) is a file, or when it holds a
    directory (or anything but a file) under a name capture writes (``camera.json``,
    ``frame_NNNNNN_RGB.png`` …: :data:`egagrasp.data.frames.WRITTEN_NAME`).  Nothing is
    created here."""
    from egagrasp.data.frames import WRITTEN_NAME

    out = Path(out)
    for p in (out, *out.parents):
        if p.is_dir():
            break
        if p.exists() or p.is_symlink():
            where = "--out " if p == out else "a folder above --out: "
            what = ("a file" if p.is_file() else "a broken link" if not p.exists() else
                    "not a regular file")
            raise ValueError(f"{where}{p} is {what}, not a folder")
    if out.is_dir():
        for entry in sorted(out.iterdir()):
            if WRITTEN_NAME.match(entry.name) and not entry.is_file():
                kind = "a directory" if entry.is_dir() else "not a regular file"
                raise ValueError(f"--out {out}: {entry} is {kind}, where capture writes a "
                                 "frame file of that name; move it away or use another --out")
    return out


def frames_before(out: str | Path) -> int:
    """The number the next frame of ``out`` gets (``frame_NNNNNN`` after the highest one):
    where a simulated capture continues its scenes."""
    from egagrasp.data.frames import next_index

    return next_index(out)


def continue_scenes(cell: Any, start: int, seed: int) -> None:
    """Make the simulated ``cell`` show scene ``start`` of its seed next (scene index =
    frame number), with its own noise stream: capturing again into a folder adds new scenes
    instead of copies of the first frames."""
    import numpy as np

    if start > 0:
        cell.index = start
        cell.rng = np.random.default_rng([seed, start])
        cell.new_scene()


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
    check_out(args.out)  # before a camera opens or anything is written
    kind = args.camera.partition(":")[0]
    cell = open_sim_cell(args) if kind == "sim" else None
    if cell is not None:
        continue_scenes(cell, frames_before(args.out), args.seed)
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

        from collections import Counter

        skipped: Counter = Counter()  # frames the shared checks refused, by reason
        written = capture(camera, args.out, count, args.every, args.depth_scale, before,
                          report, skipped)
    finally:
        for thing in (camera, cell):
            if thing is not None:
                thing.close()
    if args.json:
        print(json.dumps({"out": str(args.out), "frames": [f.prefix for f in written],
                          "table": table or None, "skipped": dict(skipped)}, indent=1))
    else:
        why = ", ".join(f"{k} {v}" for k, v in sorted(skipped.items()))
        print(f"wrote {len(written)} frame(s) to {args.out}"
              + (f"; skipped {sum(skipped.values())} ({why})" if skipped else "")
              + (f"; label them with: egagrasp label {args.out}" if written else ""))
    return 0 if written else 1
