"""The factories are library code (issue 25, part 5): ``egagrasp.pipeline.factories`` opens
what ``run``, ``capture``, ``calibrate``, ``label``, ``serve`` and the benchmarks open, the CLI
names them from there, and importing them costs no numpy/torch (the CLI's start-up)."""

from __future__ import annotations

import argparse
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from egagrasp.pipeline import factories


def test_the_cli_and_the_benchmarks_use_the_librarys_factories():
    from egagrasp.cli import run_cmd

    for name in ("load_predictor", "open_camera", "open_robot", "open_sim_cell", "CAMERAS",
                 "ROBOTS"):
        assert getattr(run_cmd, name) is getattr(factories, name), name


def test_importing_the_factories_and_the_pipeline_package_is_light():
    code = textwrap.dedent("""
        import sys
        import egagrasp.pipeline, egagrasp.pipeline.factories, egagrasp.cli.run_cmd
        heavy = [m for m in ("numpy", "torch", "cv2") if m in sys.modules]
        print(",".join(heavy) or "light")
        from egagrasp.pipeline import GraspLoop, GraspPlanner, LoopConfig, Plan  # on first use
        from egagrasp.plan import GraspPlanner as P
        assert GraspPlanner is P
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["light", "ok"], out.stdout


def test_spec_parsing_and_refusals(tabletop_dir):
    assert factories.parse_materials("opaque, specular") == ("opaque", "specular")
    with pytest.raises(ValueError, match="--sim-materials must be a comma list"):
        factories.parse_materials("glassy", "--sim-materials")
    assert "box" in factories.parse_kinds("box,box")
    assert factories.parse_kinds("box,box") == ("box",)
    with pytest.raises(ValueError, match="--kinds must be a comma list"):
        factories.parse_kinds("")
    args = argparse.Namespace(resolution="1280x720", fps=30, gripper=None)
    with pytest.raises(ValueError, match="expected realsense"):
        factories.open_camera("kinect", args, {})
    with pytest.raises(ValueError, match="needs the folder"):
        factories.open_camera("replay:", args, {})
    camera = factories.open_camera(f"replay:{tabletop_dir}", args, {})
    assert camera.intrinsics.shape == (720, 1280)
    assert factories.open_robot("none", args, {}, None) is None
    with pytest.raises(ValueError, match="expected ur:HOST"):
        factories.open_robot("abb:1.2.3.4", args, {}, None)
    with pytest.raises(ValueError, match="needs the controller's address"):
        factories.open_robot("ur", args, {}, None)
    from egagrasp.hardware.robot import SafetyLimits

    robot = factories.open_robot("dry-run", args, {"loop": {"home": [0.1, 0.0, 0.3]}},
                                 SafetyLimits())
    assert np.allclose(robot.current_pose()[:3, 3], [0.1, 0.0, 0.3])


def test_the_sim_cell_factory_names_runs_options():
    pytest.importorskip("pybullet")
    args = argparse.Namespace(sim_layout="isolated", seed=0, sim_split="test", sim_kinds=None,
                              sim_fresh_scenes=False, sim_tilt=0.0, sim_distance=0.8,
                              sim_n_objects=None, sim_materials="opaque,glass")
    with pytest.raises(ValueError, match="--sim-materials must be"):
        factories.open_sim_cell(args)
    args.sim_materials, args.sim_kinds = "opaque", "bricks"
    with pytest.raises(ValueError, match="--sim-kinds must be"):
        factories.open_sim_cell(args)
    args.sim_kinds = "box"
    cell = factories.open_sim_cell(args)
    try:
        assert cell.layout == "isolated" and cell.kinds == ("box",)
    finally:
        cell.close()
