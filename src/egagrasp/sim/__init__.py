"""PyBullet simulation: scenes, an RGB-D camera with material and stereo models, a floating
parallel-jaw gripper, verified-grasp dataset generation and a pick-and-place benchmark.

pybullet is an optional dependency (``pip install 'egagrasp[sim]'``): importing this package
and its modules works without it; the classes that need it import it when they are used.

>>> from egagrasp.sim import World, SimCamera, Gripper, plan_scene, build_scene
>>> world = World()
>>> scene = build_scene(world, plan_scene(0, seed=0, layout="clutter", split="test"))
>>> frame = SimCamera().capture(world, scene.materials)
>>> grasp_px = AnalyticPolicy(SimCamera().table_depth())(frame).best.grasp   # (5,) pixels
>>> result, pose = attempt_grasp(world, Gripper(world), grasp_px, frame.depth,
...                              frame.intrinsics, frame.T_world_camera)

Datasets: :func:`egagrasp.sim.generate.generate`; benchmark: :func:`run_benchmark`.  See
docs/simulation.md.
"""

from .benchmark import BenchmarkConfig, run_benchmark, summarize, wilson_interval
from .camera import Frame, SimCamera, default_intrinsics, default_pose
from .generate import GenerateConfig, generate_scene
from .gripper import Gripper, GripperParams, TrialResult, attempt_grasp, execute_grasp
from .materials import StereoNoise, apply_materials, stereo_depth
from .policies import (
    AnalyticPolicy,
    ModelPolicy,
    OraclePolicy,
    Plan,
    RandomPolicy,
    make_policy,
    sample_candidates,
)
from .scenes import (
    LAYOUTS,
    MATERIALS,
    ObjectSpec,
    Scene,
    ScenePlan,
    build_scene,
    is_test_object,
    object_names,
    object_spec,
    plan_scene,
)
from .world import World

__all__ = [
    "AnalyticPolicy", "BenchmarkConfig", "Frame", "GenerateConfig", "Gripper", "GripperParams",
    "LAYOUTS", "MATERIALS", "ModelPolicy", "ObjectSpec", "OraclePolicy", "Plan", "RandomPolicy",
    "Scene", "ScenePlan", "SimCamera", "StereoNoise", "TrialResult", "World", "apply_materials",
    "attempt_grasp", "build_scene", "default_intrinsics", "default_pose", "execute_grasp",
    "generate_scene", "is_test_object", "make_policy", "object_names",
    "object_spec", "plan_scene", "run_benchmark", "sample_candidates", "stereo_depth",
    "summarize", "wilson_interval",
]
