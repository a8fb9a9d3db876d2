"""``scripts/paired.py``: items of two evaluations (or attempts of two runs) are paired by
id, and the gained / lost counts and the p printed are the hand-counted ones."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "paired.py"


def _run(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True,
                          text=True)


def test_evaluations_pair_by_image_id(tmp_path):
    before = [("a", True), ("b", False), ("c", False), ("d", True), ("e", False)]
    # listed in another order, with one image the other does not have
    after = [("e", True), ("d", False), ("c", True), ("b", True), ("a", True), ("z", True)]
    for name, items in (("b.json", before), ("a.json", after)):
        (tmp_path / name).write_text(json.dumps(
            {"items": [{"id": i, "correct": c} for i, c in items]}))
    res = _run(tmp_path / "b.json", tmp_path / "a.json")
    assert res.returncode == 0, res.stderr
    # gained b, c, e; lost d; 2·(C(4,0)+C(4,1))/2^4 = 10/16
    assert "(2/5;" in res.stdout and "(4/5;" in res.stdout
    assert "paired over 5: 3 gained, 1 lost, exact McNemar p = 0.625" in res.stdout


def test_runs_pair_by_frame_source(tmp_path):
    for name, outcomes in (("r0", ["success", "failure", "no_grasp"]),
                           ("r1", ["failure", "success", "success"])):
        (tmp_path / name).mkdir()
        rows = [{"attempt": i, "frame_source": f"sim scene {i:06d}", "outcome": o}
                for i, o in enumerate(outcomes)]
        (tmp_path / name / "attempts.jsonl").write_text(
            "".join(json.dumps(r) + "\n" for r in rows))
    res = _run(tmp_path / "r0", tmp_path / "r1")
    assert "paired over 3: 2 gained, 1 lost, exact McNemar p = 1" in res.stdout
    bad = _run(tmp_path / "r0")
    assert bad.returncode == 2 and "BEFORE AFTER" in bad.stderr
