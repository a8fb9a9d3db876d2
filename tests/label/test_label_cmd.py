"""``egagrasp label`` and ``egagrasp bench label``: the thin CLI over the app and the
benchmark."""

from __future__ import annotations

import json

import pytest

from egagrasp.cli import label_cmd
from egagrasp.cli.main import build_parser, main


def parse(*argv):
    return build_parser().parse_args(["label", *argv])


def test_label_serves_the_folder_and_warns_off_loopback(frames_dir, monkeypatch, capsys):
    import uvicorn

    ran = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: ran.update(app=app, **kw))
    assert main(["label", str(frames_dir), "--weights", "none", "--port", "8123",
                 "--user", "carol"]) == 0
    assert ran["host"] == "127.0.0.1" and ran["port"] == 8123
    store = ran["app"].state.store
    assert len(store) == 3 and store.user == "carol" and store.suggest is None
    err = capsys.readouterr().err
    assert "warning" not in err and "http://127.0.0.1:8123/" in err
    assert main(["label", str(frames_dir), "--no-suggestions", "--host", "0.0.0.0"]) == 0
    assert ran["host"] == "0.0.0.0"
    assert "warning: binding to 0.0.0.0" in capsys.readouterr().err


def test_label_loads_the_default_weights_once(frames_dir, monkeypatch):
    loaded = []
    monkeypatch.setattr("egagrasp.cli.run_cmd.load_predictor",
                        lambda *a, **kw: loaded.append(a) or "the predictor")
    args = parse(str(frames_dir))
    assert args.weights == "ggcnn2-dr" and label_cmd.suggestions_enabled(args)
    app = label_cmd.build_app(args)
    assert loaded == [("ggcnn2-dr", None, "cpu", None, "torch")]
    assert app.state.store.suggest is not None
    assert app.state.store.suggestions_from == "ggcnn2-dr"


def test_label_errors_name_the_fix(tmp_path, capsys):
    assert main(["label", str(tmp_path / "nope"), "--weights", "none"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["label", str(tmp_path), "--weights", "none"]) == 2
    assert "no frames" in capsys.readouterr().err
    assert main(["label", str(tmp_path), "--weights", "none", "--port", "0"]) == 2


@pytest.mark.slow
def test_bench_label_one_frame(tmp_path, samples, capsys, monkeypatch):
    from egagrasp.bench.label import browser_available

    if browser_available():
        pytest.skip(f"needs headless Chromium: {browser_available()}")
    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n")
    assert main(["bench", "label", "--frames", "1", "--think", "0.05", "--samples",
                 str(samples), "--json", "--doc", str(doc), "--update-docs"]) == 0
    out = capsys.readouterr().out
    rows = json.loads(out[: out.index("\nrecorded in")])
    assert [r["think_s"] for r in rows] == [0.05, 0.0]
    assert all(r["frames"] == 1 and r["frames_per_min"] > 0 for r in rows)
    text = doc.read_text()
    assert "<!-- bench:label -->" in text and "| 0.05 s | 1 |" in text
