"""``backend="auto"`` (issue 26): torch and ONNX Runtime timed once, the faster kept.

Tolerances: whichever runtime it picks, the default model's top-5 grasps on the shared
1280×720 frame are torch's: as many, centres within 1 px, openings and jaws within 1 px,
angles within 1° (the two runtimes' maps agree to ~1e-5; measured: identical grasps).
Timings are not asserted: the choice itself is forced by replacing the timer.
"""

from __future__ import annotations

import builtins

import numpy as np
import pytest

from egagrasp import models
from egagrasp.engine.predict import Predictor
from egagrasp.grasp import geometry
from egagrasp.models import hub
from egagrasp.models.hub import DEFAULT_WEIGHTS

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")


@pytest.fixture(scope="module")
def frame(tabletop_frame):
    return tabletop_frame


@pytest.fixture(scope="module")
def torch_grasps(frame):
    rgb, depth, k = frame
    p = Predictor(models.open_model(DEFAULT_WEIGHTS, log=None))
    return p.predict(rgb, depth, top_k=5, camera=k).grasps


def _same_grasps(a: np.ndarray, b: np.ndarray) -> None:
    assert len(a) == len(b) == 5
    assert np.hypot(*(a[:, :2] - b[:, :2]).T).max() <= 1.0
    assert np.degrees(np.abs(geometry.wrap_angle(a[:, 2] - b[:, 2]))).max() <= 1.0
    assert np.abs(a[:, 3:5] - b[:, 3:5]).max() <= 1.0


@pytest.mark.parametrize("faster", ["torch", "onnxruntime", "onnxruntime, 1 thread"])
def test_auto_gives_the_torch_grasps_whichever_runtime_it_keeps(frame, torch_grasps, faster,
                                                                monkeypatch, tmp_path):
    monkeypatch.setenv("EGAGRASP_CACHE", str(tmp_path))
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    monkeypatch.setattr(hub, "time_backends", lambda runs, x, repeats=5: {
        name: 1.0 if name == faster else 2.0 for name in runs})
    lines: list[str] = []
    net = models.open_model(DEFAULT_WEIGHTS, backend="auto", log=lines.append)
    runtime = "torch" if faster == "torch" else "onnxruntime"
    assert net.backend_choice["choice"] == faster
    assert net.backend_choice["backend"] == runtime
    assert net.backend_choice["input"] == [1, 1, *hub.AUTO_VIEW]  # a camera-aware model
    assert (type(net).__name__ == "OnnxGraspModel") == (runtime == "onnxruntime")
    if faster.endswith("1 thread"):
        assert net.session.get_session_options().intra_op_num_threads == 1
    assert lines and lines[-1].startswith(f"backend auto: {faster} (")
    rgb, depth, k = frame
    predictor = Predictor(net)
    from egagrasp.cli.predict_cmd import backend_name

    assert backend_name(predictor) == runtime
    _same_grasps(predictor.predict(rgb, depth, top_k=5, camera=k).grasps, torch_grasps)


def test_auto_times_both_runtimes_and_keeps_the_faster(monkeypatch, tmp_path):
    monkeypatch.setenv("EGAGRASP_CACHE", str(tmp_path))
    net = models.open_model(DEFAULT_WEIGHTS, backend="auto", log=None)
    choice = net.backend_choice
    assert {"torch", "onnxruntime"} <= set(choice["ms"])
    assert all(ms > 0 for ms in choice["ms"].values())
    assert choice["choice"] == min(choice["ms"], key=choice["ms"].get)


def test_time_backends_warms_up_then_alternates_the_order():
    calls: list[str] = []
    runs = {"a": lambda x: calls.append("a"), "b": lambda x: calls.append("b")}
    times = hub.time_backends(runs, None, repeats=3)
    assert calls == ["a", "a", "b", "b",  # two warm-up runs each
                     "a", "b", "b", "a", "a", "b"]  # then the order reversed every round
    assert set(times) == {"a", "b"} and all(t >= 0 for t in times.values())


def test_auto_without_onnxruntime_is_torch(monkeypatch):
    real_import = builtins.__import__

    def no_onnxruntime(name, *args, **kwargs):
        if name == "onnxruntime":
            raise ImportError("No module named 'onnxruntime'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_onnxruntime)
    net = models.open_model(DEFAULT_WEIGHTS, backend="auto", log=None)
    assert isinstance(net, models.GraspNet)
    assert net.backend_choice == {"backend": "torch", "why": "onnxruntime not installed"}


def test_onnx_runtime_pool_does_not_spin_unless_asked(tmp_path, monkeypatch):
    monkeypatch.setenv("EGAGRASP_CACHE", str(tmp_path))
    from egagrasp.models.export import OnnxGraspModel

    path = models.open_model(DEFAULT_WEIGHTS, backend="onnxruntime", log=None).path
    key = "session.intra_op.allow_spinning"
    quiet = OnnxGraspModel(path).session.get_session_options()
    assert quiet.get_session_config_entry(key) == "0"
    spinning = OnnxGraspModel(path, spinning=True).session.get_session_options()
    try:
        value = spinning.get_session_config_entry(key)
    except Exception:  # noqa: BLE001  (not set: the runtime's default, spinning)
        value = "1"
    assert value == "1"


def test_predict_command_accepts_auto(capsys, tabletop_dir, monkeypatch, tmp_path):
    import json

    from egagrasp.cli.main import main

    monkeypatch.setenv("EGAGRASP_CACHE", str(tmp_path))
    rc = main(["predict", "--rgb", str(tabletop_dir / "color.png"), "--depth",
               str(tabletop_dir / "depth.png"), "--camera", str(tabletop_dir / "camera.json"),
               "--backend", "auto", "--top-k", "3", "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    out = json.loads(captured.out)
    assert out["backend"] in ("torch", "onnxruntime")
    assert "backend auto: " + out["backend"] in captured.err
