"""Thin and flat objects (sim.objects ``thin``): sizes from the written meshes, the split,
determinism, resting pose, verified grasps."""

from __future__ import annotations

import collections
import json

import numpy as np
import pytest

from egagrasp.sim import objects
from egagrasp.sim.scenes import (
    ALL_KINDS,
    EVERYDAY_KINDS,
    KINDS,
    _name_seed,
    is_test_object,
    object_names,
    object_spec,
)

#: docs/simulation.md's thin table: variant → (names, length, width, height (m),
#: plausible mass (kg)); length/width = the lying object's long/short side
TABLE = {
    "pen": (20, (0.12, 0.16), (0.008, 0.011), (0.0085, 0.0125), (0.006, 0.013)),
    "marker": (10, (0.12, 0.15), (0.0115, 0.0145), (0.012, 0.0145), (0.017, 0.026)),
    "key": (10, (0.055, 0.075), (0.02, 0.027), (0.0055, 0.008), (0.009, 0.015)),
    "key on a ring": (10, (0.075, 0.10), (0.022, 0.03), (0.0055, 0.0075), (0.012, 0.017)),
    "fork": (20, (0.148, 0.20), (0.02, 0.027), (0.004, 0.010), (0.024, 0.082)),
    "spoon": (20, (0.148, 0.20), (0.015, 0.037), (0.006, 0.010), (0.024, 0.082)),
    "knife": (20, (0.148, 0.20), (0.015, 0.022), (0.004, 0.010), (0.024, 0.082)),
    "cable coil": (20, (0.065, 0.11), (0.058, 0.105), (0.005, 0.011), (0.014, 0.05)),
    "cable": (10, (0.17, 0.24), (0.03, 0.075), (0.006, 0.0105), (0.011, 0.025)),
    "wallet": (20, (0.09, 0.12), (0.07, 0.10), (0.008, 0.0151), (0.038, 0.078)),
    "card case": (10, (0.09, 0.10), (0.055, 0.065), (0.004, 0.006), (0.02, 0.028)),
    "sunglasses": (30, (0.12, 0.147), (0.035, 0.047), (0.010, 0.014), (0.02, 0.037)),
}


def _obj_vertices(text: str) -> np.ndarray:
    """The vertices of an OBJ text (parsed, not taken from the shape's parts)."""
    return np.array([[float(c) for c in line.split()[1:4]] for line in text.splitlines()
                     if line.startswith("v ")])


def test_catalogue_split_and_kinds():
    names = object_names("all", "thin")
    assert names == [f"thin_{n:03d}" for n in range(200)]
    test = object_names("test", "thin")
    assert test == [f"thin_{n:03d}" for n in range(0, 200, 10)]
    assert all(is_test_object(n) for n in test)
    assert set(object_names("train", "thin")) == set(names) - set(test)
    # registered: `all` has it, the defaults and `everyday` do not (old folders resume)
    assert "thin" in ALL_KINDS and "thin" not in KINDS and "thin" not in EVERYDAY_KINDS
    from egagrasp.cli.sim_cmd import _kinds

    assert _kinds("thin") == ("thin",) and "thin" in _kinds("all")
    assert "thin" not in _kinds("everyday")
    # every variant is among the test objects, in the numbers of the table
    variants = collections.Counter(object_spec(n).variant for n in names)
    assert dict(variants) == {v: row[0] for v, row in TABLE.items()}
    assert {object_spec(n).variant for n in test} == set(TABLE)
    with pytest.raises(ValueError, match="thin_000..199"):
        object_spec("thin_200")


def test_sizes_and_masses_of_all_200_names():
    """Sizes of every name (its parts' points) within the docs' table; for the test objects
    the same from the written OBJ's vertices."""
    lo_h, hi_h = objects.THIN_HEIGHT
    for name in object_names("all", "thin"):
        shape = objects.build_shape(name, _name_seed(name))
        v = np.vstack(shape.parts)
        if is_test_object(name):  # what is written: the hulls' vertices span the same box
            w = _obj_vertices(shape.obj_text())
            np.testing.assert_allclose(w.min(0), v.min(0), atol=2e-6)
            np.testing.assert_allclose(w.max(0), v.max(0), atol=2e-6)
        ext = v.max(0) - v.min(0)
        n, length, width, height, mass = TABLE[shape.variant]
        long_side, short_side = max(ext[:2]), min(ext[:2])
        assert length[0] <= long_side <= length[1], (name, shape.variant, ext)
        assert width[0] <= short_side <= width[1], (name, shape.variant, ext)
        assert height[0] <= ext[2] <= height[1], (name, shape.variant, ext)
        # lying flat: thinner than the gripper closes on, taller than its 3 mm clearance
        assert lo_h <= ext[2] <= hi_h
        assert mass[0] <= shape.nominal_mass <= mass[1], (name, shape.nominal_mass)
        assert shape.mass == max(shape.nominal_mass, objects.THIN_SIM_MIN_MASS)


def test_same_name_same_file_bit_for_bit(tmp_path, monkeypatch):
    monkeypatch.setenv("EGAGRASP_CACHE", str(tmp_path))
    paths = {}
    for name in ("thin_000", "thin_013", "thin_044"):
        paths[name] = object_spec(name).path
    texts = {n: open(p, "rb").read() for n, p in paths.items()}
    objects.build_shape.cache_clear()
    objects._text_and_digest.cache_clear()
    for name, path in paths.items():
        assert object_spec(name).path == path and open(path, "rb").read() == texts[name]
    assert len(set(texts.values())) == 3
    # a different name of the same variant is a different object
    assert object_spec("thin_000").variant == object_spec("thin_007").variant == "sunglasses"
    assert object_spec("thin_000").size != object_spec("thin_007").size


@pytest.fixture(scope="module", autouse=True)
def _cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("EGAGRASP_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


def test_dropped_thin_objects_lie_flat_deterministically():
    pytest.importorskip("pybullet")
    from egagrasp.sim.scenes import ScenePlan, build_scene
    from egagrasp.sim.world import World

    # one of each variant (the test objects thin_000 … thin_110 cover all twelve)
    names = [f"thin_{n:03d}" for n in range(0, 120, 10)]
    runs = []
    for _ in range(2):
        with World() as w:
            out = []
            for i, name in enumerate(names):
                plan = ScenePlan(i, 3, "isolated", [name], ["opaque"])
                scene = build_scene(w, plan, settle_time=1.0)
                (b,) = scene.bodies
                spec = object_spec(name)
                # the settled body's height above the table: its mesh's vertices in the world
                R = w.pose(b)
                v = objects.build_shape(name, _name_seed(name)).parts
                pts = np.vstack(v) @ R[:3, :3].T + R[:3, 3]
                out.append((spec.variant, float(pts[:, 2].max()), float(pts[:, 2].min()),
                            w.pose(b)))
            runs.append(out)
    for (variant, top, bottom, pose), (_, _, _, pose2) in zip(*runs, strict=True):
        assert np.array_equal(pose, pose2), variant  # same name, same seed: same physics
        assert -0.002 < bottom < 0.002, (variant, bottom)  # resting on the table
        assert top < objects.THIN_HEIGHT[1] + 0.004, (variant, top)  # lying, not on edge


def test_generate_verifies_grasps_on_thin_test_objects(tmp_path):
    pytest.importorskip("pybullet")
    from egagrasp.sim.generate import GenerateConfig, generate

    config = GenerateConfig(scenes=3, objects="test", kinds=("thin",), candidates=8, seed=1)
    summary = generate(tmp_path, config, progress=False)
    assert summary.done == 3 and summary.labelled >= 2 and summary.grasps >= 3
    metas = [json.loads(p.read_text()) for p in tmp_path.glob("*/*_scene.json")]
    assert all(o["name"].startswith("thin_") for m in metas for o in m["objects"])
