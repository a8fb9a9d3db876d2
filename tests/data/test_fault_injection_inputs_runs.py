"""Fault injection, ``data from-runs`` (issue 24): a run folder of three attempts on the real
tabletop frame (scaled to 320×180), one attempt or row damaged per case.  The bad attempt is
skipped, warned about naming its file and counted by reason; the other two are converted
exactly as without it — never a traceback, never a half-written frame.  The clean run is the
control (three frames)."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.cli.main import main
from egagrasp.data.folder import FolderDataset
from egagrasp.data.frames import find_frames
from egagrasp.data.runs import RunDataWarning, from_runs
from egagrasp.engine.predict import read_frame

pytestmark = pytest.mark.fault

W, H = 320, 180
GRASPS = {0: [150.0, 90.0, 0.4, 30.0, 12.0], 1: [200.0, 60.0, -0.7, 24.0, 10.0],
          2: [90.0, 120.0, 1.2, 40.0, 15.0]}
OUTCOMES = {0: "success", 1: "failure", 2: "success"}


@pytest.fixture(scope="module")
def small_frame(tabletop_dir):
    """The real tabletop frame at 320×180: (rgb, depth m with NaN holes, intrinsics)."""
    rgb, depth, cam = read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                                 tabletop_dir / "camera.json")
    k = CameraIntrinsics.from_dict(cam).resized(W, H)
    rgb = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_AREA)
    depth = cv2.resize(depth, (W, H), interpolation=cv2.INTER_NEAREST)
    return rgb, depth, k


def _grasp(g):
    u, v, a, o, j = g
    return {"pixel": [u, v], "angle": a, "opening_px": o, "jaw_px": j, "score": 0.8}


def _arrays(small_frame) -> dict:
    rgb, depth, k = small_frame
    return {"depth": depth, "K": k.K, "image_size": np.array([W, H]), "rgb": rgb}


def make_run(folder: Path, small_frame, arrays=None, rows=None) -> Path:
    """A run folder as ``egagrasp run`` writes it: attempt_NNN.npz + attempts.jsonl.
    ``arrays``: {attempt: changes to its npz arrays}; ``rows``: {attempt: changes to its
    row} (a value None removes the key; a row may be replaced whole by a non-dict)."""
    folder.mkdir(parents=True)
    lines = []
    for i in range(3):
        a = {**_arrays(small_frame), **(arrays or {}).get(i, {})}
        np.savez_compressed(folder / f"attempt_{i:03d}.npz",
                            **{k: v for k, v in a.items() if v is not None})
        row = {"attempt": i, "time": f"2024-01-01T00:00:0{i}", "outcome": OUTCOMES[i],
               "frame": f"attempt_{i:03d}.npz", "grasp": _grasp(GRASPS[i])}
        change = (rows or {}).get(i, {})
        if isinstance(change, dict):
            row.update(change)
        else:
            row = change
        lines.append(json.dumps(row))
    (folder / "attempts.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def convert(runs, out: Path):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = from_runs(runs, out)
    return res, [str(w.message) for w in caught if issubclass(w.category, RunDataWarning)]


def _check_converted(out: Path, attempts: list[int], small_frame) -> None:
    """The frames of ``attempts`` are there, with their labels and the frame's pixels."""
    rgb, depth, k = small_frame
    ds = FolderDataset(out, cache=False)
    by_id = {Path(it.item_id).name.split("_grasps")[0]: it for it in ds.items}
    assert sorted(by_id) == [f"run_{i:04d}" for i in attempts], sorted(by_id)
    for i in attempts:
        it = by_id[f"run_{i:04d}"]
        labels = it.grasps if OUTCOMES[i] == "success" else it.negatives
        assert np.allclose(labels, [GRASPS[i]], atol=0.01), (i, labels)
    for f in find_frames(out):
        r, d, intr = f.read()
        assert np.array_equal(r, rgb) and intr == k
        assert np.allclose(d, depth, atol=6e-4, equal_nan=True)


def test_the_clean_run_gives_three_frames(tmp_path, small_frame):
    res, messages = convert([make_run(tmp_path / "run", small_frame)], tmp_path / "out")
    assert (res["frames"], res["positives"], res["negatives"], res["skipped"]) == (3, 2, 1, {})
    assert not messages
    _check_converted(tmp_path / "out", [0, 1, 2], small_frame)


def _truncate(path: Path, keep: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _mm(small_frame):
    return small_frame[1] * 1000


#: case → (arrays changes, row changes, file-level damage(run), reason, words of the warning)
CASES = {
    "truncated attempt_001.npz (BadZipFile)": (
        None, None, lambda r: _truncate(r / "attempt_001.npz", 0.5), "unreadable_file",
        "attempt_001.npz: truncated or corrupt"),
    "zero-byte attempt_001.npz": (
        None, None, lambda r: _truncate(r / "attempt_001.npz", 0.0), "unreadable_file",
        "attempt_001.npz: empty file (0 bytes)"),
    "attempt_001.npz is text": (
        None, None, lambda r: (r / "attempt_001.npz").write_text("not an archive"),
        "unreadable_file", "attempt_001.npz: truncated or corrupt"),
    "attempt_001.npz missing": (
        None, None, lambda r: (r / "attempt_001.npz").unlink(), "unreadable_file",
        "attempt_001.npz: no such file"),
    "no K in the npz": (
        {1: {"K": None}}, None, None, "unreadable_file", "lacks the arrays ['K']"),
    "a 2×2 K (IndexError)": (
        {1: {"K": np.eye(2)}}, None, None, "intrinsics_implausible",
        "K must be the 3×3 camera matrix, got float64 of shape [2, 2]"),
    "NaN in K": (
        {1: {"K": np.array([[np.nan, 0, 160], [0, 158, 90], [0, 0, 1.0]])}}, None, None,
        "intrinsics_implausible", "K's fx must be a number (pixels), got nan"),
    "K with cx = -5000": (
        {1: {"K": np.array([[158.0, 0, -5000], [0, 158, 90], [0, 0, 1]])}}, None, None,
        "intrinsics_implausible", "K's cx = -5000 is outside the image"),
    "K with fx = 1e-6": (
        {1: {"K": np.array([[1e-6, 0, 160], [0, 1e-6, 90], [0, 0, 1]])}}, None, None,
        "intrinsics_implausible", "K's fx = 1e-06 px is implausible for a 320×180 image"),
    "image_size of zeros": (
        {1: {"image_size": np.array([0, 0])}}, None, None, "intrinsics_implausible",
        "image_size must be two positive integers"),
    "depth of another shape": (
        {1: {"depth": np.ones((90, 160), np.float32), "rgb": None}}, None, None,
        "size_mismatch", "depth is 160×90 but image_size says 320×180"),
    "rgb of another shape": (
        {1: {"rgb": np.zeros((90, 160, 3), np.uint8)}}, None, None, "size_mismatch",
        "rgb is 160×90 but"),
    "float RGB": (
        {1: {"rgb": np.zeros((H, W, 3), np.float32)}}, None, None, "unreadable_file",
        "rgb must be H×W×3 uint8 (0–255), got float32"),
    "depth in millimetres (written as 0 % valid, label kept)": (
        {1: {"depth": "mm"}}, None, None, "depth_implausible", "looks like millimetres"),
    "all-NaN depth": (
        {1: {"depth": np.full((H, W), np.nan, np.float32)}}, None, None,
        "depth_without_pixels", "has no valid pixel"),
    "uint16 depth": (
        {1: {"depth": np.full((H, W), 800, np.uint16)}}, None, None, "depth_implausible",
        "must be float metres, got uint16"),
    '"attempt": null (TypeError)': (
        None, {1: {"attempt": None}}, None, "malformed_row",
        '"attempt" must be a whole number ≥ 0, got None'),
    '"attempt": "../.."': (
        None, {1: {"attempt": "../.."}}, None, "malformed_row",
        "\"attempt\" must be a whole number ≥ 0, got '../..'"),
    '"attempt": -1': (
        None, {1: {"attempt": -1}}, None, "malformed_row", "got -1"),
    '"attempt": 1.5': (
        None, {1: {"attempt": 1.5}}, None, "malformed_row", "got 1.5"),
    '"attempt": true': (
        None, {1: {"attempt": True}}, None, "malformed_row", "got True"),
    '"frame": "../attempt_001.npz"': (
        None, {1: {"frame": "../attempt_001.npz"}}, None, "malformed_row",
        "\"frame\" must be the name of an attempt_NNN.npz file"),
    '"frame": a list': (
        None, {1: {"frame": ["attempt_001.npz"]}}, None, "malformed_row",
        "\"frame\" must be the name"),
    "a grasp at 1e30, 1e30": (
        None, {1: {"grasp": _grasp([1e30, 1e30, 0.0, 20.0, 10.0])}}, None, "outside_image",
        "centre more than 10 % of the image outside it"),
    "a 1,000,000 px opening": (
        None, {1: {"grasp": _grasp([100.0, 90.0, 0.0, 1e6, 10.0])}}, None, "oversized_label",
        "larger than 2 image diagonals; x, y, angle, opening, jaw = 100, 90, 0, 1e+06, 10 (a 320×180 image)"),
    "a NaN angle": (
        None, {1: {"grasp": _grasp([100.0, 90.0, float("nan"), 20.0, 10.0])}}, None,
        "nan_label", "is not a valid grasp: not finite"),
    "a zero opening": (
        None, {1: {"grasp": _grasp([100.0, 90.0, 0.0, 0.0, 10.0])}}, None,
        "degenerate_label", "not a valid grasp: no size"),
    "a grasp without pixel": (
        None, {1: {"grasp": {"angle": 0.0, "opening_px": 20.0, "jaw_px": 10.0}}}, None,
        "malformed_label", "lacks pixel/angle/opening_px/jaw_px"),
    "a grasp that is a string": (
        None, {1: {"grasp": "150,90"}}, None, "malformed_label", "lacks pixel"),
    "a row that is a JSON list": (
        None, {1: [1, "success"]}, None, "malformed_row", "a row must be a JSON object"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_attempt_is_skipped_and_counted(case, tmp_path, small_frame):
    arrays, rows, damage, reason, words = CASES[case]
    if arrays and isinstance(arrays[1].get("depth"), str):  # "mm": the frame's depth × 1000
        arrays = {1: {"depth": _mm(small_frame)}}
    run = make_run(tmp_path / "run", small_frame, arrays, rows)
    if damage is not None:
        damage(run)
    out = tmp_path / "out"
    res, messages = convert([run], out)
    assert res["skipped"] == {reason: 1}, (case, res["skipped"], messages)
    assert (res["frames"], res["positives"], res["negatives"]) == (2, 2, 0), (case, res)
    assert len(messages) == 1 and words in messages[0], (case, messages)
    assert "attempts.jsonl" in messages[0] or "attempt_001.npz" in messages[0], messages
    assert not list(out.glob("run_0001*")), case  # nothing of the bad attempt is written
    _check_converted(out, [0, 2], small_frame)


def test_one_attempt_number_logged_twice_is_refused_with_a_count(tmp_path, small_frame):
    """A run folder used twice: attempt 1's row appears twice and its npz holds the later
    frame.  Before: "wrote 3 frames", 2 on disk, the later label on either frame."""
    run = make_run(tmp_path / "run", small_frame, rows={2: {"attempt": 1}})
    res, messages = convert([run], tmp_path / "out")
    assert res["frames"] == 1 and res["skipped"] == {"duplicate_attempt": 2}, res
    assert len(messages) == 2 and all("attempt 1 is logged 2 times" in m for m in messages)
    _check_converted(tmp_path / "out", [0], small_frame)


def test_the_same_run_given_twice_is_converted_once(tmp_path, small_frame):
    run = make_run(tmp_path / "run", small_frame)
    res, messages = convert([run, run, tmp_path / "." / "run"], tmp_path / "out")
    assert res["frames"] == 3 and res["skipped"] == {"duplicate_run": 2}, res
    assert len(messages) == 2 and all("given more than once" in m for m in messages)
    assert len(find_frames(tmp_path / "out")) == 3


def test_the_cli_converts_a_run_with_every_fault_at_once(tmp_path, small_frame, capsys):
    """Every row-level fault of :data:`CASES` in one log next to the three good attempts:
    one command, exit status 0, the good frames written, each fault counted."""
    run = make_run(tmp_path / "run", small_frame)
    lines = (run / "attempts.jsonl").read_text().splitlines()
    n = 10
    row_cases = [rows[1] for _, rows, _, _, _ in CASES.values() if rows is not None]
    for change in row_cases:
        row = json.loads(lines[1])
        row = {**row, "attempt": n, **change} if isinstance(change, dict) else change
        lines.append(json.dumps(row))
        n += 1
    (run / "attempts.jsonl").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    rc = main(["data", "from-runs", str(run), "--out", str(out)])
    c = capsys.readouterr()
    assert rc == 0 and "Traceback" not in c.err, c.err
    assert c.out.startswith(f"wrote 3 frame(s) to {out}: 2 successful grasp(s) as labels, "
                            "1 failed as negative evidence; skipped "), c.out
    skipped = dict(tok.rsplit(" ", 1) for tok in
                   c.out.split("; skipped ")[1].splitlines()[0].split(", "))
    assert sum(int(v) for v in skipped.values()) == len(row_cases), skipped
    reasons = [ln for ln in c.err.splitlines() if ln.startswith("skipped: ")]
    assert len(reasons) == len(row_cases) and all("attempts.jsonl" in r for r in reasons)
    _check_converted(out, [0, 1, 2], small_frame)


def test_a_folder_that_is_no_run_stops_before_anything_is_written(tmp_path, small_frame,
                                                                   capsys):
    run = make_run(tmp_path / "run", small_frame)
    (tmp_path / "empty").mkdir()
    rc = main(["data", "from-runs", str(run), str(tmp_path / "empty"), "--out",
               str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "no attempts.jsonl" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
