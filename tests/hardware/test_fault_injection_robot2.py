"""Fault injection, robot files (issue 24, second part): calibration files with odd fields,
absurd translations, files nested too deeply or too large, built on the fly as real files.

Every case must be refused at load with one line naming the file and the key — a
CalibrationError from :func:`~egagrasp.hardware.calibration.load_calibration`, a ValueError
from :func:`~egagrasp.pipeline.loop.read_cell`, a SafetyError from
:meth:`SafetyLimits.from_file` — never a TypeError/KeyError/RecursionError traceback, and a
1e308 m camera is refused before the robot goes home (``egagrasp run`` with the dry-run
robot).  The clean files go through the same harness as controls.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from egagrasp.hardware.calibration import (
    CalibrationError,
    HandEyeCalibration,
    Residual,
    load_calibration,
)
from egagrasp.hardware.robot import SafetyError, SafetyLimits
from egagrasp.pipeline.loop import read_cell
from helpers import set_at, write_mutated_json

pytestmark = pytest.mark.fault

T_CAM = [[1.0, 0.0, 0.0, 0.5], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.9],
         [0.0, 0.0, 0.0, 1.0]]
T_BOARD = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.1],
           [0.0, 0.0, 0.0, 1.0]]
RESIDUAL = {"translation_mm_rms": 0.8, "rotation_deg_rms": 0.1, "translation_mm_max": 1.5,
            "rotation_deg_max": 0.3, "translation_mm": [0.5, 1.5], "rotation_deg": [0.1, 0.3]}
GOOD_CAL = {"format": "egagrasp-handeye", "version": 1, "mode": "eye_to_hand",
            "T_base_camera": T_CAM, "T_tcp_board": T_BOARD, "method": "park",
            "residual": RESIDUAL, "n_samples": 2,
            "board": {"kind": "charuco", "cols": 7, "rows": 5, "square_m": 0.04,
                      "marker_m": 0.03, "dictionary": "DICT_5X5_100"},
            "created": "2026-01-31T12:00:00+00:00", "meta": {"samples": "cal/"}}


def _with(path: str, value):
    """GOOD_CAL with the value at ``path`` (``residual.x``, ``T_base_camera.0.3``) set;
    ``...`` removes the key."""
    return lambda cal: set_at(cal, path, value)


def _text(text: str):
    return lambda cal: text


def _nest_value(cal, key, depth):
    """GOOD_CAL text with ``key``'s value nested ``depth`` lists deep."""
    marker = '"__NEST__"'
    cal[key] = "__NEST__"
    return json.dumps(cal).replace(marker, "[" * depth + "]" * depth)


# (case id, mutation of GOOD_CAL → dict or text, text the refusal must contain)
CAL_CASES = [
    # the odd optional fields
    ("n_samples [1]", _with("n_samples", [1]), "n_samples"),
    ("residual 'abc'", _with("residual", "abc"), "residual"),
    ("residual {x: 1}", _with("residual", {"x": 1}), "residual"),
    ("meta [1, 2]", _with("meta", [1, 2]), "meta"),
    # more of the same kind
    ("n_samples 'abc'", _with("n_samples", "abc"), "n_samples"),
    ("n_samples -1", _with("n_samples", -1), "n_samples"),
    ("n_samples 1.5", _with("n_samples", 1.5), "n_samples"),
    ("n_samples true", _with("n_samples", True), "n_samples"),
    ("n_samples 1e12", _with("n_samples", 10 ** 12), "n_samples"),
    ("residual [1]", _with("residual", [1]), "residual"),
    ("residual rms 'a'", _with("residual.translation_mm_rms", "a"),
     "residual.translation_mm_rms"),
    ("residual rms -1", _with("residual.rotation_deg_rms", -1.0), "residual.rotation_deg_rms"),
    ("residual rms missing", _with("residual.translation_mm_max", ...),
     "translation_mm_max"),
    ("residual list 'abc'", _with("residual.translation_mm", "abc"),
     "residual.translation_mm"),
    ("residual list of dicts", _with("residual.rotation_deg", [{"a": 1}]),
     "residual.rotation_deg[0]"),
    ("residual rms NaN", lambda cal: json.dumps(cal).replace("0.8", "NaN", 1),
     "residual.translation_mm_rms is NaN"),
    ("meta 'x'", _with("meta", "x"), "meta"),
    ("meta 5", _with("meta", 5), "meta"),
    ("board 'x'", _with("board", "x"), "board"),
    ("board [1]", _with("board", [1]), "board"),
    ("board kind hexagon", _with("board.kind", "hexagon"), "board"),
    ("board cols 'a'", _with("board.cols", "a"), "board"),
    ("method 5", _with("method", 5), "method"),
    ("method [1]", _with("method", [1]), "method"),
    ("mode 5", _with("mode", 5), "mode"),
    ("mode sideways", _with("mode", "sideways"), "mode"),
    ("format 5", _with("format", 5), "format"),
    ("format other", _with("format", "other-handeye"), "format"),
    ("version 2", _with("version", 2), "version"),
    ("version '1'", _with("version", "1"), "version"),
    ("created 5", _with("created", 5), "created"),
    ("unknown key", _with("T_base_camrea", T_CAM), "T_base_camrea"),
    ("the other mode's key", _with("T_tcp_camera", T_CAM), "T_tcp_camera"),
    # transforms
    ("translation 1e308", _with("T_base_camera.0.3", 1e308), "T_base_camera"),
    ("translation 11 m", _with("T_base_camera.2.3", 11.0), "T_base_camera"),
    ("translation -50 m", _with("T_base_camera.1.3", -50.0), "T_base_camera"),
    ("translation in mm", _with("T_base_camera.2.3", 900.0), "T_base_camera"),
    ("board translation 1e308", _with("T_tcp_board.0.3", 1e308), "T_tcp_board"),
    ("translation 400-digit integer", lambda cal: json.dumps(cal).replace(
        "0.9]", "1" + "0" * 400 + "]", 1), "T_base_camera[2][3]"),
    ("translation 1e999", lambda cal: json.dumps(cal).replace("0.9]", "1e999]", 1),
     "T_base_camera[2][3] is 1e999"),
    ("transform 'abc'", _with("T_base_camera", "abc"), "T_base_camera"),
    ("transform {x: 1}", _with("T_base_camera", {"x": 1}), "T_base_camera"),
    ("transform 3x3", _with("T_base_camera", [r[:3] for r in T_CAM[:3]]), "T_base_camera"),
    ("transform ragged", _with("T_base_camera.1", [0.0, 1.0]), "T_base_camera"),
    ("transform string entry", _with("T_base_camera.0.0", "1"), "T_base_camera[0][0]"),
    ("transform bool entry", _with("T_base_camera.0.0", True), "T_base_camera[0][0]"),
    ("transform null entry", _with("T_base_camera.3.3", None), "T_base_camera[3][3]"),
    ("transform scaled", _with("T_base_camera.0.0", 2.0), "T_base_camera"),
    ("transform missing", _with("T_base_camera", ...), "T_base_camera"),
    # the file itself
    ("a list", _text("[1, 2]"), "JSON object"),
    ("truncated", lambda cal: json.dumps(cal)[:60], "cannot read"),
    ("meta nested 5000 deep", lambda cal: _nest_value(cal, "meta", 5000), "nests deeper"),
    ("board nested 100000 deep", lambda cal: _nest_value(cal, "board", 100_000),
     "nests deeper"),
    ("nested 65 deep", lambda cal: _nest_value(cal, "meta", 65), "nests deeper than 64"),
]


def write_cal(tmp_path, make) -> str:
    return write_mutated_json(tmp_path / "cal.json", GOOD_CAL, make)


def test_a_clean_calibration_loads(tmp_path):
    """The control: the uncorrupted file loads, round-trips, and so does the minimal one."""
    cal = load_calibration(write_cal(tmp_path, lambda c: c))
    assert cal.mode == "eye_to_hand" and cal.n_samples == 2 and cal.method == "park"
    assert np.allclose(cal.T_base_camera(), T_CAM) and np.allclose(cal.T_board, T_BOARD)
    assert cal.residual == Residual(0.8, 0.1, 1.5, 0.3, [0.5, 1.5], [0.1, 0.3])
    assert cal.meta == {"samples": "cal/", "created": GOOD_CAL["created"]}
    back = load_calibration(cal.save(tmp_path / "again.json"))
    assert back.to_dict() == cal.to_dict()
    minimal = write_cal(tmp_path, lambda c: {"T_base_camera": T_CAM})
    assert load_calibration(minimal).method == "manual"
    eye_in_hand = write_cal(tmp_path, lambda c: {"T_tcp_camera": T_BOARD,
                                                 "T_base_board": T_CAM, "n_samples": 0,
                                                 "residual": None, "meta": None})
    assert load_calibration(eye_in_hand).mode == "eye_in_hand"
    at_bound = write_cal(tmp_path, _with("T_base_camera.0.3", -10.0))
    assert load_calibration(at_bound).T_camera[0, 3] == -10.0


@pytest.mark.parametrize("make, key", [c[1:] for c in CAL_CASES],
                         ids=[c[0] for c in CAL_CASES])
def test_odd_calibration_files_are_refused_naming_file_and_key(tmp_path, make, key):
    path = write_cal(tmp_path, make)
    with pytest.raises(CalibrationError) as err:
        load_calibration(path)
    msg = str(err.value)
    assert path in msg and key in msg, msg
    assert len(msg.splitlines()) == 1 and len(msg) < 1000, msg


def test_calibration_from_dict_names_the_source(tmp_path):
    with pytest.raises(CalibrationError) as err:
        HandEyeCalibration.from_dict({"T_base_camera": T_CAM, "meta": [1, 2]}, "cell A")
    assert str(err.value).startswith("cell A: meta")


@pytest.mark.parametrize("fault", ["dev-zero", "too-large"])
def test_huge_robot_files_are_refused_by_name(tmp_path, fault):
    """A calibration, cell and safety-limits file that is a link to /dev/zero or one byte
    over 16 MiB: refused naming the file and the bound (read with a bound)."""
    for name, load, error in (("cal.json", load_calibration, CalibrationError),
                              ("cell.json", read_cell, ValueError),
                              ("limits.json", SafetyLimits.from_file, SafetyError)):
        path = tmp_path / name
        if fault == "dev-zero":
            path.symlink_to("/dev/zero")
        else:
            with open(path, "wb") as f:
                f.truncate((16 << 20) + 1)
        with pytest.raises(error) as err:
            load(path)
        msg = str(err.value)
        assert str(path) in msg and "16 MiB" in msg and "too large" in msg, msg


CELL_CASES = [
    ("safety nested 5000 deep", lambda: '{"safety": {"table_z": ' + "[" * 5000 + "]" * 5000
     + "}}", "nests deeper"),
    ("loop nested 100000 deep", lambda: '{"loop": {"home": ' + "[" * 100_000
     + "]" * 100_000 + "}}", "nests deeper"),
    ("objects 3000 deep", lambda: '{"ur": ' + '{"a": ' * 3000 + "1" + "}" * 3000 + "}",
     "nests deeper"),
    ("65 levels", lambda: '{"realsense": {"x": ' + "[" * 63 + "]" * 63 + "}}",
     "nests deeper than 64"),
    ("table_z 400-digit integer", lambda: '{"safety": {"table_z": 1' + "0" * 400 + "}}",
     "safety.table_z is an integer of 401 digits"),
    ("home 400-digit integer", lambda: '{"loop": {"home": [1' + "0" * 400 + ", 0, 0.3]}}",
     "loop.home[0]"),
    ("home 1e308", lambda: '{"loop": {"home": [1e308, 0, 0.3]}}', "home"),
    ("place 20 m", lambda: '{"loop": {"place": [0.4, 20, 0.3]}}', "place"),
]


@pytest.mark.parametrize("make, key", [c[1:] for c in CELL_CASES],
                         ids=[c[0] for c in CELL_CASES])
def test_odd_cell_files_are_refused_naming_file_and_key(tmp_path, make, key):
    path = tmp_path / "cell.json"
    path.write_text(make())
    with pytest.raises(ValueError) as err:
        read_cell(path)
    msg = str(err.value)
    assert str(path) in msg and key in msg, msg
    assert len(msg.splitlines()) == 1 and len(msg) < 1000, msg


def test_deep_safety_limits_are_refused(tmp_path):
    path = tmp_path / "limits.json"
    path.write_text('{"safety": ' + "[" * 5000 + "]" * 5000 + "}")
    with pytest.raises(SafetyError) as err:
        SafetyLimits.from_file(path)
    assert str(path) in str(err.value) and "nests deeper" in str(err.value)
    path.write_text(json.dumps({"safety": {"max_speed": 0.2}}))  # control
    assert SafetyLimits.from_file(path).max_speed == 0.2


@pytest.mark.parametrize("value", [1e308, 11.0, -1e5])
def test_run_refuses_a_far_away_camera_before_anything_moves(tmp_path, value):
    """The issue's reproduction: ``egagrasp run --robot dry-run --calibration`` with a
    1e308 m camera translation; refused at load, before the network, camera or robot."""
    from egagrasp.cli import run_cmd

    cal = tmp_path / "cal.json"
    T = [row[:] for row in T_CAM]
    T[0][3] = value
    cal.write_text(json.dumps({"T_base_camera": T}))
    p = argparse.ArgumentParser()
    run_cmd.add_parser(p.add_subparsers())
    args = p.parse_args(["run", "--camera", f"replay:{tmp_path / 'no-such-folder'}",
                         "--robot", "dry-run", "--weights", str(tmp_path / "none.pt"),
                         "--calibration", str(cal), "--run-dir", str(tmp_path / "run")])
    with pytest.raises(CalibrationError) as err:
        args.func(args)
    assert str(cal) in str(err.value) and "T_base_camera translation x" in str(err.value)
    assert "±10 m" in str(err.value)
    assert not (tmp_path / "run").exists()
