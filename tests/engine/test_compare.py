"""``egagrasp compare`` on a tiny study: the real Cornell samples, 2 folds, 1 epoch, 64 px."""

from __future__ import annotations

import json
import re
import time

import pytest

from egagrasp.cli import compare_cmd
from egagrasp.engine.compare import compare, run_dir
from egagrasp.engine.config import ConfigError, TrainConfig
from helpers import run_command

MODELS = ["eganet", "ggcnn2"]


def _cli(argv: list[str]) -> int:
    return run_command(compare_cmd, argv)


def _argv(root, out, cache, extra=()):
    return ["compare", "--models", ",".join(MODELS), "--dataset", "cornell", "--root",
            str(root), "--splits", "iw,ow", "--folds", "2", "--epochs", "1", "--input-size",
            "64", "--model-option", "eganet:base_channels=4", "--workers", "0", "--cache-dir",
            str(cache), "--out", str(out), *extra]


@pytest.fixture(scope="module")
def study(cornell_root, tmp_path_factory):
    base = tmp_path_factory.mktemp("study")
    out, cache = base / "out", base / "cache"
    t0 = time.perf_counter()
    rc = _cli(_argv(cornell_root, out, cache, ["--figures", "--figure-images", "1"]))
    first = time.perf_counter() - t0
    assert rc == 0
    # reruns: the same study without figures
    return {"out": out, "cache": cache, "argv": _argv(cornell_root, out, cache),
            "seconds": first}


def _rows(md: str) -> dict[str, list[str]]:
    rows = {}
    for line in md.splitlines():
        if line.startswith("| ") and not line.startswith("| Model"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0].split(" (")[0]] = cells[1:]
    return rows


def _number(cell: str) -> list[float]:
    return [float(x.replace(",", "")) for x in re.findall(r"[\d,]+\.?\d*", cell)]


def test_results_table_matches_json(study):
    out = study["out"]
    md = (out / "results.md").read_text()
    summary = json.loads((out / "results.json").read_text())
    assert "Machine:" in md and summary["machine"] in md
    assert "`epochs`: 1" in md and "`folds`: 2" in md
    assert len(summary["runs"]) == 2 * 2 * len(MODELS) == summary["runs_done"]
    rows = _rows(md)
    assert sorted(rows) == sorted(MODELS)
    for name in MODELS:
        e = summary["models"][name]
        iw, ow, params, ms = rows[name]
        for split, cell in (("iw", iw), ("ow", ow)):
            s = e[split]
            assert s["n"] == 2 and len(s["folds"]) == 2
            mean, std = _number(cell)
            assert mean == pytest.approx(round(100 * s["mean"], 1), abs=0.051)
            assert std == pytest.approx(round(100 * s["std"], 1), abs=0.051)
            per_run = [r["accuracy"] for r in summary["runs"]
                       if r["model"] == name and r["split"] == split]
            assert s["mean"] == pytest.approx(sum(per_run) / 2)
        assert _number(params)[0] == e["params"] > 0
        total, net, post = _number(ms)
        assert total == pytest.approx(e["ms_total"], abs=0.051)
        assert net == pytest.approx(e["ms_network"], abs=0.051)
        assert post == pytest.approx(e["ms_postprocess"], abs=0.051)
    assert rows["eganet"] and "base_channels=4" in md
    # the same test images for every model of a (split, fold): identical splits
    for split in ("iw", "ow"):
        for fold in range(2):
            tests = [json.loads((run_dir(out, split, m, fold) / "results.json").read_text())
                     ["test"]["images"] for m in MODELS]
            assert tests[0] == tests[1]
    figures = sorted((out / "figures").glob("*.png"))
    assert len(figures) == 2  # one image per split


def test_rerun_skips_finished_runs(study, capsys):
    out = study["out"]
    files = [run_dir(out, s, m, f) / name for s in ("iw", "ow") for m in MODELS
             for f in range(2) for name in ("best.pt", "compare.json")]
    before = {p: p.stat().st_mtime_ns for p in files}
    capsys.readouterr()
    t0 = time.perf_counter()
    assert _cli(study["argv"]) == 0  # same study, no figures
    elapsed = time.perf_counter() - t0
    text = capsys.readouterr().out
    assert text.count("(done)") == 8
    assert {p: p.stat().st_mtime_ns for p in files} == before
    assert elapsed < study["seconds"] / 2


def test_continue_after_evaluation_or_training_stopped(study, capsys):
    out = study["out"]
    # evaluation lost: only evaluated again
    folder = run_dir(out, "iw", "ggcnn2", 1)
    best = (folder / "best.pt").stat().st_mtime_ns
    (folder / "compare.json").unlink()
    # training finished its epochs but not its final test: the trainer's resume finishes it
    folder2 = run_dir(out, "ow", "eganet", 0)
    (folder2 / "compare.json").unlink()
    (folder2 / "results.json").unlink()
    capsys.readouterr()
    assert _cli(study["argv"]) == 0
    text = capsys.readouterr().out
    assert "[iw fold 2/2] ggcnn2" in text and "(evaluated" in text
    assert "[ow fold 1/2] eganet" in text and "(resumed" in text
    assert (folder / "best.pt").stat().st_mtime_ns == best
    assert (folder / "compare.json").is_file() and (folder2 / "compare.json").is_file()
    assert text.count("(done)") == 6


def test_changed_settings_are_refused(study, cornell_root):
    template = TrainConfig(dataset="cornell", root=str(cornell_root), folds=2, epochs=2,
                           input_size=64, num_workers=0, cache_dir=str(study["cache"]),
                           progress=False, tensorboard=False)
    with pytest.raises(ConfigError, match="epochs"):
        compare(MODELS, template, study["out"], model_options={"eganet": {"base_channels": 4}})
    with pytest.raises(ConfigError, match="unknown model"):
        compare(["no-such-net"], template, study["out"])
    with pytest.raises(ConfigError, match="ggcnn2"):
        compare(MODELS, template, study["out"], model_options={"ggcnn2": {"base_channels": 4}})
    with pytest.raises(ConfigError, match="multiple of 16"):
        compare(MODELS, template.replace(input_size=72), study["out"])
