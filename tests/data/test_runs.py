"""``data from-runs``: a run folder's attempts → frames with positive, failed and partial labels,
and the training targets those give."""

from __future__ import annotations

import json

import numpy as np
import pytest

from egagrasp.data.folder import FolderDataset
from egagrasp.data.runs import RunDataWarning, from_runs, grasp_from_row, run_tags
from egagrasp.preprocessing import Preprocessing

W, H = 96, 80


def _run(tmp_path, rows):
    run = tmp_path / "run-a"
    run.mkdir()
    rng = np.random.default_rng(0)
    K = np.array([[90.0, 0, 47.5], [0, 90.0, 39.5], [0, 0, 1]])
    for r in rows:
        if r.get("frame"):
            depth = np.full((H, W), 0.6, np.float32)
            depth[30:50, 30:60] = 0.55
            np.savez_compressed(run / r["frame"], depth=depth, K=K,
                                image_size=np.array([W, H]),
                                rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    lines = [json.dumps(r) for r in rows] + ['{"attempt": 9, "outc']  # a torn last row
    (run / "attempts.jsonl").write_text("\n".join(lines) + "\n")
    return run


def _g(u, v, angle, opening, jaw=10.0):
    return {"pixel": [u, v], "angle": angle, "opening_px": opening, "jaw_px": jaw,
            "score": 0.9}


def test_attempts_become_positive_failed_and_partial_frames(tmp_path):
    rows = [
        {"attempt": 0, "outcome": "success", "frame": "attempt_000.npz",
         "grasp": _g(40.0, 35.0, 0.5, 24.0)},
        {"attempt": 1, "outcome": "failure", "frame": "attempt_001.npz",
         "grasp": _g(60.0, 45.0, -1.0, 20.0)},
        {"attempt": 2, "outcome": "unknown", "frame": "attempt_002.npz",
         "grasp": _g(1.0, 1.0, 0.0, 5.0)},
        {"attempt": 3, "outcome": "success", "grasp": _g(1.0, 1.0, 0.0, 5.0)},  # no frame
        {"attempt": 4, "outcome": "no_grasp"},
    ]
    run = _run(tmp_path, rows)
    with pytest.warns(RunDataWarning, match="unreadable row"):
        res = from_runs([run], tmp_path / "out")
    assert (res["frames"], res["positives"], res["negatives"]) == (2, 1, 1)
    assert res["skipped"] == {"outcome_unknown": 1, "no_frame": 1, "outcome_no_grasp": 1}
    out = tmp_path / "out"
    ds = FolderDataset(out, cache=False)
    assert len(ds) == 2 and all(it.partial for it in ds.items)
    ok, bad = sorted(ds.items, key=lambda it: it.item_id)
    assert np.allclose(ok.grasps, [[40.0, 35.0, 0.5, 24.0, 10.0]], atol=0.01)
    assert ok.negatives is None
    assert len(bad.grasps) == 0
    assert np.allclose(bad.negatives, [[60.0, 45.0, -1.0, 20.0, 10.0]], atol=0.01)
    side = json.loads((out / "run-a_0001_labels.json").read_text())
    assert side["labels"] == "partial" and side["outcome"] == "failure"
    # converting again rewrites the same frames
    with pytest.warns(RunDataWarning):
        assert from_runs([run], out)["frames"] == 2
    assert len(FolderDataset(out, cache=False)) == 2


def test_targets_of_robot_labels_are_local(tmp_path):
    rows = [{"attempt": 0, "outcome": "failure", "frame": "attempt_000.npz",
             "grasp": _g(48.0, 40.0, 0.0, 20.0)}]
    with pytest.warns(RunDataWarning):
        from_runs([_run(tmp_path, rows)], tmp_path / "out")
    ds = FolderDataset(tmp_path / "out", Preprocessing(input_size=64, channels="d"),
                       cache=False)
    s = ds.sample(0)
    assert set(s) >= {"known", "neg"}
    known, neg = s["known"][0].numpy(), s["neg"][0].numpy()
    assert s["quality"].sum() == 0  # a failure-only frame: no positive anywhere
    # the failed grasp's centre region in network pixels (centre crop 80 → 64: × 0.8)
    g = ds.negatives_view(0, ds.window(0).matrix)[0]
    c, r = int(round(g[0])), int(round(g[1]))
    assert neg[r, c] == 1 and known[r, c] == 1
    assert known[0, 0] == 0 and known[-1, -1] == 0  # far from the attempt: unknown
    assert 0 < known.mean() < 0.5


def test_grasp_record_must_be_a_grasp():
    assert np.allclose(grasp_from_row(_g(1, 2, 0.3, 4, 5)), [1, 2, 0.3, 4, 5])
    with pytest.raises(ValueError, match="opening_px"):
        grasp_from_row({"pixel": [1, 2], "angle": 0.0})
    with pytest.raises(ValueError, match="not a valid grasp"):
        grasp_from_row(_g(1, 2, float("nan"), 4))


def test_two_runs_with_one_name_keep_every_frame(tmp_path):
    """Two rounds' ``collect`` folders: frames named after the folder alone would overwrite
    each other (measured: 732 written, 366 on disk); the tags tell them apart."""
    rows = [{"attempt": 0, "outcome": "success", "frame": "attempt_000.npz",
             "grasp": _g(40.0, 35.0, 0.5, 24.0)},
            {"attempt": 1, "outcome": "failure", "frame": "attempt_001.npz",
             "grasp": _g(60.0, 45.0, -1.0, 20.0)}]
    runs = []
    for name in ("round1", "round2"):
        (tmp_path / name).mkdir()
        run = _run(tmp_path / name, rows).rename(tmp_path / name / "collect")
        runs.append(run)
    runs.append(runs[0])  # the same folder twice is still two tags, never one file
    assert run_tags(runs) == ["round1-collect", "round2-collect", "round1-collect-2"]
    assert run_tags([tmp_path / "round1" / "collect"]) == ["collect"]
    with pytest.warns(RunDataWarning):
        stats = from_runs(runs, tmp_path / "out")
    # the same folder given twice is converted once (issue 24): 2 runs × 2 attempts
    assert stats["frames"] == 4 and stats["skipped"]["duplicate_run"] == 1
    assert len(FolderDataset(tmp_path / "out", cache=False)) == 4
