"""Fault injection, ``egagrasp capture`` (issue 24, second part): an ``--out`` that cannot be
a frame folder is refused before anything is written (no traceback, nothing created or
changed), and capturing again from ``--camera sim`` into the same folder continues the scenes
instead of writing byte-identical copies of the first frames.
"""

from __future__ import annotations

import hashlib

import pytest

from egagrasp.cli.main import main
from egagrasp.data.frames import find_frames

pytestmark = pytest.mark.fault


def _tree(folder):
    """{relative path: (kind, bytes)} of everything under ``folder``."""
    out = {}
    for p in sorted(folder.rglob("*")):
        kind = "dir" if p.is_dir() else "file"
        out[p.relative_to(folder).as_posix()] = (kind, p.read_bytes() if kind == "file" else b"")
    return out


def _capture(tabletop_dir, out, *extra):
    return main(["capture", "--camera", f"replay:{tabletop_dir}", "--out", str(out), *extra])


def test_out_naming_an_existing_file_is_refused(tabletop_dir, tmp_path, capsys):
    out = tmp_path / "frames.txt"
    out.write_bytes(b"my notes")
    before = _tree(tmp_path)
    assert _capture(tabletop_dir, out) == 2
    err = capsys.readouterr().err
    assert f"--out {out} is a file, not a folder" in err, err
    assert "Traceback" not in err
    assert _tree(tmp_path) == before


def test_out_below_a_file_is_refused(tabletop_dir, tmp_path, capsys):
    (tmp_path / "notes").write_bytes(b"x")
    before = _tree(tmp_path)
    assert _capture(tabletop_dir, tmp_path / "notes" / "frames") == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / 'notes'} is a file, not a folder" in err, err
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("name,existing", [
    ("frame_000000_RGB.png", 0),        # the first frame's colour file
    ("frame_000000_depth.png", 0),
    ("camera.json", 0),                 # written with the first frame
    ("frame_000001_RGB.png", 1),        # the next frame of a folder that has one
    ("frame_000000_camera.json", 0),
    ("frame_000003_depth.png", 1),      # one a later frame of the run would write
])
def test_a_directory_named_like_a_frame_is_refused_before_writing(tabletop_dir, tmp_path,
                                                                  capsys, name, existing):
    out = tmp_path / "frames"
    out.mkdir()
    for _ in range(existing):
        assert _capture(tabletop_dir, out) == 0
    capsys.readouterr()
    (out / name).mkdir()
    before = _tree(tmp_path)
    assert _capture(tabletop_dir, out, "--count", "3") == 2
    err = capsys.readouterr().err
    assert f"{out / name} is a directory" in err, err
    assert "Traceback" not in err
    assert _tree(tmp_path) == before  # camera.json included: nothing written


def test_a_clean_folder_still_captures(tabletop_dir, tmp_path):
    """Control: the same harness on a clean folder writes the frame and camera.json; an
    unrelated sub-folder is no obstacle."""
    out = tmp_path / "frames"
    (out / "notes").mkdir(parents=True)
    assert _capture(tabletop_dir, out) == 0
    assert {"camera.json", "frame_000000_RGB.png", "frame_000000_depth.png"} <= set(_tree(out))


def _digests(folder):
    return {f.prefix: hashlib.sha256(f.depth.read_bytes() + f.rgb.read_bytes()).hexdigest()
            for f in find_frames(folder)}


def test_capturing_again_from_sim_continues_the_scenes(tmp_path, capsys):
    """The issue's reproduction: two ``--camera sim`` captures into one folder wrote
    byte-identical copies (the seed restarted).  Scenes continue from the number of frames
    already there: capturing 1 + 1 shows the scenes that capturing 2 at once shows."""
    pytest.importorskip("pybullet")
    sim = ["capture", "--camera", "sim", "--sim-layout", "isolated", "--sim-kinds", "box,cyl"]
    out = tmp_path / "again"
    for _ in range(3):
        assert main([*sim, "--count", "1", "--out", str(out), "--json"]) == 0
    once = tmp_path / "once"
    assert main([*sim, "--count", "3", "--out", str(once), "--json"]) == 0
    capsys.readouterr()
    digests = _digests(out)
    assert list(digests) == ["frame_000000", "frame_000001", "frame_000002"]
    assert len(set(digests.values())) == 3, "capturing again wrote copies of earlier frames"
    # the same scenes as one capture of three: opaque colour images are noise-free and
    # equal byte for byte (the depth's stereo noise is drawn afresh by each capture)
    for a, b in zip(find_frames(out), find_frames(once), strict=True):
        assert a.rgb.read_bytes() == b.rgb.read_bytes(), a.prefix
