"""Hand-eye calibration: board detection, OpenCV's solvers, the residual and the file.

Two set-ups (names follow the frames they solve for):

* ``eye_to_hand`` — the camera is fixed, the board is held by the gripper.  Solves
  ``T_base_camera`` (and the board's pose on the tool, ``T_tcp_board``).
* ``eye_in_hand`` — the camera rides on the tool, the board lies fixed in the cell.  Solves
  ``T_tcp_camera`` (and ``T_base_board``); ``T_base_camera = T_base_tcp @ T_tcp_camera`` at
  capture time.

Each sample pairs a robot pose ``T_base_tcp`` (from the controller) with a board pose
``T_camera_board`` (from :func:`detect_board`: checkerboard or ChArUco, ``solvePnP``).
:func:`solve_hand_eye` runs ``cv2.calibrateHandEye`` (Tsai, Park, Horaud, Andreff,
Daniilidis) or ``cv2.calibrateRobotWorldHandEye`` (Shah, Li); ``method='auto'`` tries all and
keeps the one with the smallest residual.  The residual is the disagreement between each
observed board pose and the one the solution predicts from the robot pose (board centre
position in mm, orientation in degrees; RMS and max).

Calibration file (JSON, ``format: egagrasp-handeye``)::

    {"format": "egagrasp-handeye", "version": 1, "mode": "eye_to_hand",
     "T_base_camera": [[...4×4...]], "T_tcp_board": [[...]], "method": "park",
     "residual": {"translation_mm_rms": 0.8, "rotation_deg_rms": 0.12, ...},
     "n_samples": 15, "board": {...}, "created": "2024-…"}

A minimal hand-written file ``{"T_base_camera": [[...]]}`` is accepted too.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from egagrasp.camera import CameraIntrinsics
from egagrasp.errors import EgaGraspError

from .poses import (
    check_transform,
    from_pose_vector,
    invert_transform,
    make_transform,
    mean_transform,
    rotation_angle_deg,
    to_pose_vector,
    transform_error,
)

__all__ = [
    "BoardDetection", "BoardSpec", "CalibrationError", "HandEyeCalibration", "Residual",
    "calibrate_from_folder", "collect_samples", "detect_board", "load_calibration",
    "read_samples", "render_board", "solve_hand_eye",
]

Mode = Literal["eye_to_hand", "eye_in_hand"]
FORMAT = "egagrasp-handeye"
HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS = {
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}
METHODS = ("auto", *HAND_EYE_METHODS, *ROBOT_WORLD_METHODS)


class CalibrationError(EgaGraspError, ValueError):
    """Calibration input is missing, malformed or degenerate."""


#: the largest translation (m) of a loaded transform: a robot cell is a few metres across;
#: anything larger is a unit mistake (mm for m) or a corrupted file
MAX_TRANSLATION_M = 10.0
#: the most samples a calibration file may say it used
MAX_SAMPLES = 100_000
RESIDUAL_KEYS = ("translation_mm_rms", "rotation_deg_rms", "translation_mm_max",
                 "rotation_deg_max")
RESIDUAL_LISTS = ("translation_mm", "rotation_deg")
#: the keys of a calibration file (:meth:`HandEyeCalibration.to_dict`), by mode
FILE_KEYS = ("format", "version", "mode", "method", "residual", "n_samples", "board",
             "created", "meta")
MODE_KEYS = {"eye_to_hand": ("T_base_camera", "T_tcp_board"),
             "eye_in_hand": ("T_tcp_camera", "T_base_board")}


def _kind(v: Any) -> str:
    """What a JSON value is, for messages: ``a list [1, 2]``, ``a string 'abc'``."""
    names = {dict: "an object", list: "a list", str: "a string", bool: "a boolean",
             int: "an integer", float: "a number", type(None): "null"}
    text = json.dumps(v, default=str) if not isinstance(v, float) else repr(v)
    return f"{names.get(type(v), type(v).__name__)} {text[:40]}{'…' if len(text) > 40 else ''}"


def _non_negative(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise CalibrationError(f"{where} must be a number ≥ 0, got {_kind(v)}")
    try:
        f = float(v)
    except OverflowError:
        f = float("inf")
    if not (np.isfinite(f) and f >= 0):
        raise CalibrationError(f"{where} must be a finite number ≥ 0, got {v!r}")
    return f


def check_loaded_transform(T: Any, name: str, max_translation_m: float = MAX_TRANSLATION_M
                           ) -> np.ndarray:
    """A 4×4 rigid transform read from a file (nested lists of numbers), its translation
    inside ±``max_translation_m`` on every axis; ValueError naming ``name`` otherwise."""
    rows = T if isinstance(T, list) else None
    if rows is None or len(rows) != 4 or not all(isinstance(r, list) and len(r) == 4
                                                 for r in rows):
        raise ValueError(f"{name} must be a 4×4 matrix (4 lists of 4 numbers), got "
                         f"{_kind(T)}")
    for i, r in enumerate(rows):
        for j, v in enumerate(r):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{name}[{i}][{j}] must be a number, got {_kind(v)}")
    try:
        M = np.array(rows, dtype=np.float64)
    except OverflowError:  # an integer beyond the float range
        raise ValueError(f"{name} holds a number beyond the float range") from None
    M = check_transform(M, name)
    t = M[:3, 3]
    if np.abs(t).max() > max_translation_m:
        axis = "xyz"[int(np.abs(t).argmax())]
        raise ValueError(f"{name} translation {axis} = {t[int(np.abs(t).argmax())]:.4g} m is "
                         f"outside ±{max_translation_m:g} m: no robot cell is that large (a "
                         "unit mistake, mm for m?)")
    return M


def _mode(mode: str) -> Mode:
    m = mode.replace("-", "_")
    if m not in ("eye_to_hand", "eye_in_hand"):
        raise CalibrationError(f"mode must be 'eye-to-hand' or 'eye-in-hand', got {mode!r}")
    return m  # type: ignore[return-value]


# ---------------------------------------------------------------------------------- board


@dataclass(frozen=True)
class BoardSpec:
    """A calibration board.

    Attributes:
        kind: ``checkerboard`` or ``charuco``.
        cols, rows: checkerboard — inner corners per row / per column (pick one odd and one
            even count, e.g. 9×6, so the board's orientation is unambiguous); ChArUco —
            squares along x / y.
        square_m: side of a square (m).
        marker_m: ChArUco marker side (m).
        dictionary: ChArUco ArUco dictionary (a ``cv2.aruco.DICT_*`` name).

    Board frame: origin at the first inner corner (checkerboard) or at the board's outer
    top-left corner (ChArUco, OpenCV's convention); x along the rows, y down the columns,
    z into the board.
    """

    kind: Literal["checkerboard", "charuco"] = "charuco"
    cols: int = 7
    rows: int = 5
    square_m: float = 0.04
    marker_m: float | None = 0.03
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if self.kind not in ("checkerboard", "charuco"):
            raise CalibrationError(f"board kind must be checkerboard or charuco, got "
                                   f"{self.kind!r}")
        if self.cols < 2 or self.rows < 2 or not self.square_m > 0:
            raise CalibrationError(f"board needs cols, rows ≥ 2 and square_m > 0, got {self}")
        if self.kind == "charuco":
            if not (self.marker_m and 0 < self.marker_m < self.square_m):
                raise CalibrationError(f"a ChArUco board needs 0 < marker_m < square_m, got "
                                       f"{self.marker_m}")
            if not hasattr(cv2.aruco, self.dictionary):
                raise CalibrationError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. "
                                       "DICT_5X5_100, DICT_4X4_50)")

    @classmethod
    def parse(cls, text: str) -> BoardSpec:
        """``checkerboard:COLSxROWS:SQUARE_M`` or ``charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT]``
        (e.g. ``checkerboard:9x6:0.025``, ``charuco:7x5:0.04:0.03:DICT_5X5_100``)."""
        parts = text.split(":")
        args = None
        try:
            kind = parts[0]
            cols, rows = (int(v) for v in parts[1].lower().split("x"))
            square = float(parts[2])
            if kind == "checkerboard" and len(parts) == 3:
                args = ("checkerboard", cols, rows, square, None)
            elif kind == "charuco" and len(parts) in (4, 5):
                d = parts[4] if len(parts) == 5 else "DICT_5X5_100"
                args = ("charuco", cols, rows, square, float(parts[3]), d)
        except (IndexError, ValueError):
            pass
        if args is not None:
            return cls(*args)
        raise CalibrationError(f"cannot parse board {text!r}: use checkerboard:COLSxROWS:SQUARE_M"
                               " or charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT_NAME]")

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "cols": self.cols, "rows": self.rows,
                "square_m": self.square_m, "marker_m": self.marker_m,
                "dictionary": self.dictionary}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BoardSpec:
        return cls(**{k: d[k] for k in ("kind", "cols", "rows", "square_m", "marker_m",
                                        "dictionary") if k in d})

    def charuco(self) -> Any:
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, d)

    def corner_points(self) -> np.ndarray:
        """All inner corners in the board frame, (N, 3) m."""
        if self.kind == "charuco":
            return np.asarray(self.charuco().getChessboardCorners(), np.float64).reshape(-1, 3)
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.column_stack([j.ravel() * self.square_m, i.ravel() * self.square_m,
                                np.zeros(j.size)])

    @property
    def centre(self) -> np.ndarray:
        """Centre of the corners in the board frame (3,) m (where the residual is measured)."""
        return self.corner_points().mean(axis=0)

    def image(self, px_per_square: int = 80, margin_squares: float = 0.5
              ) -> tuple[np.ndarray, np.ndarray]:
        """A printable image of the board (uint8, white margin) and the 3×3 matrix mapping its
        pixel coordinates to board-frame (x, y) metres (print at ``px_per_square`` per
        ``square_m`` for the true scale)."""
        pps = int(px_per_square)
        m = int(round(margin_squares * pps))
        if self.kind == "charuco":
            size = (self.cols * pps + 2 * m, self.rows * pps + 2 * m)
            img = self.charuco().generateImage(size, marginSize=m)
            origin = m  # the board's outer corner
        else:
            n_x, n_y = self.cols + 1, self.rows + 1
            i, j = np.mgrid[0:n_y * pps, 0:n_x * pps]
            squares = ((i // pps + j // pps) % 2 == 0).astype(np.uint8) * 255
            img = np.full((n_y * pps + 2 * m, n_x * pps + 2 * m), 255, np.uint8)
            img[m:m + n_y * pps, m:m + n_x * pps] = squares
            origin = m + pps  # the first inner corner
        s = self.square_m / pps
        # pixel centres: pixel a covers [a - ½, a + ½) and the board edge is at a = origin - ½
        A = np.array([[s, 0.0, (0.5 - origin) * s], [0.0, s, (0.5 - origin) * s],
                      [0.0, 0.0, 1.0]])
        return img, A


@dataclass(frozen=True)
class BoardDetection:
    """A board seen in one image.

    Attributes:
        T_camera_board: 4×4 board pose in the camera frame.
        image_points: (N, 2) detected corners (px).
        object_points: (N, 3) the same corners in the board frame (m).
        reprojection_px: RMS reprojection error of the pose (px).
    """

    T_camera_board: np.ndarray
    image_points: np.ndarray
    object_points: np.ndarray
    reprojection_px: float


def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise CalibrationError(f"board images must be uint8, got {img.dtype}")
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img


def detect_board(image: np.ndarray, board: BoardSpec, intrinsics: CameraIntrinsics,
                 dist: Sequence[float] | None = None) -> BoardDetection | None:
    """Find the board in an image (RGB or grey uint8) and its pose; None when not found.

    ``dist``: OpenCV distortion coefficients of the image (None = an undistorted image, as a
    RealSense colour stream nearly is).
    """
    gray = _gray(image)
    if gray.shape != intrinsics.shape:
        raise CalibrationError(f"image is {gray.shape[1]}×{gray.shape[0]} but the intrinsics "
                               f"describe {intrinsics.width}×{intrinsics.height}")
    if board.kind == "checkerboard":
        found, corners = cv2.findChessboardCornersSB(
            gray, (board.cols, board.rows), flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        if not found or corners is None:
            return None
        img_pts = corners.reshape(-1, 2).astype(np.float64)
        obj_pts = board.corner_points()
    else:
        detector = cv2.aruco.CharucoDetector(board.charuco())
        ch_corners, ch_ids, _, _ = detector.detectBoard(gray)
        if ch_ids is None or len(ch_ids) < 6:
            return None
        obj, img = board.charuco().matchImagePoints(ch_corners, ch_ids)
        obj_pts = np.asarray(obj, np.float64).reshape(-1, 3)
        img_pts = np.asarray(img, np.float64).reshape(-1, 2)
        # collinear corners (one row of the board) give no pose
        if np.linalg.matrix_rank(obj_pts[:, :2] - obj_pts[:, :2].mean(0), tol=1e-6) < 2:
            return None
    K = intrinsics.K
    dc = np.zeros(5) if dist is None else np.asarray(dist, np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj_pts, img_pts, K, dc, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj_pts, img_pts, K, dc, rvec, tvec)
    proj, _ = cv2.projectPoints(obj_pts, rvec, tvec, K, dc)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img_pts) ** 2, axis=1))))
    return BoardDetection(make_transform(rvec.reshape(3), tvec.reshape(3)), img_pts, obj_pts, err)


def render_board(board: BoardSpec, T_camera_board: np.ndarray, intrinsics: CameraIntrinsics,
                 background: int = 128, px_per_square: int = 80) -> np.ndarray:
    """A synthetic RGB image of the board seen from ``T_camera_board`` (for tests and for
    checking a set-up without hardware); uint8 H×W×3."""
    img, A = board.image(px_per_square)
    T = np.asarray(T_camera_board, np.float64)
    H = intrinsics.K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]) @ A
    out = cv2.warpPerspective(img, H, (intrinsics.width, intrinsics.height),
                              flags=cv2.INTER_AREA, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=int(background))
    return np.repeat(out[:, :, None], 3, axis=2)


# --------------------------------------------------------------------------- the solvers


@dataclass(frozen=True)
class Residual:
    """How well a calibration explains its samples.

    Per sample, the board pose predicted from the robot pose and the solution is compared with
    the observed one: distance of the board centre (mm) and orientation difference (deg).
    """

    translation_mm_rms: float
    rotation_deg_rms: float
    translation_mm_max: float
    rotation_deg_max: float
    translation_mm: list[float] = field(default_factory=list)
    rotation_deg: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"translation_mm_rms": self.translation_mm_rms,
                "rotation_deg_rms": self.rotation_deg_rms,
                "translation_mm_max": self.translation_mm_max,
                "rotation_deg_max": self.rotation_deg_max,
                "translation_mm": self.translation_mm, "rotation_deg": self.rotation_deg}

    @classmethod
    def from_dict(cls, d: Any, where: str = "residual") -> Residual:
        """A residual from its :meth:`to_dict`; CalibrationError naming ``where`` and the key
        for anything missing, unknown, not a number, negative or non-finite."""
        if not isinstance(d, dict):
            raise CalibrationError(f"{where} must be an object {{{', '.join(RESIDUAL_KEYS)}, "
                                   f"translation_mm?, rotation_deg?}}, got {_kind(d)}")
        unknown = sorted(set(d) - set(RESIDUAL_KEYS) - set(RESIDUAL_LISTS))
        if unknown:
            raise CalibrationError(f"{where} has unknown key(s) {unknown}; known: "
                                   f"{[*RESIDUAL_KEYS, *RESIDUAL_LISTS]}")
        missing = [k for k in RESIDUAL_KEYS if k not in d]
        if missing:
            raise CalibrationError(f"{where} lacks {missing}")
        values = [_non_negative(d[k], f"{where}.{k}") for k in RESIDUAL_KEYS]
        lists = []
        for k in RESIDUAL_LISTS:
            v = d.get(k, [])
            if not isinstance(v, list) or len(v) > MAX_SAMPLES:
                raise CalibrationError(f"{where}.{k} must be a list of at most {MAX_SAMPLES} "
                                       f"numbers (one per sample), got {_kind(v)}")
            lists.append([_non_negative(x, f"{where}.{k}[{i}]") for i, x in enumerate(v)])
        return cls(*values, *lists)

    def __str__(self) -> str:
        return (f"{self.translation_mm_rms:.2f} mm / {self.rotation_deg_rms:.3f}° RMS "
                f"(max {self.translation_mm_max:.2f} mm / {self.rotation_deg_max:.3f}°)")


@dataclass(frozen=True)
class HandEyeCalibration:
    """A solved hand-eye calibration.

    Attributes:
        mode: ``eye_to_hand`` or ``eye_in_hand``.
        T_camera: ``T_base_camera`` (eye-to-hand) or ``T_tcp_camera`` (eye-in-hand).
        T_board: the board's fixed pose, ``T_tcp_board`` or ``T_base_board`` (None if unknown).
        method: the solver used.
        residual: fit quality (None for a hand-written file).
        n_samples: samples used.
        board, meta: board description, free-form information.
    """

    mode: Mode
    T_camera: np.ndarray
    T_board: np.ndarray | None = None
    method: str = "manual"
    residual: Residual | None = None
    n_samples: int = 0
    board: dict[str, Any] | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def T_base_camera(self, T_base_tcp: np.ndarray | None = None) -> np.ndarray:
        """The camera pose in the base frame (eye-in-hand: needs the TCP pose at capture)."""
        if self.mode == "eye_to_hand":
            return self.T_camera.copy()
        if T_base_tcp is None:
            raise CalibrationError("an eye-in-hand calibration gives T_base_camera only with "
                                   "the robot's TCP pose at capture time (T_base_tcp)")
        return np.asarray(T_base_tcp, np.float64) @ self.T_camera

    def to_dict(self) -> dict[str, Any]:
        cam, brd = (("T_base_camera", "T_tcp_board") if self.mode == "eye_to_hand"
                    else ("T_tcp_camera", "T_base_board"))
        d: dict[str, Any] = {"format": FORMAT, "version": 1, "mode": self.mode,
                             cam: self.T_camera.tolist(), "method": self.method,
                             "n_samples": self.n_samples}
        if self.T_board is not None:
            d[brd] = self.T_board.tolist()
        if self.residual is not None:
            d["residual"] = self.residual.to_dict()
        if self.board is not None:
            d["board"] = self.board
        d["created"] = self.meta.get("created") or _dt.datetime.now(_dt.UTC).isoformat(
            timespec="seconds")
        d["meta"] = {k: v for k, v in self.meta.items() if k != "created"}
        return d

    @classmethod
    def from_dict(cls, d: Any, source: str = "calibration") -> HandEyeCalibration:
        """A calibration from its :meth:`to_dict` (or a minimal ``{"T_base_camera": …}``).
        Every key is checked; CalibrationError naming ``source`` and the key: unknown keys,
        the other mode's transforms, transforms that are not rigid 4×4 or translate more
        than :data:`MAX_TRANSLATION_M`, and optional fields of the wrong type or range."""
        if not isinstance(d, dict):
            raise CalibrationError(f"{source}: expected a JSON object, got {_kind(d)}")

        def bad(key: str, expected: str) -> CalibrationError:
            return CalibrationError(f"{source}: {key} must be {expected}, got {_kind(d[key])}")

        if "format" in d and d["format"] != FORMAT:
            raise bad("format", repr(FORMAT))
        if "version" in d and (isinstance(d["version"], bool) or d["version"] != 1):
            raise bad("version", "1")
        mode = d.get("mode")
        if mode is None:
            mode = "eye_in_hand" if "T_tcp_camera" in d else "eye_to_hand"
        elif mode not in MODE_KEYS:
            raise bad("mode", "eye_to_hand or eye_in_hand")
        cam, brd = MODE_KEYS[mode]
        other = MODE_KEYS["eye_in_hand" if mode == "eye_to_hand" else "eye_to_hand"]
        unknown = sorted(set(d) - {*FILE_KEYS, cam, brd})
        if unknown:
            wrong = [k for k in unknown if k in other]
            if wrong:
                raise CalibrationError(f"{source}: {wrong} belong to an "
                                       f"{'eye_in_hand' if mode == 'eye_to_hand' else 'eye_to_hand'}"
                                       f" calibration, but mode is {mode} (needs {cam!r})")
            raise CalibrationError(f"{source}: unknown key(s) {unknown}; known: "
                                   f"{sorted({*FILE_KEYS, cam, brd})}")
        if cam not in d:
            raise CalibrationError(f"{source}: an {mode} calibration needs {cam!r} (4×4)")
        try:
            T = check_loaded_transform(d[cam], cam)
            Tb = check_loaded_transform(d[brd], brd) if d.get(brd) is not None else None
        except ValueError as exc:
            raise CalibrationError(f"{source}: {exc}") from None
        method = d.get("method", "manual")
        if not isinstance(method, str) or not 0 < len(method) <= 64:
            raise bad("method", "a solver name (a string)")
        res = None
        if d.get("residual") is not None:
            res = Residual.from_dict(d["residual"], f"{source}: residual")
        n = d.get("n_samples", 0)
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= MAX_SAMPLES:
            raise bad("n_samples", f"an integer in 0..{MAX_SAMPLES}")
        board = d.get("board")
        if board is not None:
            if not isinstance(board, dict):
                raise bad("board", "an object (the board of egagrasp calibrate) or null")
            try:
                BoardSpec.from_dict(board)
            except (CalibrationError, TypeError, ValueError) as exc:
                raise CalibrationError(f"{source}: board: {exc}") from None
        meta = d.get("meta")
        if meta is not None and not isinstance(meta, dict):
            raise bad("meta", "an object (free-form information) or null")
        meta = dict(meta or {})
        if "created" in d:
            if not isinstance(d["created"], str):
                raise bad("created", "a date string (ISO 8601)")
            meta["created"] = d["created"]
        return cls(mode, T, Tb, method, res, n, board, meta)

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        os.replace(tmp, path)
        return path


def _read_json(path: Path, missing: str, what: str) -> Any:
    """Parsed JSON of ``path``; CalibrationError ``missing`` when absent, else naming ``what``
    (also for a file over :data:`egagrasp.fileio.MAX_SIDE_FILE_BYTES`, nesting deeper than
    :data:`egagrasp.fileio.MAX_JSON_DEPTH` levels, ``NaN``/``Infinity`` literals)."""
    from egagrasp.fileio import read_text_bounded

    from .robot import loads_finite_json

    try:
        return loads_finite_json(read_text_bounded(path, what="JSON file"))
    except FileNotFoundError:
        raise CalibrationError(missing) from None
    except (OSError, ValueError) as exc:
        raise CalibrationError(f"cannot read {what}: {exc}") from None


def load_calibration(path: str | os.PathLike) -> HandEyeCalibration:
    """Read a calibration file (see the module doc)."""
    path = Path(path)
    data = _read_json(path, f"calibration file {path} not found (write one with "
                            "`egagrasp calibrate`)", f"calibration file {path}")
    return HandEyeCalibration.from_dict(data, str(path))


def _as_transforms(Ts: Sequence[np.ndarray], name: str) -> np.ndarray:
    arr = np.asarray(Ts, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise CalibrationError(f"{name} must be a list of 4×4 transforms, got shape {arr.shape}")
    for i, T in enumerate(arr):
        try:
            check_transform(T, f"{name}[{i}]", tol=1e-3)
        except ValueError as exc:
            raise CalibrationError(str(exc)) from None
    return arr


def _fixed_and_residual(mode: Mode, X: np.ndarray, A: np.ndarray, B: np.ndarray,
                        centre: np.ndarray) -> tuple[np.ndarray, Residual]:
    """The board's fixed transform (mean over samples) and the residual of solution X.

    A = T_base_tcp (N, 4, 4), B = T_camera_board (N, 4, 4).
    """
    if mode == "eye_to_hand":  # T_tcp_board = inv(T_base_tcp) · T_base_camera · T_camera_board
        fixed = np.array([invert_transform(a) @ X @ b for a, b in zip(A, B, strict=True)])
    else:  # T_base_board = T_base_tcp · T_tcp_camera · T_camera_board
        fixed = np.array([a @ X @ b for a, b in zip(A, B, strict=True)])
    F = mean_transform(fixed)
    X_inv = invert_transform(X)
    c = make_transform(None, centre)
    t_err, r_err = [], []
    for a, b in zip(A, B, strict=True):
        pred = X_inv @ invert_transform(a) @ F if mode == "eye_in_hand" else \
            X_inv @ a @ F
        dt, dr = transform_error(pred @ c, b @ c)
        t_err.append(dt)
        r_err.append(dr)
    t, r = np.asarray(t_err), np.asarray(r_err)
    return F, Residual(float(np.sqrt(np.mean(t ** 2))), float(np.sqrt(np.mean(r ** 2))),
                       float(t.max()), float(r.max()), t.tolist(), r.tolist())


def _solve(mode: Mode, method: str, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """X = T_base_camera (eye-to-hand) or T_tcp_camera (eye-in-hand) with one OpenCV solver."""
    def split(Ts: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        # OpenCV wants lists of 3×3 rotations and 3×1 translations
        return ([np.ascontiguousarray(T[:3, :3]) for T in Ts],
                [np.ascontiguousarray(T[:3, 3:4]) for T in Ts])

    Rb, tb = split(B)
    if method in HAND_EYE_METHODS:
        # calibrateHandEye solves eye-in-hand (gripper2base = T_base_tcp → cam2gripper); for
        # eye-to-hand, feeding base2gripper instead yields cam2base = T_base_camera
        G = A if mode == "eye_in_hand" else np.array([invert_transform(a) for a in A])
        R, t = cv2.calibrateHandEye(*split(G), Rb, tb, method=HAND_EYE_METHODS[method])
        return make_transform(R, t.reshape(3))
    # calibrateRobotWorldHandEye: world2cam_i · base2world = gripper2cam · base2gripper_i.
    # eye-in-hand: world = board, base2gripper = inv(T_base_tcp) → gripper2cam = T_camera_tcp;
    # eye-to-hand: the roles of base and gripper swap, base2gripper = T_base_tcp →
    # "gripper2cam" = T_camera_base
    G = np.array([invert_transform(a) for a in A]) if mode == "eye_in_hand" else A
    _, _, R, t = cv2.calibrateRobotWorldHandEye(Rb, tb, *split(G),
                                                method=ROBOT_WORLD_METHODS[method])
    return invert_transform(make_transform(R, t.reshape(3)))


def solve_hand_eye(T_base_tcp: Sequence[np.ndarray], T_camera_board: Sequence[np.ndarray],
                   mode: str = "eye_to_hand", method: str = "auto",
                   board: BoardSpec | None = None, min_rotation_deg: float = 10.0
                   ) -> HandEyeCalibration:
    """Solve a hand-eye calibration from paired samples.

    Args:
        T_base_tcp: N robot poses (4×4, base frame, m).
        T_camera_board: N board poses in the camera frame (4×4, m), same order.
        mode: ``eye_to_hand`` (camera fixed, board on the tool) or ``eye_in_hand``.
        method: one of ``METHODS``; ``auto`` keeps the solver with the smallest residual
            (translation RMS in mm + 10 × rotation RMS in degrees).
        board: the board (its centre is where the residual is measured; default the origin).
        min_rotation_deg: refuse sample sets whose tool orientations span less than this (the
            problem is degenerate without rotation about two different axes).

    Raises:
        CalibrationError: fewer than 3 samples, mismatched lists, too little rotation.
    """
    mode = _mode(mode)
    if method not in METHODS:
        raise CalibrationError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    A = _as_transforms(T_base_tcp, "T_base_tcp")
    B = _as_transforms(T_camera_board, "T_camera_board")
    if len(A) != len(B):
        raise CalibrationError(f"{len(A)} robot poses but {len(B)} board poses")
    if len(A) < 3:
        raise CalibrationError(f"hand-eye calibration needs at least 3 samples (10–20 "
                               f"recommended), got {len(A)}")
    spread = max(rotation_angle_deg(A[0, :3, :3].T @ a[:3, :3]) for a in A)
    if spread < min_rotation_deg:
        raise CalibrationError(f"the tool orientations span only {spread:.1f}°: rotate the "
                               f"tool by ≥ {min_rotation_deg:.0f}° about at least two axes "
                               "between samples")
    centre = board.centre if board is not None else np.zeros(3)
    candidates = list(METHODS[1:]) if method == "auto" else [method]
    best = None
    for m in candidates:
        try:
            X = _solve(mode, m, A, B)
            X = check_transform(X, m, tol=1e-3)
        except (cv2.error, ValueError):
            continue
        F, res = _fixed_and_residual(mode, X, A, B, centre)
        score = res.translation_mm_rms + 10.0 * res.rotation_deg_rms
        if best is None or score < best[0]:
            best = (score, m, X, F, res)
    if best is None:
        raise CalibrationError("no OpenCV hand-eye solver converged on these samples")
    _, m, X, F, res = best
    return HandEyeCalibration(mode, X, F, m, res, len(A),
                              board.to_dict() if board is not None else None)


# ------------------------------------------------------------------ samples on disk / live


def _pose_entry(entry: dict[str, Any], key4: str, key6: str | None, where: str) -> np.ndarray:
    try:
        if key4 in entry:
            return check_transform(entry[key4], key4, tol=1e-3)
        if key6 and key6 in entry:
            return from_pose_vector(entry[key6])
    except ValueError as exc:
        raise CalibrationError(f"{where}: {exc}") from None
    raise CalibrationError(f"{where}: needs {key4!r} (4×4)"
                           + (f" or {key6!r} [x, y, z, rx, ry, rz]" if key6 else ""))


def read_samples(folder: str | os.PathLike, board: BoardSpec | None = None,
                 dist: Sequence[float] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, list[str], dict[str, Any]]:
    """Read a sample folder: ``samples.json`` (robot poses, images or board poses) +
    ``camera.json`` (when images are given).

    ``samples.json`` holds ``{"samples": [...]}`` (or the list itself); each entry has the
    robot pose as ``T_base_tcp`` (4×4) or ``tcp_pose`` (UR vector) and either ``image`` (a
    file name in the folder, detected with ``board``) or ``T_camera_board`` (4×4).  Samples
    whose board is not found are skipped and reported.

    Returns (T_base_tcp (N, 4, 4), T_camera_board (N, 4, 4), notes, info).
    """
    folder = Path(folder)
    index = folder / "samples.json"
    data = _read_json(index, f"{index} not found: a sample folder holds samples.json (robot "
                             "poses with images or board poses) and camera.json", str(index))
    entries = data.get("samples") if isinstance(data, dict) else data
    if not isinstance(entries, list):
        raise CalibrationError(f"{index}: expected a list of samples")
    meta = data if isinstance(data, dict) else {}
    intr = None
    cam_path = folder / "camera.json"
    if cam_path.is_file():
        # bounded as every reader (MAX_SIDE_FILE_BYTES, MAX_JSON_DEPTH); one JSON object
        cam = _read_json(cam_path, f"{cam_path} not found", f"camera file {cam_path}")
        if not isinstance(cam, dict):
            raise CalibrationError(f"camera file {cam_path} must hold a JSON object {{width, "
                                   f"height, fx, fy, cx, cy[, dist]}}, got "
                                   f"{type(cam).__name__}")
        try:
            intr = CameraIntrinsics.from_json(cam_path)
        except ValueError as exc:  # names the file (and the key at fault)
            raise CalibrationError(str(exc)) from None
        if dist is None and cam.get("dist") is not None:
            dist = cam["dist"]
    A, B, notes = [], [], []
    for i, e in enumerate(entries):
        where = f"{index} sample {i}"
        if not isinstance(e, dict):
            raise CalibrationError(f"{where}: expected an object")
        a = _pose_entry(e, "T_base_tcp", "tcp_pose", where)
        if "T_camera_board" in e:
            b = _pose_entry(e, "T_camera_board", None, where)
        elif "image" in e:
            if board is None:
                raise CalibrationError(f"{where} has an image: give the board "
                                       "(--board checkerboard:… or charuco:…)")
            if intr is None:
                raise CalibrationError(f"{folder}/camera.json is needed to detect the board")
            path = folder / e["image"]
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if img is None:
                raise CalibrationError(f"{where}: cannot read image {path}")
            det = detect_board(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), board, intr, dist)
            if det is None:
                notes.append(f"sample {i} ({e['image']}): board not found, skipped")
                continue
            b = det.T_camera_board
        else:
            raise CalibrationError(f"{where}: needs 'image' or 'T_camera_board'")
        A.append(a)
        B.append(b)
    return np.asarray(A).reshape(-1, 4, 4), np.asarray(B).reshape(-1, 4, 4), notes, meta


def calibrate_from_folder(folder: str | os.PathLike, mode: str | None = None,
                          board: BoardSpec | None = None, method: str = "auto"
                          ) -> tuple[HandEyeCalibration, list[str]]:
    """:func:`read_samples` + :func:`solve_hand_eye`; ``mode``/``board`` default to what
    ``samples.json`` records.  Returns (calibration, notes)."""
    folder = Path(folder)
    index = folder / "samples.json"
    # bounded as every reader (MAX_SIDE_FILE_BYTES, MAX_JSON_DEPTH); read_samples says what
    # a missing one should hold
    probe = _read_json(index, f"{index} not found", str(index)) if index.is_file() else {}
    if isinstance(probe, dict):
        if board is None and probe.get("board"):
            board = BoardSpec.from_dict(probe["board"])
        if mode is None:
            mode = probe.get("mode")
    A, B, notes, _ = read_samples(folder, board)
    cal = solve_hand_eye(A, B, mode or "eye_to_hand", method, board)
    meta = dict(cal.meta, samples=str(folder), skipped=len(notes))
    return HandEyeCalibration(cal.mode, cal.T_camera, cal.T_board, cal.method, cal.residual,
                              cal.n_samples, cal.board, meta), notes


def collect_samples(robot: Any, camera: Any, board: BoardSpec, folder: str | os.PathLike,
                    mode: str = "eye_to_hand", poses: Sequence[np.ndarray] | None = None,
                    count: int = 15, wait: Callable[[int], bool] | None = None,
                    settle_s: float = 0.5, linear: bool = False,
                    log: Callable[[str], None] = print) -> Path:
    """Record calibration samples: robot pose + camera image (+ board check) per station.

    With ``poses`` (T_base_tcp list), the robot moves to each (safety-checked, ``moveJ`` by
    default) and waits ``settle_s``; otherwise ``wait(i)`` is called before each of ``count``
    captures (the CLI asks you to jog the robot and press Enter; return False to stop).
    Images go to ``folder/image_NNN.png`` and the index to ``folder/samples.json`` after every
    sample, with ``camera.json``, so an interrupted session can still be solved.
    """
    import time

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    intr = camera.intrinsics
    intr.to_json(folder / "camera.json")
    samples: list[dict[str, Any]] = []
    stations = list(poses) if poses is not None else [None] * int(count)
    for i, target in enumerate(stations):
        if target is not None:
            robot.move_to(target, linear=linear)
            time.sleep(settle_s)
        elif wait is not None and not wait(i):
            break
        frame = camera.read()
        T = robot.current_pose()
        if frame.rgb is None:
            raise CalibrationError("board detection needs a colour image")
        det = detect_board(frame.rgb, board, intr)
        name = f"image_{i:03d}.png"
        cv2.imwrite(str(folder / name), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
        entry: dict[str, Any] = {"image": name, "T_base_tcp": T.tolist(),
                                 "tcp_pose": to_pose_vector(T)}
        if det is None:
            log(f"sample {i}: board NOT found (kept the image; it will be skipped)")
        else:
            entry["reprojection_px"] = det.reprojection_px
            log(f"sample {i}: board found, {len(det.image_points)} corners, reprojection "
                f"{det.reprojection_px:.2f} px")
        samples.append(entry)
        index = {"mode": _mode(mode), "board": board.to_dict(), "samples": samples}
        (folder / "samples.json").write_text(json.dumps(index, indent=2) + "\n")
    return folder
