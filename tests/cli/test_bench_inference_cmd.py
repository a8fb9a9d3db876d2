"""``egagrasp bench inference``: eager vs optimized vs ONNX Runtime in one run."""

from __future__ import annotations

import pytest

from egagrasp.cli.main import main

pytest.importorskip("onnxruntime")


def test_bench_inference_prints_a_row_per_model(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no --update-docs: docs/benchmarks.md must not be written
    rc = main(["bench", "inference", "--models", "ggcnn2,ggcnn", "--input-size", "64",
               "--repeats", "2"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "24 ms" in text and "GTX 1650" in text and "-core CPU" in text
    assert "Machine: " in text
    rows = {line.split("|")[1].strip(): line for line in text.splitlines()
            if line.startswith("| ggcnn")}
    assert set(rows) == {"ggcnn2", "ggcnn"}
    for line in rows.values():
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[2] == "64²"
        eager, optimized, ort, int8 = (float(c) for c in cells[3:7])
        assert eager > 0 and optimized > 0 and ort > 0 and int8 > 0
        # (the ms cells are rounded to 0.1 ms, the ratio is of the unrounded medians)
        assert float(cells[8].rstrip("×")) == pytest.approx(eager / int8, rel=0.1, abs=0.02)
        assert float(cells[9]) < 1e-4  # ONNX Runtime computes the same maps
    assert not (tmp_path / "docs").exists()


def test_bench_inference_times_the_packaged_model_at_its_own_input_size(capsys):
    from egagrasp import models

    size = models.load("eganet-s-sim").preprocessing.input_size
    rc = main(["bench", "inference", "--models", "eganet-s-sim", "--input-size", "64",
               "--repeats", "1"])
    text = capsys.readouterr().out
    assert rc == 0
    row = next(line for line in text.splitlines() if line.startswith("| eganet-s-sim"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2] == f"{size}²"  # not the --input-size of untrained models
    assert float(cells[9]) < 1e-4
    assert f"The packaged default `eganet-s-sim` (what `egagrasp demo` runs) at {size}²" in text
