"""Faults the loop survives (issue 24's leftover): a replayed frame the input checks refuse
is skipped — logged as a row with its reason and counted — instead of aborting the run; and
an attempt the planner refuses because nothing stands on the support says so in its row and
its printed line (not "no grasp found")."""

from __future__ import annotations

import json
import logging
import shutil

import cv2
import numpy as np
import pytest

from egagrasp.camera import CameraIntrinsics
from egagrasp.cli.main import main
from egagrasp.hardware.protocols import make_frame
from egagrasp.hardware.replay import ReplayCamera
from egagrasp.pipeline.loop import GraspLoop, LoopConfig, read_rows, summarise
from egagrasp.pipeline.planner import GraspPlanner

pytestmark = pytest.mark.fault


def _replay_with_a_bad_frame(tabletop_dir, folder, fault):
    """A replay folder: frame 0 and 2 the real tabletop, frame 1 broken by ``fault``."""
    folder.mkdir()
    shutil.copy(tabletop_dir / "camera.json", folder / "camera.json")
    for i in range(3):
        shutil.copy(tabletop_dir / "color.png", folder / f"color_{i:06d}.png")
        shutil.copy(tabletop_dir / "depth.png", folder / f"depth_{i:06d}.png")
    bad = folder / "depth_000001.png"
    if fault == "no valid depth":  # every pixel a hole: the input check refuses it
        d = cv2.imread(str(bad), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(bad), np.zeros_like(d))
    elif fault == "truncated file":  # a FileError of the reader
        bad.write_bytes(bad.read_bytes()[:200])
    elif fault == "wrong size":
        d = cv2.imread(str(bad), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(bad), d[: d.shape[0] // 2])
    return folder


@pytest.mark.parametrize("fault", ["no valid depth", "truncated file", "wrong size"])
def test_a_refused_replay_frame_is_skipped_logged_and_counted(tmp_path, tabletop_dir,
                                                              height_predictor, fault, caplog):
    camera = ReplayCamera(_replay_with_a_bad_frame(tabletop_dir, tmp_path / "replay", fault))
    planner = GraspPlanner(height_predictor, camera.intrinsics)
    with caplog.at_level(logging.INFO, logger="egagrasp.loop"):
        summary = GraspLoop(camera, planner, None, tmp_path / "run",
                            config=LoopConfig(save_frames=False)).run(3)
    rows = read_rows(tmp_path / "run")
    assert [r["outcome"] for r in rows] == ["planned", "skipped", "planned"]  # the run went on
    skipped = rows[1]
    assert skipped["message"].startswith("frame skipped: ")
    assert "depth_000001.png" in skipped["message"]
    reason, path = skipped["skipped"]["reason"], skipped["skipped"]["path"]
    if fault == "no valid depth":  # the input check names the file and the reason
        assert reason == "depth_without_pixels" and path.endswith("depth_000001.png")
    else:  # the reader's refusal
        assert reason == "refused_frame"
    assert summary["attempts"] == 3 and summary["outcomes"]["skipped"] == 1
    assert summary == summarise(rows)
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["outcomes"]["skipped"] == 1
    assert any("attempt 1: skipped — frame skipped: " in m for m in caplog.messages)


def test_the_run_command_goes_on_after_a_refused_frame(tmp_path, tabletop_dir, capsys):
    folder = _replay_with_a_bad_frame(tabletop_dir, tmp_path / "replay", "no valid depth")
    run = tmp_path / "run"
    assert main(["run", "--camera", f"replay:{folder}", "--attempts", "3", "--run-dir",
                 str(run), "--no-save-frames", "--json"]) == 0  # a skipped frame is no error
    out = json.loads(capsys.readouterr().out)
    assert [a["outcome"] for a in out["attempts"]] == ["planned", "skipped", "planned"]
    assert out["summary"]["outcomes"]["skipped"] == 1


class _PlaneCamera:
    """A bare table seen from above (nothing stands on it)."""

    intrinsics = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)

    def read(self):
        k = self.intrinsics
        depth = np.full((k.height, k.width), 0.7, np.float32)
        return make_frame(np.full((k.height, k.width, 3), 120, np.uint8), depth, k)

    def close(self):
        pass


class _PeakBackend:
    """A network stand-in whose quality peaks at the image centre, whatever it sees."""

    def __init__(self):
        from egagrasp.preprocessing import Preprocessing

        self.preprocessing = Preprocessing(input_size=224)

    def __call__(self, x):
        s = x.shape[-1]
        yy, xx = np.mgrid[0:s, 0:s]
        q = np.exp(-((xx - s / 2) ** 2 + (yy - s / 2) ** 2) / 50.0).astype(np.float32)
        return q, np.ones_like(q), np.zeros_like(q), np.full_like(q, 0.2)


def test_nothing_on_the_support_is_logged_with_the_planners_message(tmp_path, caplog):
    from egagrasp.engine.predict import Predictor

    camera = _PlaneCamera()
    predictor = Predictor(_PeakBackend())
    loose = GraspPlanner(predictor, camera.intrinsics, require_object=False).plan(camera.read())
    assert loose.grasps  # the control: the network does propose a grasp on the bare table
    planner = GraspPlanner(predictor, camera.intrinsics)
    with caplog.at_level(logging.INFO, logger="egagrasp.loop"):
        GraspLoop(camera, planner, None, tmp_path / "run",
                  config=LoopConfig(save_frames=False)).run(1)
    row = read_rows(tmp_path / "run")[0]
    assert row["outcome"] == "no_grasp"
    assert row["message"].startswith("no object above the support: "), row["message"]
    assert row["message"] == row["plan"]["support"]["message"]
    assert row["plan"]["support"]["object"] is False
    assert any(m.startswith("attempt 0: no_grasp — no object above the support: ")
               for m in caplog.messages), caplog.messages
    assert not any("no grasp found" in m for m in caplog.messages)
