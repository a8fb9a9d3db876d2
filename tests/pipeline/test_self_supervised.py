"""The robot labels its own grasps, end to end in the real simulator: ``run --camera sim
--robot sim`` logs attempts, ``data from-runs`` turns them into frames whose labels are the
logged grasps, and ``train --init`` fine-tunes the packaged default on them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from egagrasp import models
from egagrasp.cli.main import main
from egagrasp.data.folder import FolderDataset

pytestmark = pytest.mark.slow


def test_run_from_runs_and_fine_tune(tmp_path, capsys):
    pytest.importorskip("pybullet")
    run = tmp_path / "run"
    assert main(["run", "--camera", "sim", "--robot", "sim", "--sim-layout", "isolated",
                 "--sim-fresh-scenes", "--attempts", "4", "--run-dir", str(run),
                 "--json"]) == 0
    capsys.readouterr()
    rows = [json.loads(line) for line in (run / "attempts.jsonl").read_text().splitlines()]
    known = [r for r in rows if r["outcome"] in ("success", "failure")]
    assert known, [r["outcome"] for r in rows]
    out = tmp_path / "frames"
    assert main(["data", "from-runs", str(run), "--out", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["frames"] == len(known)
    assert res["positives"] == sum(r["outcome"] == "success" for r in known)
    ds = FolderDataset(out, cache=False)
    by_id = {it.item_id: it for it in ds.items}
    for r in known:  # each frame's label is exactly the grasp the robot tried
        it = by_id[f"run_{r['attempt']:04d}"]
        g = np.concatenate([it.grasps, it.negatives if it.negatives is not None
                            else np.zeros((0, 5))])
        assert g.shape == (1, 5) and it.partial
        assert np.allclose(g[0, :2], r["grasp"]["pixel"], atol=0.01)
        assert np.allclose(g[0, 3], r["grasp"]["opening_px"], atol=0.01)
    ft = tmp_path / "ft"
    assert main(["train", "--dataset", "folder", "--root", str(out), "--init", "ggcnn2-dr",
                 "--folds", "1", "--epochs", "1", "--out", str(ft), "--no-progress",
                 "--no-tensorboard", "--workers", "0"]) == 0
    net = models.load(ft / "best.pt")
    assert net.preprocessing == models.load("ggcnn2-dr").preprocessing
