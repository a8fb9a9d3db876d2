"""The parallel-jaw gripper in one place: its dimensions and the fingers' free-space check.

The simulator's stand-in (:mod:`egagrasp.sim.gripper`) is built from these dimensions and
the camera-aware planners refuse a grasp whose fingers would not fit (:func:`finger_clear`,
used by :class:`~egagrasp.engine.predict.Predictor` with ``collision_check``) with the same
ones, so the check models the gripper that executes the grasp.  The dimensions are the
Robotiq 2F-140's (metres).

Gripper frame (as :mod:`egagrasp.camera`): origin = TCP, between the finger pads
:data:`TCP_ABOVE_TIPS` above the fingertips; x = closing direction, z = approach.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from egagrasp.grasp import geometry

__all__ = [
    "CLEARANCE", "FINGER_LENGTH", "FINGER_THICKNESS", "FLOOR_GAP", "GRASP_DEPTH",
    "MAX_OPENING", "OPEN_MARGIN", "PAD_WIDTH", "PALM", "TCP_ABOVE_TIPS", "WIDEN_FACTORS",
    "HeightMap", "finger_clear", "widen_until_clear",
]

#: widest opening between the pads (m)
MAX_OPENING = 0.14
#: finger length, pad thickness along the closing axis, pad width across it (m)
FINGER_LENGTH = 0.06
FINGER_THICKNESS = 0.012
PAD_WIDTH = 0.024
#: the TCP lies this far above the fingertips (m)
TCP_ABOVE_TIPS = 0.015
#: half extents of the palm (m)
PALM = (0.09, 0.025, 0.02)
#: the executors open this much wider than planned on each side (m): the simulator's
#: ``GripperParams.margin`` is twice it; the finger check looks for room this far outside
#: the planned opening
OPEN_MARGIN = 0.01
#: how far the TCP goes beyond the observed surface; the fingertips go as deep below the
#: object's top (m)
GRASP_DEPTH = 0.02
#: the fingertips never go closer than this to the support (m)
FLOOR_GAP = 0.005
#: clearance for depth noise in the finger check (m)
CLEARANCE = 0.008
#: opening factors :func:`widen_until_clear` tries for a grasp whose fingers land on something
WIDEN_FACTORS = (1.25, 1.5)


class HeightMap(Protocol):
    """What the finger check reads of a map (a :class:`~egagrasp.topdown.TopDownView`):
    ``height`` H×W metres above the support (or None), ``resolution`` metres per pixel and
    ``shape`` (H, W)."""

    height: np.ndarray | None
    resolution: float
    shape: tuple[int, int]


def widen_until_clear(view: HeightMap, grasps: np.ndarray, max_opening: float,
                      factors: tuple[float, ...] = WIDEN_FACTORS
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Grasps (N, 5, map pixels) whose fingers land on something, opened wider until they
    clear: each refused grasp tries ``opening × factor`` for the factors in order (at most
    ``max_opening`` pixels) and keeps the first that :func:`finger_clear` passes.  A parallel
    jaw closes until it touches, so a wider start only has to leave room for the fingers.
    Returns ``(grasps, clear)``: the grasps with the openings used, and which are clear now."""
    g = np.array(geometry.as_grasps(grasps) if len(grasps) else np.zeros((0, 5)), np.float64)
    ok = finger_clear(view, g)
    for f in factors:
        todo = np.flatnonzero(~ok & (g[:, 3] < max_opening))
        if not len(todo):
            break
        trial = g[todo].copy()
        trial[:, 3] = np.minimum(trial[:, 3] * f, max_opening)
        now = finger_clear(view, trial)
        g[todo[now]] = trial[now]
        ok[todo[now]] = True
    return g, ok


def finger_clear(view: HeightMap, grasps: np.ndarray, thickness: float = FINGER_THICKNESS,
                 width: float = PAD_WIDTH, depth: float = GRASP_DEPTH,
                 clearance: float = CLEARANCE, offset: float = OPEN_MARGIN,
                 samples: int = 5) -> np.ndarray:
    """Which map-pixel grasps (N, 5) leave room for the fingers: bool (N,).

    A vertical parallel-jaw grasp lowers both open fingers beside the object until their tips
    are ``depth`` below the height at the grasp centre (but :data:`FLOOR_GAP` above the
    support).  A grasp is refused when the height map under either finger's footprint
    (``thickness`` × ``width`` metres, ``offset`` outside the planned opening) rises above the
    tips by more than ``clearance``: that finger would land on the object's top, a wall or a
    neighbour instead of beside the object.  A geometric check of the gripper, the same for
    every camera.
    """
    g = geometry.as_grasps(grasps) if len(grasps) else np.zeros((0, 5))
    if not len(g) or view.height is None:
        return np.ones(len(g), bool)
    r = view.resolution
    h_c = view.height[np.clip(np.rint(g[:, 1]).astype(int), 0, view.shape[0] - 1),
                      np.clip(np.rint(g[:, 0]).astype(int), 0, view.shape[1] - 1)]
    tip = np.maximum(h_c - depth, FLOOR_GAP)
    axis = geometry.opening_axis(g[:, 2])  # (N, 2) unit, along the closing direction
    across = np.stack([np.sin(g[:, 2]), np.cos(g[:, 2])], -1)
    a = np.linspace(offset / r, (offset + thickness) / r, samples)  # outward from the edge
    b = np.linspace(-0.5, 0.5, samples) * (width / r)
    ok = np.ones(len(g), bool)
    for side in (-1.0, 1.0):
        edge = g[:, None, None, :2] + side * (g[:, 3, None, None, None] / 2 + a[None, :, None,
                                                                              None]) \
            * axis[:, None, None, :] + b[None, None, :, None] * across[:, None, None, :]
        u = np.clip(np.rint(edge[..., 0]).astype(int), 0, view.shape[1] - 1)
        v = np.clip(np.rint(edge[..., 1]).astype(int), 0, view.shape[0] - 1)
        under = view.height[v, u].reshape(len(g), -1).max(axis=1)
        ok &= under <= tip + clearance
    return ok
