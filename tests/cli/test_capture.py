"""``egagrasp capture``: a replayed real frame is written losslessly in the frame-folder layout;
simulated frames are new scenes; the folder reads back through replay, predict and the
folder dataset."""

from __future__ import annotations

import importlib.util
import json

import cv2
import numpy as np
import pytest

from egagrasp.cli.main import main
from egagrasp.data.frames import find_frames
from egagrasp.hardware.replay import ReplayCamera


def test_capture_from_replay_is_lossless(tabletop_dir, tmp_path, capsys):
    out = tmp_path / "frames"
    assert main(["capture", "--camera", f"replay:{tabletop_dir}", "--out", str(out)]) == 0
    assert "1 frame(s)" in capsys.readouterr().out
    (f,) = find_frames(out)
    src_d = cv2.imread(str(tabletop_dir / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(cv2.imread(str(f.depth), cv2.IMREAD_UNCHANGED), src_d)
    assert np.array_equal(cv2.imread(str(f.rgb)), cv2.imread(str(tabletop_dir / "color.png")))
    src = json.loads((tabletop_dir / "camera.json").read_text())
    got = json.loads((out / "camera.json").read_text())
    assert {k: got[k] for k in ("fx", "fy", "cx", "cy", "width", "height")} == \
        {k: src[k] for k in ("fx", "fy", "cx", "cy", "width", "height")}
    # a captured folder is a replay folder too; capturing again adds frame 1
    assert len(ReplayCamera(out)) == 1
    assert main(["capture", "--camera", f"replay:{out}", "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == ["frame_000001"]


@pytest.mark.slow
def test_capture_from_sim_gives_new_scenes_that_predict_reads(tmp_path, capsys):
    pytest.importorskip("pybullet")
    out = tmp_path / "sim"
    assert main(["capture", "--camera", "sim", "--sim-kinds", "everyday", "--sim-layout",
                 "isolated", "--count", "2", "--out", str(out), "--json"]) == 0
    capsys.readouterr()
    a, b = find_frames(out)
    da, db = a.read()[1], b.read()[1]
    assert not np.array_equal(da, db)  # a new scene per frame
    assert main(["predict", "--rgb", str(b.rgb), "--depth", str(b.depth), "--camera",
                 str(out / "camera.json"), "--json", "--top-k", "1"]) == 0
    pred = json.loads(capsys.readouterr().out)
    assert len(pred["grasps"]) == 1


def test_capture_refuses_bad_options(tabletop_dir, tmp_path, capsys):
    assert main(["capture", "--camera", f"replay:{tabletop_dir}", "--out", str(tmp_path),
                 "--count", "0"]) == 2
    assert "--count" in capsys.readouterr().err
    assert main(["capture", "--camera", "kinect", "--out", str(tmp_path)]) == 2
    assert "--camera" in capsys.readouterr().err
    if importlib.util.find_spec("pybullet") is not None:
        assert main(["capture", "--camera", "sim", "--sim-distance", "5", "--out",
                     str(tmp_path / "far"), "--count", "1"]) == 2
        assert "--sim-distance must be 0.2–3 m" in capsys.readouterr().err
        assert not (tmp_path / "far").exists()


@pytest.mark.parametrize("tilt,distance", [(30, 0.8), (70, 0.8), (20, 1.5)])
def test_capture_checks_where_the_table_is_on_the_first_frame(tmp_path, capsys, tilt,
                                                               distance):
    """The simulated camera is ``--sim-distance`` m from the table centre along its axis, so
    the table plane lies distance·cos(tilt) m from it; beyond the default's 0–60° of tilt the
    user is warned."""
    pytest.importorskip("pybullet")
    assert main(["capture", "--camera", "sim", "--sim-tilt", str(tilt), "--sim-distance",
                 str(distance), "--sim-layout", "isolated", "--count", "1", "--out",
                 str(tmp_path / "f"), "--json"]) == 0
    captured = capsys.readouterr()
    table = json.loads(captured.out)["table"]
    assert table["tilt_deg"] == pytest.approx(tilt, abs=1.0)
    assert table["distance_m"] == pytest.approx(distance * np.cos(np.radians(tilt)),
                                                abs=0.0125 * distance)
    assert (table["warning"] is not None) == (tilt > 60)
    assert ("warning: ggcnn2-dr (the default): the camera looks" in captured.err) == (tilt > 60)
