"""Training data from the robot's own attempts: ``egagrasp run`` folders → a frame folder.

Every attempt of a run folder (``attempts.jsonl`` + ``attempt_NNN.npz``, written by
:class:`egagrasp.pipeline.loop.GraspLoop`) whose outcome is known becomes one frame of a
frame folder (:mod:`egagrasp.data.frames`):

* ``success`` → the executed grasp is the frame's one positive label (``_grasps.txt``);
* ``failure`` → an empty ``_grasps.txt`` and the grasp in ``_failed.txt`` (negative evidence:
  the ``loss_negative`` term pushes the quality down there);
* the sidecar says ``"labels": "partial"``: only the neighbourhood of the tried grasp is
  known, so training takes the loss there alone (the ``known`` map of
  :mod:`egagrasp.engine.losses`), never "no grasp anywhere else".

Attempts without a saved frame (``--no-save-frames``), with an unknown outcome (no gripper
feedback), refused or planned only are counted and skipped.  Frames are named
``<run folder>_<attempt>``, so converting the same runs again rewrites the same files.

Every attempt is checked before anything of it is written, with the checks every entry point
shares (:mod:`egagrasp.data.checks`), and a bad one is skipped, warned about
(:class:`RunDataWarning`, naming the file or row) and counted by reason — never a traceback,
never a half-converted folder: an ``attempt_NNN.npz`` that cannot be read (truncated, not an
archive, arrays missing: ``unreadable_file``); a camera matrix ``K`` that is not 3×3 or whose
intrinsics are implausible for ``image_size`` (``intrinsics_implausible``); depth or colour of
another size (``size_mismatch``); colour that is not H×W×3 uint8 (``unreadable_file``); depth
with no valid pixel or not in metres (``depth_without_pixels``, ``depth_implausible``); a row
whose ``attempt`` is not a whole number ≥ 0 or whose ``frame`` is not a file name in the run
folder (``malformed_row``); a logged grasp that cannot be one of the image (the grasp
reasons: ``nan_label``, ``degenerate_label``, ``oversized_label``, ``outside_image``).  An
attempt number logged more than once (a run folder used twice: the later run overwrote the
earlier one's ``attempt_NNN.npz``) cannot be told apart: all its rows are skipped
(``duplicate_attempt``).  A run folder given twice is converted once (``duplicate_run``).
"""

from __future__ import annotations

import json
import os
import re
import warnings
import zipfile
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from egagrasp.camera import CameraIntrinsics
from egagrasp.errors import DatasetError
from egagrasp.fileio import missing_or_empty

from . import checks
from .frames import FrameFiles, write_frame

__all__ = ["RunDataWarning", "from_runs", "grasp_from_row", "read_attempt", "run_tags"]


class RunDataWarning(UserWarning):
    """An attempt of a run folder could not be turned into a frame (the message says why)."""


def grasp_from_row(g: Any, shape: tuple[int, int] | None = None,
                   name: str = "grasp record") -> np.ndarray:
    """A logged grasp (``PlannedGrasp.to_dict``: ``pixel``, ``angle`` rad, ``opening_px``,
    ``jaw_px``) → (5,) ``x, y, angle, opening, jaw``.

    Raises:
        ValueError: a field is missing or not a number; :class:`~egagrasp.data.checks.
            InputError` (a ValueError) when the numbers are not a valid grasp of an image of
            ``shape`` (H, W) (:func:`egagrasp.data.checks.check_grasp`).
    """
    try:
        u, v = (float(c) for c in g["pixel"])
        row = np.array([u, v, float(g["angle"]), float(g["opening_px"]), float(g["jaw_px"])])
    except (KeyError, TypeError, ValueError) as exc:
        raise checks.InputError(f"{name} lacks pixel/angle/opening_px/jaw_px ({exc})",
                                reason="malformed_label") from None
    return checks.check_grasp(row, shape, name)


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9.-]+", "-", name).strip("-") or "run"


def _rows(run: Path, skipped: Counter) -> list[dict[str, Any]]:
    path = run / "attempts.jsonl"
    if not path.is_file():
        raise DatasetError(f"{run} is not a run folder of egagrasp run: no attempts.jsonl")
    rows = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:  # a run killed mid-line leaves a torn last row
            warnings.warn(f"{path}:{n}: unreadable row, skipped", RunDataWarning, stacklevel=3)
            continue
        if isinstance(row, dict):
            rows.append(row)
        else:
            skipped["malformed_row"] += 1
            warnings.warn(f"{path}:{n}: a row must be a JSON object, got "
                          f"{type(row).__name__}; skipped", RunDataWarning, stacklevel=3)
    return rows


def run_tags(runs: list[Path]) -> list[str]:
    """One file-name tag per run folder: its name, or ``parent-name`` where two runs share a
    name (two rounds' ``collect`` folders), then numbered — never the same tag twice, so one
    run's frames cannot overwrite another's."""
    paths = [Path(r).resolve() for r in runs]
    names = [_safe(p.name) for p in paths]
    tags = [_safe(f"{p.parent.name}-{p.name}") if names.count(n) > 1 else n
            for p, n in zip(paths, names, strict=True)]
    seen: Counter = Counter()
    out = []
    for t in tags:
        seen[t] += 1
        out.append(t if seen[t] == 1 else f"{t}-{seen[t]}")
    return out


def _attempt_number(row: dict[str, Any], where: str) -> int:
    a = row.get("attempt")
    if isinstance(a, bool) or not isinstance(a, int) or a < 0:
        raise checks.InputError(f"{where}: \"attempt\" must be a whole number ≥ 0, got {a!r}",
                                reason="malformed_row", field="attempt")
    return a


def _frame_path(run: Path, frame: Any, where: str) -> Path:
    """The attempt's ``.npz``: a plain file name inside the run folder (never a path)."""
    if not (isinstance(frame, str) and frame == Path(frame).name and frame.endswith(".npz")
            and not frame.startswith(".")):
        raise checks.InputError(f"{where}: \"frame\" must be the name of an attempt_NNN.npz "
                                f"file in {run}, got {frame!r}", reason="malformed_row",
                                field="frame")
    return run / frame


def read_attempt(npz: Path) -> tuple[np.ndarray | None, np.ndarray, CameraIntrinsics]:
    """(rgb or None, depth float32 m with NaN holes, intrinsics) of an ``attempt_NNN.npz``,
    checked (:mod:`egagrasp.data.checks`); :class:`~egagrasp.data.checks.InputError` naming
    the file and what is wrong."""
    why, _ = missing_or_empty(npz)
    if why:
        raise checks.InputError(f"cannot read {npz}: {why}", npz)
    try:
        with np.load(npz, allow_pickle=False) as z:
            names = set(z.files)
            missing = sorted({"depth", "K", "image_size"} - names)
            if missing:
                raise checks.InputError(f"{npz} lacks the arrays {missing} (an attempt_NNN.npz "
                                        "of egagrasp run holds depth, K, image_size)", npz)
            depth, K, size = (np.asarray(z[k]) for k in ("depth", "K", "image_size"))
            rgb = np.asarray(z["rgb"]) if "rgb" in names else None
    except checks.InputError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise checks.InputError(f"cannot read {npz}: truncated or corrupt, not an attempt "
                                f"archive ({type(exc).__name__}: {exc})", npz) from None
    if K.shape != (3, 3) or K.dtype.kind not in "uif":
        raise checks.InputError(f"{npz}: K must be the 3×3 camera matrix, got {K.dtype} of "
                                f"shape {list(K.shape)}", npz, "intrinsics_implausible", "K")
    if size.shape != (2,) or size.dtype.kind not in "ui" or (size < 1).any():
        raise checks.InputError(f"{npz}: image_size must be two positive integers (width, "
                                f"height), got {size.tolist()!r}", npz,
                                "intrinsics_implausible", "image_size")
    w, h = (int(v) for v in size)
    K = K.astype(np.float64)
    k = checks.check_intrinsics({"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]},
                                w, h, owner=f"{npz}: K", key=f"{npz}: K's {{}}", path=npz)
    rgb, depth, _ = checks.check_frame(rgb, depth, None, rgb_name=f"{npz}: rgb",
                                       depth_name=f"{npz}: depth", path=npz)
    if depth.shape != (h, w):
        raise checks.InputError(f"{npz}: depth is {depth.shape[1]}×{depth.shape[0]} but "
                                f"image_size says {w}×{h}", npz, "size_mismatch", "depth")
    return rgb, depth, k


def _skip(skipped: Counter, exc: checks.InputError) -> None:
    skipped[exc.reason] += 1
    warnings.warn(f"{exc}; attempt skipped", RunDataWarning, stacklevel=3)


def from_runs(runs: list[str | os.PathLike], out: str | os.PathLike,
              outcomes: tuple[str, ...] = ("success", "failure")) -> dict[str, Any]:
    """Convert the attempts of ``runs`` into the frame folder ``out`` (module doc).

    Returns ``{"frames": n, "positives": n, "negatives": n, "skipped": {reason: n},
    "out": ...}``; DatasetError when a folder is not a run folder (before anything is
    written)."""
    out = Path(out)
    stats: Counter = Counter()
    skipped: Counter = Counter()
    unique: list[Path] = []
    seen: set[Path] = set()
    for r in runs:
        path = Path(r)
        if path.resolve() in seen:
            skipped["duplicate_run"] += 1
            warnings.warn(f"{path} is given more than once: converted once", RunDataWarning,
                          stacklevel=2)
            continue
        seen.add(path.resolve())
        unique.append(path)
    logs = [(run, _rows(run, skipped)) for run in unique]  # every folder checked first
    for (run, rows), tag in zip(logs, run_tags(unique), strict=True):
        log = run / "attempts.jsonl"
        numbers = Counter(r.get("attempt") for r in rows
                          if isinstance(r.get("attempt"), int)
                          and not isinstance(r.get("attempt"), bool))
        for row in rows:
            outcome = row.get("outcome")
            if outcome not in outcomes:
                skipped[f"outcome_{outcome}"] += 1
                continue
            frame, grasp = row.get("frame"), row.get("grasp")
            if not frame or not grasp:
                skipped["no_frame" if not frame else "no_grasp"] += 1
                continue
            try:
                attempt = _attempt_number(row, f"{log}: a row")
                where = f"{log}: attempt {attempt}"
                if numbers[attempt] > 1:
                    raise checks.InputError(
                        f"{where} is logged {numbers[attempt]} times (a run folder used "
                        f"twice?): which row its frame {frame!r} belongs to cannot be told",
                        log, "duplicate_attempt", "attempt")
                npz = _frame_path(run, frame, where)
                rgb, depth, intr = read_attempt(npz)
                g = grasp_from_row(grasp, intr.shape, f"{where}'s grasp")
            except checks.InputError as exc:
                _skip(skipped, exc)
                continue
            ff: FrameFiles = write_frame(out, rgb, depth, intr, prefix=f"{tag}_{attempt:04d}")
            if outcome == "success":
                ff.write_grasps(g[None])
                ff.failed.unlink(missing_ok=True)
                stats["positives"] += 1
            else:
                ff.write_grasps(np.zeros((0, 5)))
                ff.write_grasps(g[None], which="failed")
                stats["negatives"] += 1
            ff.write_sidecar({"labels": "partial", "source": "robot", "run": str(run),
                              "attempt": attempt, "outcome": outcome,
                              "time": row.get("time"), "score": grasp.get("score")})
            stats["frames"] += 1
    return {"out": str(out), "frames": stats["frames"], "positives": stats["positives"],
            "negatives": stats["negatives"], "skipped": dict(skipped)}
