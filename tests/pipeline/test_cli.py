"""Smoke tests of ``egagrasp run`` and ``egagrasp serve`` (a small GG-CNN checkpoint with
random weights: the plumbing, not the grasp quality, is under test)."""

from __future__ import annotations

import argparse
import json

import pytest
import torch

from egagrasp import models
from egagrasp.cli import run_cmd, serve_cmd
from egagrasp.hardware.robot import SafetyLimits
from egagrasp.preprocessing import Preprocessing


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "ggcnn.pt"
    models.save(models.build("ggcnn"), path, Preprocessing(input_size=224))
    return path


def parse(*argv):
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    for mod in (run_cmd, serve_cmd):
        mod.add_parser(sub)
    return p.parse_args([str(a) for a in argv])


def run(*argv):
    args = parse(*argv)
    return args.func(args)


def test_run_replay_json(tmp_path, tabletop_dir, weights, table_calibration, capsys):
    # --threshold 0: a random network's quality is low everywhere, keep its peaks
    base = ["run", "--camera", f"replay:{tabletop_dir}", "--weights", weights, "--threshold",
            "0", "--json"]
    assert run(*base, "--robot", "none", "--run-dir", tmp_path / "a") == 0
    out = json.loads(capsys.readouterr().out)
    assert out["image_size"] == [1280, 720] and not out["calibrated"]
    assert out["grasps"], out
    for g in out["grasps"]:
        assert len(g["pixel"]) == 2 and len(g["p_camera"]) == 3
        assert isinstance(g["yaw"], float) and g["width_m"] >= 0 and "p_base" not in g
    cal = table_calibration.save(tmp_path / "cal.json")
    assert run(*base, "--robot", "none", "--calibration", cal, "--run-dir", tmp_path / "b") == 0
    out = json.loads(capsys.readouterr().out)
    assert out["calibrated"] and all(len(g["p_base"]) == 3 for g in out["grasps"])
    assert (tmp_path / "b" / "attempts.jsonl").is_file()


def test_run_dry_run_with_a_cell_file(tmp_path, tabletop_dir, weights, table_calibration,
                                      capsys):
    cal = table_calibration.save(tmp_path / "cal.json")
    limits = SafetyLimits(workspace_min=(-0.4, -0.4, 0.0), workspace_max=(0.4, 0.4, 0.45))
    cell = tmp_path / "cell.json"
    cell.write_text(json.dumps({"safety": limits.to_dict(),
                                "loop": {"home": [0.0, -0.1, 0.35], "place": [0.3, 0.3, 0.25]}}))
    rc = run("run", "--camera", f"replay:{tabletop_dir}", "--robot", "dry-run", "--weights",
             weights, "--threshold", "0", "--calibration", cal, "--cell", cell, "--attempts",
             2, "--run-dir", tmp_path / "run", "--no-save-frames")
    assert rc == 0
    assert "2 attempt(s)" in capsys.readouterr().out
    rows = [json.loads(x) for x in (tmp_path / "run" / "attempts.jsonl").read_text().split("\n")
            if x]
    assert len(rows) == 2 and {r["outcome"] for r in rows} <= {"unknown", "refused"}


def test_run_refuses_bad_setups(tmp_path, tabletop_dir, weights):
    base = ["run", "--camera", f"replay:{tabletop_dir}", "--weights", weights]
    with pytest.raises(ValueError, match="needs --calibration"):
        run(*base, "--robot", "dry-run")
    (tmp_path / "cal.json").write_text(json.dumps({"T_base_camera": [[1, 0, 0, 0], [0, 1, 0, 0],
                                                                     [0, 0, 1, 0], [0, 0, 0, 1]]}))
    # a real robot is never moved without confirmation (stdin is not a terminal here)
    with pytest.raises(ValueError, match="without confirmation"):
        run(*base, "--robot", "ur:192.0.2.1", "--calibration", tmp_path / "cal.json",
            "--run-dir", tmp_path / "r")
    with pytest.raises(ValueError, match="expected"):
        run(*base, "--robot", "kuka:1")
    with pytest.raises(ValueError, match="--camera sim"):
        run(*base, "--robot", "sim")


def test_run_sim(tmp_path, weights, capsys):
    pytest.importorskip("pybullet")
    rc = run("run", "--camera", "sim", "--robot", "sim", "--weights", weights, "--threshold",
             "0", "--attempts", 2, "--sim-layout", "isolated", "--run-dir", tmp_path / "sim",
             "--json")
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["summary"]["attempts"] == 2 and out["calibrated"]
    assert all(a["outcome"] in ("success", "failure", "refused", "no_grasp")
               for a in out["attempts"])


def test_serve_builds_the_app(weights, table_calibration, tmp_path):
    pytest.importorskip("fastapi")
    cal = table_calibration.save(tmp_path / "cal.json")
    app = serve_cmd.build_app(parse("serve", "--weights", weights, "--calibration", cal))
    assert {r.path for r in app.routes} >= {"/grasps", "/health", "/info"}
    assert serve_cmd.is_loopback("127.0.0.1") and serve_cmd.is_loopback("localhost")
    assert not serve_cmd.is_loopback("0.0.0.0")
    with pytest.raises(ValueError, match="port"):
        run("serve", "--weights", weights, "--port", 0)


def test_run_logs_the_table_and_warns_once_outside_the_trained_tilts(tmp_path, caplog):
    """Each attempt's log row holds the fitted table as the camera sees it; a camera tilted
    beyond the packaged default's 0–60° is warned about once per run, not once per attempt."""
    pytest.importorskip("pybullet")
    import logging

    with caplog.at_level(logging.WARNING, logger="egagrasp.loop"):
        rc = run("run", "--camera", "sim", "--robot", "sim", "--weights", "ggcnn2-dr",
                 "--attempts", 2, "--sim-layout", "isolated", "--sim-tilt", 70,
                 "--run-dir", tmp_path / "sim", "--no-save-frames")
    assert rc == 0
    rows = [json.loads(x) for x in (tmp_path / "sim" / "attempts.jsonl").read_text().split("\n")
            if x]
    assert len(rows) == 2
    for row in rows:
        table = row["plan"]["table"]
        assert table["tilt_deg"] == pytest.approx(70, abs=1.5)
        assert "outside the 0–60°" in table["warning"]
    warned = [r for r in caplog.records if "looks at the table" in r.getMessage()]
    assert len(warned) == 1
