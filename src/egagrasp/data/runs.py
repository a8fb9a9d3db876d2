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
"""

from __future__ import annotations

import json
import os
import re
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from egagrasp.camera import CameraIntrinsics
from egagrasp.errors import DatasetError

from .frames import FrameFiles, write_frame

__all__ = ["from_runs", "grasp_from_row"]


class RunDataWarning(UserWarning):
    """An attempt of a run folder could not be turned into a frame (the message says why)."""


def grasp_from_row(g: dict[str, Any]) -> np.ndarray:
    """A logged grasp (``PlannedGrasp.to_dict``: ``pixel``, ``angle`` rad, ``opening_px``,
    ``jaw_px``) → (5,) ``x, y, angle, opening, jaw``; ValueError when a field is missing."""
    try:
        u, v = (float(c) for c in g["pixel"])
        row = np.array([u, v, float(g["angle"]), float(g["opening_px"]), float(g["jaw_px"])])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"grasp record lacks pixel/angle/opening_px/jaw_px ({exc})") from None
    if not np.isfinite(row).all() or row[3] <= 0 or row[4] <= 0:
        raise ValueError(f"grasp record is not a valid grasp: {row.tolist()}")
    return row


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9.-]+", "-", name).strip("-") or "run"


def _rows(run: Path) -> list[dict[str, Any]]:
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


def from_runs(runs: list[str | os.PathLike], out: str | os.PathLike,
              outcomes: tuple[str, ...] = ("success", "failure")) -> dict[str, Any]:
    """Convert the attempts of ``runs`` into the frame folder ``out`` (module doc).

    Returns ``{"frames": n, "positives": n, "negatives": n, "skipped": {reason: n},
    "out": ...}``; DatasetError when a folder is not a run folder."""
    out = Path(out)
    stats: Counter = Counter()
    skipped: Counter = Counter()
    runs = [Path(r) for r in runs]
    for run, tag in zip(runs, run_tags(runs), strict=True):
        rows = _rows(run)
        for row in rows:
            outcome = row.get("outcome")
            if outcome not in outcomes:
                skipped[f"outcome_{outcome}"] += 1
                continue
            frame, grasp = row.get("frame"), row.get("grasp")
            if not frame or not grasp:
                skipped["no_frame" if not frame else "no_grasp"] += 1
                continue
            npz = run / frame
            try:
                with np.load(npz, allow_pickle=False) as z:
                    depth = np.asarray(z["depth"], np.float32)
                    rgb = np.asarray(z["rgb"]) if "rgb" in z.files else None
                    K = np.asarray(z["K"], np.float64)
                    w, h = (int(v) for v in z["image_size"])
                g = grasp_from_row(grasp)
            except (OSError, KeyError, ValueError, EOFError) as exc:
                skipped["unreadable"] += 1
                warnings.warn(f"{npz}: {exc}; attempt skipped", RunDataWarning, stacklevel=2)
                continue
            intr = CameraIntrinsics(w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                                    float(K[1, 2]))
            prefix = f"{tag}_{int(row.get('attempt', 0)):04d}"
            ff: FrameFiles = write_frame(out, rgb, depth, intr, prefix=prefix)
            if outcome == "success":
                ff.write_grasps(g[None])
                ff.failed.unlink(missing_ok=True)
                stats["positives"] += 1
            else:
                ff.write_grasps(np.zeros((0, 5)))
                ff.write_grasps(g[None], which="failed")
                stats["negatives"] += 1
            ff.write_sidecar({"labels": "partial", "source": "robot", "run": str(run),
                              "attempt": row.get("attempt"), "outcome": outcome,
                              "time": row.get("time"), "score": grasp.get("score")})
            stats["frames"] += 1
    return {"out": str(out), "frames": stats["frames"], "positives": stats["positives"],
            "negatives": stats["negatives"], "skipped": dict(skipped)}
