"""Fault injection, ``capture --camera replay:DIR`` (issue 24): a replay folder built from the
real tabletop frame, one file damaged per case.  A frame the shared checks
(:mod:`egagrasp.data.checks`) refuse is never written: one line names its file and why, the
summary counts it by reason, and the exit status is 1 when nothing was written; a camera.json
that cannot describe the frames stops the capture before any frame (exit status 2, one line
naming it, no traceback).  The clean folder is the control."""

from __future__ import annotations

import json
import re
import shutil
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from egagrasp.cli.main import main
from egagrasp.data.frames import find_frames
from egagrasp.hardware.replay import ReplayCamera

pytestmark = pytest.mark.fault


def _replay(tabletop_dir: Path, dst: Path, n: int = 1) -> Path:
    """A replay folder of ``n`` copies of the tabletop frame (``color_00000i.png`` …)."""
    dst.mkdir(parents=True)
    shutil.copy(tabletop_dir / "camera.json", dst / "camera.json")
    for i in range(n):
        shutil.copy(tabletop_dir / "color.png", dst / f"color_{i:06d}.png")
        shutil.copy(tabletop_dir / "depth.png", dst / f"depth_{i:06d}.png")
    return dst


def _units(d: Path, i: int = 0) -> np.ndarray:
    return cv2.imread(str(d / f"depth_{i:06d}.png"), cv2.IMREAD_UNCHANGED)


def _tiff(d: Path, values: np.ndarray, i: int = 0) -> None:
    (d / f"depth_{i:06d}.png").unlink()
    tifffile.imwrite(d / f"depth_{i:06d}.tiff", values.astype(np.float32))


def _capture(src: Path, out: Path, capsys, *extra: str) -> tuple[int, str, str]:
    rc = main(["capture", "--camera", f"replay:{src}", "--out", str(out), *extra])
    c = capsys.readouterr()
    return rc, c.out, c.err


def test_the_clean_folder_is_captured(tabletop_dir, tmp_path, capsys):
    src = _replay(tabletop_dir, tmp_path / "src", 2)
    rc, out, err = _capture(src, tmp_path / "out", capsys, "--count", "2")
    assert rc == 0, err
    assert len(find_frames(tmp_path / "out")) == 2
    assert "depth 0." in out and "skipped" not in out + err  # metres, nothing skipped


#: case → (damage(folder), the file named, words of the refusal, the reason counted)
FRAME_CASES = {
    "float32 TIFF in millimetres (written as 100 % holes)": (
        lambda d: _tiff(d, _units(d).astype(np.float32)), "depth_000000.tiff",
        "looks like millimetres (median 451)", "depth_implausible"),
    "all-zero depth (captured as depth nan–nan m)": (
        lambda d: cv2.imwrite(str(d / "depth_000000.png"), np.zeros_like(_units(d))),
        "depth_000000.png", "has no valid pixel (all 0/NaN)", "depth_without_pixels"),
    "all-NaN float TIFF": (
        lambda d: _tiff(d, np.full(_units(d).shape, np.nan)), "depth_000000.tiff",
        "has no valid pixel", "depth_without_pixels"),
    "8-bit depth PNG": (
        lambda d: cv2.imwrite(str(d / "depth_000000.png"),
                              np.clip(_units(d) // 16, 0, 255).astype(np.uint8)),
        "depth_000000.png", "integer depth must be 16-bit", "depth_implausible"),
    "camera.json of another camera's size": (
        lambda d: (d / "camera.json").write_text(json.dumps(
            {**json.loads((d / "camera.json").read_text()), "width": 640})),
        "camera.json", "width = 640 but the image is 1280×720", "size_mismatch"),
    "truncated colour PNG": (
        lambda d: (d / "color_000000.png").write_bytes(
            (d / "color_000000.png").read_bytes()[:1000]),
        "color_000000.png", "cannot read RGB image", "unreadable_file"),
}


@pytest.mark.parametrize("case", list(FRAME_CASES))
def test_a_refused_frame_is_not_written_and_is_counted(case, tabletop_dir, tmp_path, capsys):
    damage, file, words, reason = FRAME_CASES[case]
    src = _replay(tabletop_dir, tmp_path / "src")
    damage(src)
    out = tmp_path / "out"
    rc, text, err = _capture(src, out, capsys)
    assert rc == 1, (case, text, err)
    assert "Traceback" not in err
    line = [ln for ln in err.splitlines() if ln.startswith("skipped a frame:")]
    assert len(line) == 1 and file in line[0] and words in line[0], (case, err)
    assert f"wrote 0 frame(s) to {out}; skipped 1 ({reason} 1)" in text, text
    assert not re.search(r"depth (nan|[\d.]+)–", text), text  # no "depth nan–nan m"
    assert not (out.is_dir() and find_frames(out))


def test_one_bad_frame_of_three_is_skipped_the_others_written(tabletop_dir, tmp_path, capsys):
    src = _replay(tabletop_dir, tmp_path / "src", 3)
    cv2.imwrite(str(src / "depth_000001.png"), np.zeros_like(_units(src, 1)))
    rc, text, err = _capture(src, tmp_path / "out", capsys, "--json", "--count", "3")
    assert rc == 0, err
    res = json.loads(text)
    assert res["frames"] == ["frame_000000", "frame_000001"]
    assert res["skipped"] == {"depth_without_pixels": 1}
    assert "depth_000001.png has no valid pixel" in err
    written = find_frames(tmp_path / "out")
    assert len(written) == 2 and all(np.isfinite(f.read()[1]).mean() > 0.8 for f in written)


#: camera.json case → (its content, words of the refusal)
CAMERA_CASES = {
    "a JSON list (TypeError traceback)": ("[631.5, 631.2, 638.4, 366.5]",
                                          "must hold a JSON object, got list"),
    "a JSON string": ('"fx=631"', "must hold a JSON object, got str"),
    "cx = -5000": ({"cx": -5000}, "cx = -5000 is outside the image"),
    "fx = fy = 1e-6": ({"fx": 1e-6, "fy": 1e-6}, "fx = 1e-06 px is implausible"),
    "fx a list": ({"fx": [631.5]}, "fx must be a number (pixels), got [631.5]"),
    "no cy": ({"cy": None}, "cy must be a number (pixels), got None"),
}


@pytest.mark.parametrize("case", list(CAMERA_CASES))
def test_a_bad_camera_json_stops_before_any_frame(case, tabletop_dir, tmp_path, capsys):
    content, words = CAMERA_CASES[case]
    src = _replay(tabletop_dir, tmp_path / "src")
    if isinstance(content, dict):
        cam = json.loads((src / "camera.json").read_text())
        cam.update(content)
        content = json.dumps(cam)
    (src / "camera.json").write_text(content)
    rc, text, err = _capture(src, tmp_path / "out", capsys)
    assert rc == 2, (case, text, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "camera.json" in err and words in err, (case, err)
    assert not (tmp_path / "out").is_dir() or not find_frames(tmp_path / "out")


def test_depth_a_depth_scale_cannot_hold_is_refused(tabletop_dir, tmp_path, capsys):
    """--depth-scale 1e-6: 16-bit micrometres end at 6.6 cm, so every reading of a table
    0.4–1.6 m away would be written as a hole."""
    src = _replay(tabletop_dir, tmp_path / "src")
    rc, text, err = _capture(src, tmp_path / "out", capsys, "--depth-scale", "1e-6")
    assert rc == 2 and "16-bit units of --depth-scale 1e-06 hold at most 0.066 m" in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "out").is_dir() or not find_frames(tmp_path / "out")


def test_a_camera_giving_only_bad_frames_stops(tabletop_dir, tmp_path):
    from egagrasp.cli.capture_cmd import MAX_SKIPPED_IN_A_ROW, capture

    src = _replay(tabletop_dir, tmp_path / "src")
    cv2.imwrite(str(src / "depth_000000.png"), np.zeros_like(_units(src)))
    camera = ReplayCamera(src, loop=True)  # a live camera: frames never run out
    skipped: Counter = Counter()
    with pytest.raises(ValueError, match=rf"{MAX_SKIPPED_IN_A_ROW} frames in a row could not "
                                         r"be used .*no valid pixel.*is the camera working"):
        capture(camera, str(tmp_path / "out"), count=2, skipped=skipped)
    assert skipped == {"depth_without_pixels": MAX_SKIPPED_IN_A_ROW}
