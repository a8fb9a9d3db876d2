"""Fault injection, the hardware readers (issue 24, the readers it missed): the replay
camera's ``camera.json`` and the calibration folder's ``samples.json`` / ``camera.json`` are
read with the bound of every reader (16 MiB, 64 levels of nesting) and refused naming the
file, never parsed unbounded nor into a RecursionError; the replay camera's intrinsics go
through the shared check (:func:`egagrasp.data.checks.check_intrinsics`).  Real files in real folders; the clean folder is the control of each."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.data.checks import InputError
from egagrasp.errors import DatasetError
from egagrasp.fileio import MAX_SIDE_FILE_BYTES
from egagrasp.hardware.calibration import (
    CalibrationError,
    calibrate_from_folder,
    read_samples,
)
from egagrasp.hardware.poses import invert_transform, make_transform, to_pose_vector
from egagrasp.hardware.replay import ReplayCamera
from egagrasp.hardware.robot import top_down

pytestmark = pytest.mark.fault

DEEP = "[" * 100_000 + "]" * 100_000


def _big(valid_prefix: str = "") -> str:
    """A text one byte over the bound (starting with ``valid_prefix``)."""
    return valid_prefix + "x" * (MAX_SIDE_FILE_BYTES + 1 - len(valid_prefix))


# ----------------------------------------------------------------------------- replay


@pytest.fixture
def replay_dir(tabletop_dir, tmp_path):
    """A copy of the real tabletop replay folder, resized to 320×180 (light on CPUs)."""
    out = tmp_path / "replay"
    out.mkdir()
    rgb = cv2.imread(str(tabletop_dir / "color.png"), cv2.IMREAD_COLOR)
    depth = cv2.imread(str(tabletop_dir / "depth.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(out / "color.png"), cv2.resize(rgb, (320, 180),
                                                   interpolation=cv2.INTER_AREA))
    cv2.imwrite(str(out / "depth.png"), cv2.resize(depth, (320, 180),
                                                   interpolation=cv2.INTER_NEAREST))
    cam = json.loads((tabletop_dir / "camera.json").read_text())
    k = CameraIntrinsics.from_dict(cam).resized(320, 180)
    (out / "camera.json").write_text(json.dumps({**k.to_dict(),
                                                 "depth_scale": cam["depth_scale"]}))
    return out


def _edit(path, **changes):
    cam = json.loads(path.read_text())
    cam.update(changes)
    path.write_text(json.dumps(cam))


def test_the_clean_replay_folder_is_read(replay_dir):
    cam = ReplayCamera(replay_dir, loop=False)
    assert (cam.intrinsics.width, cam.intrinsics.height) == (320, 180)
    f = cam.read()
    assert f.depth.shape == (180, 320) and 0.2 < np.nanmedian(f.depth) < 2.0


@pytest.mark.parametrize("changes, words", [
    ({"cx": -5000}, "cx = -5000 is outside the image"),
    ({"fx": 1e-6}, "fx = 1e-06 px is implausible"),
], ids=["cx far outside", "fx 1e-6"])
def test_implausible_intrinsics_are_refused_for_the_frames_size(replay_dir, changes, words):
    _edit(replay_dir / "camera.json", **changes)
    with pytest.raises(InputError, match=words) as info:
        ReplayCamera(replay_dir)
    assert info.value.path == replay_dir / "camera.json"


@pytest.mark.parametrize("text, words", [
    (DEEP, "nests deeper than 64 levels"),
    ("[315.7, 315.6, 160.0, 90.0]", "must hold a JSON object"),
    ('{"fx": 315.7,', "cannot read camera file"),
    (_big('{"pad": "'), "too large: more than 16 MiB"),
], ids=["nested 100k", "a JSON array", "not JSON", "over 16 MiB"])
def test_a_bad_replay_camera_file_is_refused_naming_it(replay_dir, text, words):
    (replay_dir / "camera.json").write_text(text)
    with pytest.raises(DatasetError, match=words) as info:
        ReplayCamera(replay_dir)
    assert str(replay_dir / "camera.json") in str(info.value)


def test_a_camera_file_linked_to_a_device_is_refused_by_name(replay_dir):
    cam = replay_dir / "camera.json"
    cam.unlink()
    cam.symlink_to("/dev/zero")
    with pytest.raises(DatasetError, match="is not a regular file") as info:
        ReplayCamera(replay_dir)
    assert str(cam) in str(info.value)


# ------------------------------------------------------------------------ calibration

T_BASE_CAMERA = make_transform(np.array([np.pi, 0.0, 0.0]), [0.45, 0.0, 0.95])
T_TCP_BOARD = make_transform(np.array([0.0, 0.0, 0.3]), [0.01, -0.02, 0.03])


@pytest.fixture
def samples_dir(tmp_path):
    """A calibration folder of 8 eye-to-hand samples with board poses (no images) and a
    camera.json: a real solve."""
    rng = np.random.default_rng(3)
    folder = tmp_path / "samples"
    folder.mkdir()
    samples = []
    for _ in range(8):
        a = top_down(*rng.uniform([0.38, -0.08, 0.18], [0.52, 0.08, 0.32]),
                     yaw=rng.uniform(-0.8, 0.8)) @ make_transform(rng.normal(size=3) * 0.17)
        b = invert_transform(T_BASE_CAMERA) @ a @ T_TCP_BOARD
        samples.append({"tcp_pose": to_pose_vector(a), "T_camera_board": b.tolist()})
    (folder / "samples.json").write_text(json.dumps({"mode": "eye_to_hand",
                                                     "samples": samples}))
    CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5).to_json(folder / "camera.json")
    return folder


def test_the_clean_calibration_folder_is_solved(samples_dir):
    cal, notes = calibrate_from_folder(samples_dir)
    assert notes == [] and cal.n_samples == 8 and cal.mode == "eye_to_hand"
    assert np.allclose(cal.T_camera, T_BASE_CAMERA, atol=1e-6)


#: file → (its text, words of the refusal)
CALIBRATION_CASES = {
    "samples.json nested 100k": ("samples.json", DEEP, "nests deeper than 64 levels"),
    "samples.json not JSON": ("samples.json", '{"samples": [', "cannot read"),
    "samples.json over 16 MiB": ("samples.json", _big('{"samples": [] , "pad": "'),
                                 "too large: more than 16 MiB"),
    "camera.json nested 100k": ("camera.json", DEEP, "nests deeper than 64 levels"),
    "camera.json not JSON": ("camera.json", '{"fx": 600,', "cannot read camera file"),
    "camera.json over 16 MiB": ("camera.json", _big('{"pad": "'),
                                "too large: more than 16 MiB"),
    "camera.json a JSON array": ("camera.json", "[600, 600, 319.5, 239.5]",
                                 "must hold a JSON object"),
    "camera.json fx a string": ("camera.json", json.dumps(
        {"width": 640, "height": 480, "fx": "six hundred", "fy": 600, "cx": 319.5,
         "cy": 239.5}), "fx must be a finite number"),
    "camera.json cx NaN": ("camera.json", '{"width": 640, "height": 480, "fx": 600, '
                           '"fy": 600, "cx": NaN, "cy": 239.5}', "NaN"),
}


@pytest.mark.parametrize("case", list(CALIBRATION_CASES))
def test_a_bad_calibration_file_is_a_calibration_error_naming_it(samples_dir, case):
    name, text, words = CALIBRATION_CASES[case]
    (samples_dir / name).write_text(text)
    with pytest.raises(CalibrationError) as info:
        calibrate_from_folder(samples_dir)
    msg = str(info.value)
    assert words in msg and str(samples_dir / name) in msg, (case, msg)


def test_read_samples_refuses_the_same_camera_file(samples_dir):
    """read_samples (what calibrate_from_folder solves from) reads camera.json the same
    way."""
    (samples_dir / "camera.json").write_text(DEEP)
    with pytest.raises(CalibrationError, match="nests deeper"):
        read_samples(samples_dir)
