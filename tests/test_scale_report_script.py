"""``scripts/scale_report.py`` (issue 22's table and curve): a run folder's eval files give
one row per run with the hand-computed score, and ``--previous`` adds an earlier report's
runs without replacing this folder's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "scale_report.py"


def _eval(runs: Path, name: str, val_iso: int, val_clutter: int, iso: int, clutter: int):
    rows = [{"run": name, "what": "val-iso", "result": {"correct": val_iso, "total": 100}},
            {"run": name, "what": "val-clutter", "result": {"correct": val_clutter, "total": 50}},
            {"run": name, "what": "sim-isolated", "result": {"successes": iso, "trials": 50}},
            {"run": name, "what": "sim-clutter", "result": {"successes": clutter, "trials": 50}}]
    (runs / f"{name}.eval.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_rows_scores_and_previous_runs(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    _eval(runs, "ggcnn2-741", 50, 25, 40, 30)        # (0.5 + 0.5 + 0.8 + 0.6) / 4 = 0.6
    _eval(runs, "eganet-s-rgbd-2500", 80, 10, 20, 10)  # (0.8 + 0.2 + 0.4 + 0.2) / 4 = 0.4
    previous = [
        # an earlier session's figure for a run this folder holds: this folder's wins
        {"run": "ggcnn2-741", "model": "ggcnn2", "images": 741, "tag": None,
         "val-iso": [1, 100], "score": 0.01},
        {"run": "ggcnn2-6000", "model": "ggcnn2", "images": 6000, "tag": None,
         "val-iso": [70, 100], "val-clutter": [20, 50], "sim-isolated": [45, 50],
         "sim-clutter": [35, 50], "score": 0.7},
    ]
    prev = tmp_path / "previous.json"
    prev.write_text(json.dumps(previous))
    out = tmp_path / "rows.json"
    res = subprocess.run([sys.executable, str(SCRIPT), str(runs), "--json", str(out),
                          "--previous", str(prev)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    rows = {r["run"]: r for r in json.loads(out.read_text())}
    assert set(rows) == {"ggcnn2-741", "eganet-s-rgbd-2500", "ggcnn2-6000"}
    assert abs(rows["ggcnn2-741"]["score"] - 0.6) < 1e-12
    assert rows["ggcnn2-741"]["val-iso"] == [50, 100]
    assert abs(rows["eganet-s-rgbd-2500"]["score"] - 0.4) < 1e-12
    assert rows["eganet-s-rgbd-2500"]["model"] == "eganet-s-rgbd"
    assert rows["eganet-s-rgbd-2500"]["images"] == 2500
    assert rows["ggcnn2-6000"]["score"] == 0.7
    assert "| ggcnn2-6000 | 6000 | 70/100 | 20/50 | 45/50 | 35/50 | **70.0 %** |" in res.stdout
    assert "| ggcnn2-741 | 741 | 50/100 | 25/50 | 40/50 | 30/50 | **60.0 %** |" in res.stdout


def test_variant_tags_and_how_a_run_trained(tmp_path):
    """A tag with a hyphen (``a-any``, ``a-bf16``) keeps the run's model and image count, and
    becomes its own curve; the run folder's results.json says its precision and crops."""
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        import scale_report
    finally:
        sys.path.remove(str(SCRIPT.parent))
    runs = tmp_path / "runs"
    runs.mkdir()
    _eval(runs, "eganet-s-rgbd-2500-a-any", 60, 20, 30, 20)
    _eval(runs, "eganet-s-rgbd-2500-a", 50, 20, 30, 20)
    (runs / "eganet-s-rgbd-2500-a-any").mkdir()
    (runs / "eganet-s-rgbd-2500-a-any" / "results.json").write_text(json.dumps(
        {"config": {"amp": "bf16", "augment_options": {"crop_anywhere": 0.5}}}))
    rows = {r["run"]: r for r in scale_report.load(runs)}
    anyw = rows["eganet-s-rgbd-2500-a-any"]
    assert (anyw["model"], anyw["images"], anyw["tag"]) == ("eganet-s-rgbd", 2500, "a-any")
    assert (anyw["amp"], anyw["crop_anywhere"]) == ("bf16", 0.5)
    assert "amp" not in rows["eganet-s-rgbd-2500-a"]  # no run folder: nothing claimed
    assert scale_report.series(anyw) == "eganet-s-rgbd (any)"
    assert scale_report.series(rows["eganet-s-rgbd-2500-a"]) == "eganet-s-rgbd"
    assert scale_report.series({"model": "ggcnn2", "tag": None}) == "ggcnn2"
    scale_report.plot(list(rows.values()), tmp_path / "curve.png")
    assert (tmp_path / "curve.png").stat().st_size > 1000
