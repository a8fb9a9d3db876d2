"""Fault injection, ``CameraIntrinsics.from_json`` (issue 24, the readers it missed): a camera
file is read with the bound of every sidecar reader (16 MiB, 64 levels of nesting) and must
hold one JSON object of finite numbers; every refusal is a DatasetError (a ValueError) that
names the file and, where one is at fault, the key.  The real tabletop camera file and a
written one are the controls."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.errors import DatasetError
from egagrasp.fileio import MAX_SIDE_FILE_BYTES, FileTooLargeError

pytestmark = pytest.mark.fault

GOOD = {"width": 640, "height": 480, "fx": 615.0, "fy": 610.0, "cx": 321.5, "cy": 238.2,
        "depth_scale": 0.001}


def _with(**changes) -> str:
    return json.dumps({**GOOD, **changes})


#: case → (the file's text, words of the refusal besides the file's name)
CASES = {
    "a JSON array": ("[615.0, 610.0, 321.5, 238.2]", "must hold a JSON object"),
    "a JSON string": ('"fx=615"', "must hold a JSON object"),
    "not JSON": ('{"width": 640,', "not JSON"),
    "nested 100 000 levels": ("[" * 100_000 + "]" * 100_000, "nests deeper than 64 levels"),
    "objects nested 5 000 levels": ('{"a": ' * 5000 + "1" + "}" * 5000,
                                    "nests deeper than 64 levels"),
    "fx a string": (_with(fx="615"), "fx must be a finite number"),
    "fy a boolean": (_with(fy=True), "fy must be a finite number"),
    "cx NaN": (_with(cx=float("nan")), "cx must be a finite number"),
    "cy Infinity": (_with(cy=float("inf")), "cy must be a finite number"),
    "fx beyond the float range": (_with(fx=10 ** 400), "fx must be a finite number"),
    "width 640.5": (_with(width=640.5), "width must be a positive whole number"),
    "height 0": (_with(height=0), "height must be a positive whole number"),
    "fx missing": (json.dumps({k: v for k, v in GOOD.items() if k != "fx"}),
                   "lacks intrinsics ['fx']"),
    "fx negative": (_with(fx=-615.0), "focal lengths must be positive"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_camera_file_is_refused_naming_the_file(case, tmp_path):
    text, words = CASES[case]
    path = tmp_path / "cam.json"
    path.write_text(text)
    with pytest.raises(DatasetError) as info:
        CameraIntrinsics.from_json(path)
    assert str(path) in str(info.value) and words in str(info.value), (case, info.value)
    assert isinstance(info.value, ValueError)  # what callers of a ValueError still catch


def test_a_file_over_the_bound_is_refused_without_being_parsed(tmp_path):
    path = tmp_path / "cam.json"
    pad = " " * (MAX_SIDE_FILE_BYTES + 1 - len(_with()))
    path.write_text(_with()[:-1] + pad + "}")  # valid JSON, one byte over the bound
    assert path.stat().st_size == MAX_SIDE_FILE_BYTES + 1
    with pytest.raises(FileTooLargeError, match="too large: more than 16 MiB") as info:
        CameraIntrinsics.from_json(path)
    assert info.value.path == path and "camera file" in str(info.value)


def test_a_link_to_dev_zero_is_refused_in_bounded_memory(tmp_path):
    """A camera file that is a link to /dev/zero (endless, reports size 0) is refused after
    reading at most the bound; run in a child process with a 2 GiB address-space limit so
    an unbounded read fails (MemoryError) instead of filling this machine's memory."""
    link = tmp_path / "camera.json"
    link.symlink_to("/dev/zero")
    script = textwrap.dedent(f"""
        import resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))
        from egagrasp.camera import CameraIntrinsics
        try:
            CameraIntrinsics.from_json({str(link)!r})
        except ValueError as exc:
            print("REFUSED", exc)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("REFUSED") and str(link) in out.stdout, out.stdout
    assert "too large: more than 16 MiB" in out.stdout, out.stdout


def test_missing_and_undecodable_files_name_the_file(tmp_path):
    with pytest.raises(DatasetError, match="no such file") as info:
        CameraIntrinsics.from_json(tmp_path / "missing.json")
    assert "missing.json" in str(info.value)
    path = tmp_path / "latin1.json"
    path.write_bytes(b'{"fx": "\xe9"}')
    with pytest.raises(DatasetError, match="cannot read camera file") as info:
        CameraIntrinsics.from_json(path)
    assert str(path) in str(info.value)


def test_good_camera_files_are_read(tmp_path, tabletop_dir):
    """Controls: the real tabletop camera file, a written one (with extra keys), integral
    floats for the size."""
    real = CameraIntrinsics.from_json(tabletop_dir / "camera.json")
    assert (real.width, real.height) == (1280, 720)
    k = CameraIntrinsics(640, 480, 615.0, 610.0, 321.5, 238.2)
    assert CameraIntrinsics.from_json(k.to_json(tmp_path / "a.json", depth_scale=0.001,
                                                note="extra keys are ignored")) == k
    (tmp_path / "b.json").write_text(_with(width=640.0, height=480.0))
    assert CameraIntrinsics.from_json(tmp_path / "b.json") == k
