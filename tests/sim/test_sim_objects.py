"""Everyday objects (sim.objects): sizes, determinism, the split, physics, restore, grasps."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pybullet")

from egagrasp.sim import objects  # noqa: E402
from egagrasp.sim.scenes import (  # noqa: E402
    EVERYDAY_KINDS,
    KINDS,
    PROCEDURAL_KINDS,
    add_object,
    build_scene,
    is_test_object,
    object_names,
    object_spec,
    plan_scene,
)
from egagrasp.sim.world import World, random_quaternion  # noqa: E402

LO, HI = objects.SIZE_RANGE


@pytest.fixture(autouse=True, scope="module")
def _mesh_cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("EGAGRASP_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield
    mp.undo()


def _two_names(kind: str) -> list[str]:
    """A test and a train object of a kind."""
    return [object_names("test", kind)[1], object_names("train", kind)[3]]


def test_catalogue_and_split():
    assert KINDS == ("urdf", "box", "cyl")  # the default is unchanged
    assert not any(n.split("_")[0] in EVERYDAY_KINDS for n in object_names("all"))
    for kind in EVERYDAY_KINDS:
        test, train, every = (object_names(s, kind) for s in ("test", "train", "all"))
        assert set(test).isdisjoint(train) and sorted(test + train) == sorted(every)
        assert all(int(n[-3:]) % 10 == 0 and is_test_object(n) for n in test)
        assert all(int(n[-3:]) % 10 != 0 for n in train)
        assert len(every) == (objects.PROCEDURAL_COUNT if kind in PROCEDURAL_KINDS
                              else len(objects.PYBULLET_MESHES))
    assert [object_spec(n).variant for n in object_names("test", "mesh")] == ["mug", "teddy"]
    with pytest.raises(ValueError, match="bottle_000..199"):
        object_spec("bottle_200")
    with pytest.raises(ValueError, match="unknown object kinds"):
        object_names("train", ("bottle", "vase"))
    # two test meshes cannot fill a four-object scene: said, not a numpy sampling error
    with pytest.raises(ValueError, match=r"test split of kinds mesh has 2 object\(s\).*takes 4"):
        plan_scene(0, layout="nonclutter", split="test", kinds=("mesh",))
    assert len(plan_scene(0, layout="nonclutter", split="test", kinds=("mesh",),
                          n_objects=2).objects) == 2


def test_procedural_sizes_masses_and_determinism():
    names = object_names("all", PROCEDURAL_KINDS)[::4]
    for name in names:
        spec = object_spec(name)
        side = np.asarray(spec.size)
        assert LO <= side.max() <= HI, (name, side)
        assert side.min() <= objects.GRASP_SIDE, (name, side)  # a jaw fits round it
        assert 0.02 <= spec.mass <= 0.4, (name, spec.mass)
    # the same name: the same spec and the same file, bit for bit, however often it is built
    name = "mug_017"
    path = object_spec(name).path
    text = open(path).read()
    objects.build_shape.cache_clear()
    objects._text_and_digest.cache_clear()
    assert object_spec(name).path == path and open(path).read() == text
    assert text.count("\no part") > 12  # a compound: base, 12 wall sectors, handle pieces
    assert object_spec("mug_017") == object_spec("mug_017")
    assert object_spec("mug_017").size != object_spec("mug_027").size


def test_mesh_cache_written_once(tmp_path, monkeypatch):
    monkeypatch.setenv("EGAGRASP_CACHE", str(tmp_path))
    path = object_spec("bowl_042").path
    assert path.startswith(str(tmp_path / "meshes")) and path.endswith(".obj")
    mtime = (tmp_path / "meshes").stat().st_mtime_ns, open(path).read()
    assert object_spec("bowl_042").path == path
    assert ((tmp_path / "meshes").stat().st_mtime_ns, open(path).read()) == mtime
    assert [p.name for p in (tmp_path / "meshes").iterdir()] == [path.rsplit("/", 1)[1]]


def _drop(world: World, name: str, seed: int = 0) -> int:
    b = add_object(world, object_spec(name), (0, 0, 0.4),
                   random_quaternion(np.random.default_rng(seed)))
    world.move_to_rest_on(b, 0.0, 0.0, 0.005)
    world.settle(max_time=1.5)
    return b


@pytest.mark.parametrize("kind", EVERYDAY_KINDS)
def test_loads_and_settles_on_the_table(kind):
    with World() as w:
        for name in _two_names(kind):
            w.reset()
            b = _drop(w, name)
            pos = w.position(b)
            lin, ang = w.p.getBaseVelocity(b)
            assert np.linalg.norm(lin) < 0.05 and np.linalg.norm(ang) < 0.5, name
            assert 0.0 < pos[2] < 0.15 and np.abs(pos[:2]).max() < 0.25, (name, pos)
            near = w.p.getClosestPoints(b, w.table, 0.005)
            assert near, f"{name} does not rest on the table"
            assert min(c[8] for c in near) > -0.005, f"{name} sinks into the table"
            lo, hi = w.aabb(b)
            assert (hi - lo).max() < 0.35, name  # the (loose, rotated) box stays object-sized
            if kind == "mesh":  # household size, at its own orientation
                w.p.resetBasePositionAndOrientation(b, (0, 0, 1), (0, 0, 0, 1))
                lo, hi = w.aabb(b)
                assert 0.03 <= (hi - lo).max() <= 0.26 and (hi - lo).min() <= 0.10, name


@pytest.mark.parametrize("kind", ["bottle", "mug", "bowl", "tool", "mesh"])
def test_same_name_same_physics(kind):
    runs = []
    for _ in range(2):
        with World() as w:
            b = _drop(w, _two_names(kind)[0], seed=3)
            runs.append((w.pose(b), *w.aabb(b)))
    for a, b in zip(*runs, strict=True):
        assert np.array_equal(a, b)


def test_restore_state_replays_everyday_objects():
    plan = plan_scene(2, seed=5, layout="clutter", split="test", n_objects=5,
                      kinds=EVERYDAY_KINDS)
    with World() as w:
        scene = build_scene(w, plan, settle_time=0.3)
        assert len(scene.bodies) >= 3
        w.p.resetBaseVelocity(scene.bodies[0], [0.2, 0, 0.5], [1, 2, 0])  # something moves
        saved = [w.pose(b) for b in scene.bodies]
        state = w.save_state()

        def run() -> list[np.ndarray]:
            w.step(60)
            return [w.pose(b) for b in scene.bodies]

        live = run()  # the original world goes on (its solver caches warm)
        w.restore_state(state)
        for a, b in zip(saved, [w.pose(b) for b in scene.bodies], strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)  # quaternion round trip
        first = run()
        w.step(40)  # other history in between
        w.restore_state(state)
        again = run()
        # restored worlds are rebuilt from the recorded add_mesh/add_urdf calls: bit-identical
        assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
        gap = max(np.abs(a[:3, 3] - b[:3, 3]).max() for a, b in zip(live, first, strict=True))
        print(f"live vs restored after 0.25 s: {gap * 1000:.3f} mm")
        assert gap < 0.01  # and close to the original run (the warm start differs)


@pytest.mark.parametrize("kind", EVERYDAY_KINDS)
def test_generate_verifies_a_grasp_on_test_objects(kind, tmp_path):
    from egagrasp.sim.generate import GenerateConfig, generate, settings_of

    config = GenerateConfig(scenes=3, objects="test", kinds=(kind,), candidates=8, seed=0)
    summary = generate(tmp_path, config, progress=False)
    assert summary.done == 3 and summary.labelled >= 1 and summary.grasps >= 1
    for meta in tmp_path.glob("*/*_scene.json"):
        for obj in json.loads(meta.read_text())["objects"]:
            assert obj["name"].startswith(f"{kind}_") and is_test_object(obj["name"])
    assert json.loads((tmp_path / "generate.json").read_text())["kinds"] == [kind]
    assert "kinds" not in settings_of(GenerateConfig())  # old folders still resume


def test_cli_kinds_option():
    from egagrasp.cli.sim_cmd import _kinds

    assert _kinds("urdf,box,cyl") == KINDS
    assert _kinds("everyday") == EVERYDAY_KINDS
    assert _kinds("mug, bowl,mug") == ("mug", "bowl")
    with pytest.raises(ValueError, match="--kinds"):
        _kinds("vase")
