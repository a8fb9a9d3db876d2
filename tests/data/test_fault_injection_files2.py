"""Fault injection, files (issue 24, second part): what egagrasp writes respects the umask,
and every label or sidecar file it reads is read with a bound.

* Files written through :func:`egagrasp.fileio.atomic_write` (labels, sidecars, captured
  frames, ``camera.json``, checkpoints) get ``0666 & ~umask`` like any plain ``open()``, under
  two umasks — not ``mkstemp``'s 0600; a file that is replaced keeps its mode.
* A label or sidecar file that is a symlink to ``/dev/zero`` (which reports 0 bytes) or a
  real file above :data:`egagrasp.fileio.MAX_SIDE_FILE_BYTES` is refused by name, with the
  bound in the message, through each reader (grasp txt, ``camera.json``, ``_labels.json``,
  the folder dataset that ``train`` opens) — instead of growing until the kernel kills it.
  Reading ``/dev/zero`` unbounded would never end, so "refused at all" already proves the
  bound; the address-space limit of the subprocess case makes sure it stays small.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from egagrasp import fileio
from egagrasp.data import io
from egagrasp.data.frames import FrameFiles, find_frames, read_camera_dict, write_frame
from egagrasp.errors import DatasetError

pytestmark = pytest.mark.fault

LIMIT = 16 << 20  # the stated bound (16 MiB)
UMASKS = (0o022, 0o077, 0o002)


@pytest.fixture
def umask():
    """``umask(value)``: set the process umask for the test, restored afterwards."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda value: os.umask(value)
    os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


# ----------------------------------------------------------------------- modes and umask


@pytest.mark.parametrize("mask", UMASKS)
def test_atomic_write_respects_the_umask(tmp_path, umask, mask):
    umask(mask)
    path = fileio.atomic_write_bytes(tmp_path / "new.txt", b"x")
    plain = tmp_path / "plain.txt"
    plain.write_bytes(b"x")  # what open() gives under the same umask
    assert _mode(path) == 0o666 & ~mask == _mode(plain)


@pytest.mark.parametrize("mask", UMASKS[:2])
def test_every_kind_of_file_written_respects_the_umask(tmp_path, umask, mask):
    """Captured frames + camera.json, labels + sidecar, a checkpoint."""
    import torch

    from egagrasp import models
    from egagrasp.camera import CameraIntrinsics
    from egagrasp.preprocessing import Preprocessing

    umask(mask)
    intr = CameraIntrinsics(32, 24, 30.0, 30.0, 16.0, 12.0)
    rgb = np.zeros((24, 32, 3), np.uint8)
    depth = np.full((24, 32), 0.5)
    ff = write_frame(tmp_path / "frames", rgb, depth, intr)
    ff.write_grasps(np.array([[10.0, 10.0, 0.0, 8.0, 4.0]]))
    ff.write_sidecar({"user": "t"})
    torch.manual_seed(0)
    ckpt = models.save(models.build("eganet", base_channels=4), tmp_path / "net.pt",
                       Preprocessing(input_size=32))
    written = [*sorted((tmp_path / "frames").iterdir()), ckpt]
    assert {p.name for p in written} >= {"camera.json", "frame_000000_RGB.png",
                                         "frame_000000_depth.png", "frame_000000_grasps.txt",
                                         "frame_000000_labels.json", "net.pt"}
    assert {p.name: oct(_mode(p)) for p in written} == {p.name: oct(0o666 & ~mask)
                                                       for p in written}
    assert not [p for p in tmp_path.rglob(".*.tmp")]  # no temp file left behind


@pytest.mark.parametrize("mask", UMASKS[:2])
def test_depth_tiffs_respect_the_umask(tmp_path, umask, mask):
    """io.write_depth (Cornell's converted depth) writes through its own temp file."""
    from egagrasp.data.io import write_depth

    umask(mask)
    path = write_depth(tmp_path / "pcd0100d.tiff", np.full((4, 5), 0.7, np.float32))
    assert _mode(path) == 0o666 & ~mask


def test_a_replaced_file_keeps_its_mode(tmp_path, umask):
    umask(0o022)
    path = tmp_path / "keep.txt"
    path.write_bytes(b"old")
    os.chmod(path, 0o640)
    fileio.atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"new" and _mode(path) == 0o640


# ---------------------------------------------------------------------- bounded readers


def _frame(folder, prefix="frame_000000"):
    """A real little frame folder (one frame, its camera.json)."""
    from egagrasp.camera import CameraIntrinsics

    intr = CameraIntrinsics(32, 24, 30.0, 30.0, 16.0, 12.0)
    return write_frame(folder, np.zeros((24, 32, 3), np.uint8), np.full((24, 32), 0.5), intr,
                       prefix=prefix)


def _dev_zero(path):
    path.unlink(missing_ok=True)
    path.symlink_to("/dev/zero")
    return path


def _too_large(path):
    """A real regular file one byte over the bound (sparse: no disk used)."""
    path.unlink(missing_ok=True)
    with open(path, "wb") as f:
        f.truncate(LIMIT + 1)
    return path


FAULTS = {"dev-zero": _dev_zero, "too-large": _too_large}


def _refused(exc, path):
    msg = str(exc)
    assert str(path) in msg, msg
    assert "16 MiB" in msg and "too large" in msg, msg


@pytest.mark.parametrize("fault", FAULTS)
def test_a_huge_grasp_file_is_refused_by_name(tmp_path, fault):
    ff = _frame(tmp_path)
    path = FAULTS[fault](ff.grasps)
    for read in (lambda: io.read_jacquard_grasps(path), lambda: io.read_text(path)):
        with pytest.raises(DatasetError) as exc:
            read()
        _refused(exc.value, path)


@pytest.mark.parametrize("fault", FAULTS)
def test_a_huge_camera_json_is_refused_by_name(tmp_path, fault):
    _frame(tmp_path)
    path = FAULTS[fault](tmp_path / "camera.json")
    with pytest.raises(DatasetError) as exc:
        read_camera_dict(path)
    _refused(exc.value, path)


def test_a_frames_huge_files_are_refused_by_name(tmp_path):
    """Through :class:`FrameFiles` (what ``label``, ``predict`` and ``data`` use): a grasp
    file, a failed-grasp file, the sidecar and camera.json one byte over the bound."""
    for name, read in (("grasps", lambda ff: ff.read_grasps()),
                       ("failed", lambda ff: ff.read_grasps("failed")),
                       ("sidecar", lambda ff: ff.read_sidecar()),
                       ("camera", lambda ff: ff.read())):
        ff = _frame(tmp_path / name)
        path = _too_large(ff.folder / "camera.json" if name == "camera" else
                          getattr(ff, name))
        with pytest.raises(DatasetError) as exc:
            read(ff)
        _refused(exc.value, path)


def test_a_frames_links_to_dev_zero_are_not_read(tmp_path):
    """FrameFiles reads regular files only: links to /dev/zero read as absent (at once)."""
    ff = _frame(tmp_path)
    for p in (ff.grasps, ff.failed, ff.sidecar, ff._p("_camera.json")):
        _dev_zero(p)
    assert len(ff.read_grasps()) == 0 and len(ff.read_grasps("failed")) == 0
    assert ff.read_sidecar() == {} and ff.camera == tmp_path / "camera.json"


@pytest.mark.parametrize("fault", FAULTS)
def test_a_huge_cornell_label_is_refused_by_name(tmp_path, fault):
    path = FAULTS[fault](tmp_path / "pcd0100cpos.txt")
    with pytest.raises(DatasetError) as exc:
        io.read_cornell_rectangles(path)
    _refused(exc.value, path)


def test_a_label_file_at_the_bound_is_read(tmp_path):
    """The bound is not off by one: exactly 16 MiB of one label line and blanks is read."""
    path = tmp_path / "x_grasps.txt"
    line = b"10;10;0;8;4\n"
    path.write_bytes(line + b"\n" * (LIMIT - len(line)))
    assert path.stat().st_size == LIMIT
    grasps, _ = io.read_jacquard_grasps(path)
    assert grasps.shape == (1, 5)


@pytest.mark.parametrize("fault", FAULTS)
def test_the_folder_dataset_refuses_a_huge_grasp_file_by_name(tmp_path, fault):
    """``train --dataset folder`` on a folder whose second label is /dev/zero."""
    from egagrasp.data.folder import FolderDataset

    data = tmp_path / "data"
    _frame(data, "frame_000000").write_grasps(np.array([[10.0, 10.0, 0.0, 8.0, 4.0]]))
    path = FAULTS[fault](_frame(data, "frame_000001").grasps)
    with pytest.raises(DatasetError) as exc:
        FolderDataset(data, cache_dir=tmp_path / "cache")
    _refused(exc.value, path)


def test_train_on_a_dev_zero_label_stops_with_the_file_named(tmp_path):
    """The issue's reproduction: ``egagrasp train --dataset folder`` in a subprocess whose
    address space is capped at 3 GiB (it grew to 24 GB before): a clear error, exit 2."""
    data = tmp_path / "data"
    _frame(data, "frame_000000").write_grasps(np.array([[10.0, 10.0, 0.0, 8.0, 4.0]]))
    bad = _dev_zero(_frame(data, "frame_000001").grasps)
    argv = ["train", "--dataset", "folder", "--root", str(data), "--cache-dir",
            str(tmp_path / "cache"), "--model", "eganet", "--model-option", "base_channels=4",
            "--input-size", "32", "--epochs", "1", "--out", str(tmp_path / "run"),
            "--no-progress", "--no-tensorboard"]
    code = textwrap.dedent(f"""
        import resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
        from egagrasp.cli.main import main
        sys.exit(main({argv!r}))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 2, r.stderr[-3000:]
    assert str(bad) in r.stderr and "16 MiB" in r.stderr, r.stderr[-3000:]
    assert "Traceback" not in r.stderr


def test_find_frames_and_a_label_file_that_is_a_fifo_do_not_block(tmp_path):
    """A FIFO named like a label is not a regular file: not read (no reader blocks on it)."""
    ff = _frame(tmp_path)
    os.mkfifo(ff.grasps)
    assert len(ff.read_grasps()) == 0 and len(find_frames(tmp_path)) == 1
    assert ff.read_sidecar() == {}


def test_a_sidecar_that_is_not_json_still_reads_as_empty(tmp_path):
    """Control: the bound changed nothing for small damaged sidecars (read as {})."""
    ff = _frame(tmp_path)
    ff.sidecar.write_text("{not json")
    assert ff.read_sidecar() == {}
    ff.sidecar.write_text(json.dumps({"user": "a"}))
    assert FrameFiles(ff.folder, ff.prefix).read_sidecar() == {"user": "a"}

