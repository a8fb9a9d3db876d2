"""Every command that runs a network: ``--weights`` defaults to the packaged EGA-Net, loads
through ``egagrasp.models.open_model``, and a missing packaged file is a clear error."""

from __future__ import annotations

import pytest

from egagrasp.cli.main import build_parser, iter_commands, main
from egagrasp.models import DEFAULT_WEIGHTS, hub

BACKEND_COMMANDS = {"predict", "demo", "run", "serve", "visualize", "sim benchmark",
                    "bench service", "label"}
TORCH_ONLY = {"evaluate", "export", "bench camera", "bench label"}


def test_weights_default_and_backend_choices():
    options = {}
    for name, p in iter_commands(build_parser()):
        opts = {a.dest: a for a in p._actions}
        if "weights" in opts:
            options[name] = opts
    assert set(options) == BACKEND_COMMANDS | TORCH_ONLY
    for name, opts in options.items():
        assert opts["weights"].default == DEFAULT_WEIGHTS, name
        assert "model" in opts, name
        if name in BACKEND_COMMANDS:
            assert opts["backend"].default == "torch", name
            assert set(opts["backend"].choices) == {"torch", "onnxruntime", "auto"}, name


@pytest.mark.parametrize("argv", [
    ["predict", "--rgb", "{d}/color.png", "--depth", "{d}/depth.png"],
    ["demo", "--out", "{tmp}/demo"],
    ["sim", "benchmark", "--trials", "1"],
    ["visualize", "--rgb", "{d}/color.png", "--out", "{tmp}/v.png"],
    ["run", "--camera", "replay:{d}"],
    ["export", "--out", "{tmp}/m.onnx"],
    ["evaluate", "--dataset", "cornell", "--root", "{tmp}"],
    ["label", "{tmp}/frames"],  # a folder with a frame: label checks its folder first
], ids=lambda a: " ".join(a[:2]))
def test_missing_packaged_weights_is_a_clear_error(argv, tmp_path, tabletop_dir, monkeypatch,
                                                    capsys):
    empty = tmp_path / "no-weights"
    empty.mkdir()
    monkeypatch.setattr(hub, "weights_dir", lambda: empty)  # an installation without them
    if argv[0] == "label":
        import cv2

        from egagrasp.camera import CameraIntrinsics
        from egagrasp.data.frames import write_frame

        rgb = cv2.cvtColor(cv2.imread(str(tabletop_dir / "color.png")), cv2.COLOR_BGR2RGB)
        depth = cv2.imread(str(tabletop_dir / "depth.png"), cv2.IMREAD_UNCHANGED) * 0.001
        write_frame(tmp_path / "frames", rgb, depth,
                    CameraIntrinsics.from_json(tabletop_dir / "camera.json"))
    rc = main([a.format(d=tabletop_dir, tmp=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"packaged weights '{DEFAULT_WEIGHTS}' are not in this installation" in err
    assert "--weights FILE" in err and "Traceback" not in err
