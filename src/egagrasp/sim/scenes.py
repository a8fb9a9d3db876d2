"""Object catalogue with a fixed object-wise split, and seeded scene layouts.

Objects (names are the object ids used for object-wise splits):

* ``urdf_000`` … ``urdf_999``: pybullet_data's ``random_urdfs`` (random convex-blob meshes,
  0.1 kg, ≈ 0.04 × 0.10 × 0.13 m at their URDF scale).  ``urdf_168`` and ``urdf_824`` are
  excluded: their meshes do not load (pybullet falls back to a 6 mm box).
* ``box_000`` … ``box_199`` and ``cyl_000`` … ``cyl_199``: procedural primitives whose sizes
  follow from the name (so an id always means the same object), sized so at least one side
  fits the gripper (≤ 0.10 m, opening 0.14 m).
* everyday objects (:data:`EVERYDAY_KINDS`, :mod:`.objects`): ``bottle``, ``can``, ``mug``,
  ``bowl``, ``fruit``, ``tool``, ``toy``, ``flat`` (``_000`` … ``_199`` each, procedural from
  the name) and ``mesh_000`` … ``mesh_011`` (pybullet_data's household-like models).  Not in
  the default :data:`KINDS`; ask for them with ``kinds=``.
* thin and flat objects (:data:`THIN_KINDS`, :mod:`.objects`): ``thin_000`` … ``thin_199``
  (pens, keys, cutlery, cables, wallets, folded sunglasses; 4–15 mm high).  Not in ``KINDS``
  nor in ``EVERYDAY_KINDS``; ask for them with ``kinds=("thin",)``.

Split: an object is a *test* object when its number ends in 0 (100 random_urdfs + 20 boxes + 20
cylinders; 20 of each procedural everyday kind and of ``thin``; 2 meshes), a *train* object
otherwise.

Layouts (``plan_scene`` → ``build_scene``):

* ``isolated``: one object dropped near the table centre with a random orientation;
* ``nonclutter``: several objects (default 4) set apart (≥ 3 cm between their axis-aligned
  bounding boxes; an object that finds no room is left out);
* ``clutter``: several objects (default 5) dropped one after another into a small disc
  (radius 4 cm), so they pile up and touch.

Everything is seeded: the same (seed, index, …) gives the same plan and the same physics.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass, field

import numpy as np

from . import objects as everyday
from .objects import BUILT_KINDS, EVERYDAY_KINDS, PROCEDURAL_KINDS, THIN_KINDS  # noqa: F401
from .world import TABLE_Z, World, random_quaternion

LAYOUTS = ("isolated", "nonclutter", "clutter")
SPLITS = ("train", "test", "all")
#: the default kinds (blobs, boxes, cylinders)
KINDS = ("urdf", "box", "cyl")
#: every kind :func:`object_names` knows (the default ones, :data:`EVERYDAY_KINDS` and
#: :data:`THIN_KINDS`)
ALL_KINDS = (*KINDS, *EVERYDAY_KINDS, *THIN_KINDS)
MATERIALS = ("opaque", "transparent", "specular")

#: random_urdfs whose meshes fail to load (pybullet substitutes a 6 mm box)
BROKEN_URDFS = frozenset({168, 824})
_COUNT = {"urdf": 1000, "box": 200, "cyl": 200,
          **{k: everyday.PROCEDURAL_COUNT for k in BUILT_KINDS},
          everyday.MESH_KIND: len(everyday.PYBULLET_MESHES)}
#: half side of the square the camera sees well (m); objects outside it are removed
WORKSPACE = 0.16
#: free space between the bounding boxes of non-clutter objects (m)
GAP = 0.03
_PALETTE = np.array([[0.85, 0.20, 0.15], [0.15, 0.55, 0.85], [0.95, 0.75, 0.10],
                     [0.20, 0.70, 0.30], [0.60, 0.30, 0.75], [0.95, 0.50, 0.15],
                     [0.30, 0.30, 0.30], [0.10, 0.70, 0.70], [0.80, 0.40, 0.55]])


def _name_seed(name: str) -> int:
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")


def _name_rng(name: str) -> np.random.Generator:
    """A generator seeded by an object's name (so its size/colour never change)."""
    return np.random.default_rng(_name_seed(name))


def urdf_root() -> str:
    import pybullet_data

    return os.path.join(pybullet_data.getDataPath(), "random_urdfs")


@dataclass(frozen=True)
class ObjectSpec:
    """How to build one catalogue object.

    ``size``: box full extents (x, y, z) or cylinder (radius, height), m; for ``urdf`` ();
    for everyday kinds the full AABB sides (x, y, z) in the object's own frame, m.
    ``scale``: URDF / mesh global scaling (urdf and mesh only).
    ``variant``: what an everyday object is (``banana``, ``hammer``, ``duck`` …).
    """

    name: str
    kind: str
    size: tuple[float, ...] = ()
    scale: float = 1.0
    mass: float = 0.1
    rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)
    variant: str = ""

    @property
    def number(self) -> int:
        return int(self.name.rsplit("_", 1)[1])

    @property
    def path(self) -> str:
        """The file it is loaded from (a procedural mesh is written to the cache first)."""
        n = self.number
        if self.kind in BUILT_KINDS:
            return everyday.mesh_file(self.name, _name_seed(self.name))
        if self.kind == everyday.MESH_KIND:
            return everyday.pybullet_data_path(everyday.PYBULLET_MESHES[n].file)
        return os.path.join(urdf_root(), f"{n:03d}", f"{n:03d}.urdf")


def _check_one_of(what: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{what} must be one of {allowed}, got {value!r}")


def _known(what: str, names, known: tuple[str, ...]) -> tuple[str, ...]:
    """``names`` (one name or several) as a tuple; ValueError listing those not ``known``."""
    names = (names,) if isinstance(names, str) else tuple(names)
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown {what} {bad}; known: {known}")
    return names


def is_test_object(name: str) -> bool:
    """The fixed object-wise split: ids whose number ends in 0 are test objects."""
    return int(name.rsplit("_", 1)[1]) % 10 == 0


def object_names(split: str = "train", kinds=KINDS) -> list[str]:
    """Catalogue names of a split (``train`` | ``test`` | ``all``) and kinds."""
    _check_one_of("split", split, SPLITS)
    kinds = _known("object kinds", kinds, ALL_KINDS)
    names = []
    for kind in kinds:
        for n in range(_COUNT[kind]):
            if kind == "urdf" and n in BROKEN_URDFS:
                continue
            name = f"{kind}_{n:03d}"
            if split == "all" or (split == "test") == is_test_object(name):
                names.append(name)
    return names


def object_spec(name: str) -> ObjectSpec:
    """The (deterministic) spec of a catalogue object."""
    try:
        kind, num = name.rsplit("_", 1)
        n = int(num)
    except ValueError:
        raise ValueError(f"unknown object {name!r}: expected KIND_NNN with KIND one of "
                         f"{ALL_KINDS}") from None
    if kind not in ALL_KINDS or not 0 <= n < _COUNT[kind]:
        raise ValueError(f"unknown object {name!r}: expected urdf_000..999, box_000..199, "
                         f"cyl_000..199, {', '.join(f'{k}_000..199' for k in BUILT_KINDS)}"
                         f" or mesh_000..{_COUNT['mesh'] - 1:03d}")
    if kind in BUILT_KINDS:
        shape = everyday.build_shape(name, _name_seed(name))
        return ObjectSpec(name, kind, size=tuple(float(s) for s in shape.extents),
                          mass=shape.mass, rgba=shape.rgba, variant=shape.variant)
    rng = _name_rng(name)
    if kind == everyday.MESH_KIND:
        model = everyday.PYBULLET_MESHES[n]
        scale = float(rng.uniform(*model.scale))
        rgba = (*_PALETTE[rng.integers(len(_PALETTE))], 1.0)  # for OBJs (URDFs keep theirs)
        return ObjectSpec(name, kind, scale=scale, mass=model.mass, rgba=rgba,
                          variant=model.label)
    rgba = (*_PALETTE[rng.integers(len(_PALETTE))], 1.0)
    if kind == "urdf":
        # scaled to 0.7–0.9 so several fit the camera's 0.40 m view and the gripper
        return ObjectSpec(name, kind, scale=float(rng.uniform(0.7, 0.9)), mass=0.1, rgba=rgba)
    if kind == "box":
        grip = rng.uniform(0.025, 0.08)  # the side the gripper can close on
        other = rng.uniform(0.03, 0.12)
        height = rng.uniform(0.025, 0.08)
        size = (float(grip), float(other), float(height))
        mass = float(np.clip(400.0 * np.prod(size), 0.04, 0.3))  # ~400 kg/m³ (packaging)
        return ObjectSpec(name, kind, size=size, mass=mass, rgba=rgba)
    radius = rng.uniform(0.015, 0.04)
    height = rng.uniform(0.03, 0.12)
    mass = float(np.clip(400.0 * np.pi * radius**2 * height, 0.04, 0.3))
    return ObjectSpec(name, kind, size=(float(radius), float(height)), mass=mass, rgba=rgba)


def drop_orientation(spec: ObjectSpec, rng: np.random.Generator
                     ) -> tuple[float, float, float, float]:
    """The orientation an object is dropped with: uniformly random, except for thin objects,
    which are laid down in their resting pose (any yaw, upside down in 30 %, tilted σ 2°)
    — dropped at random a wallet can land and stay on its edge, which is not what a thin
    object on a table looks like."""
    if spec.kind not in THIN_KINDS:
        return random_quaternion(rng)
    yaw = rng.uniform(0, 2 * np.pi)
    roll = np.pi if rng.random() < 0.3 else 0.0
    tilt = rng.normal(0.0, np.deg2rad(2.0), 2)
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("ZXY", [yaw, roll + tilt[0], tilt[1]]).as_quat()
    return tuple(float(c) for c in q)


def add_object(world: World, spec: ObjectSpec, position, orientation=(0, 0, 0, 1)) -> int:
    """Add a catalogue object (its centre at ``position``)."""
    if spec.kind == "urdf":
        return world.add_urdf(spec.path, position, orientation, scale=spec.scale,
                              name=spec.name)
    if spec.kind in BUILT_KINDS:  # centred on its CoM
        return world.add_mesh(spec.path, position, orientation, mass=spec.mass,
                              rgba=spec.rgba, name=spec.name)
    if spec.kind == everyday.MESH_KIND:
        path = spec.path
        if path.endswith(".urdf"):
            return world.add_urdf(path, position, orientation, scale=spec.scale,
                                  name=spec.name, mass=spec.mass)
        return world.add_mesh(path, position, orientation, scale=spec.scale, mass=spec.mass,
                              rgba=spec.rgba, name=spec.name, com=everyday.mesh_centre(path))
    if spec.kind == "box":
        return world.add_box(tuple(s / 2 for s in spec.size), position, orientation,
                             mass=spec.mass, rgba=spec.rgba, name=spec.name)
    r, h = spec.size
    return world.add_cylinder(r, h, position, orientation, mass=spec.mass, rgba=spec.rgba,
                              name=spec.name)


# ----------------------------------------------------------------------------- planning


@dataclass
class ScenePlan:
    """Everything that decides a scene, drawn cheaply (no physics) from the seeds."""

    index: int
    seed: int
    layout: str
    objects: list[str]
    materials: list[str]
    table_rgba: tuple[float, float, float, float] = (0.82, 0.80, 0.76, 1.0)
    extra: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        """Scene id used in file names."""
        return f"{self.index:06d}"

    def rng(self, purpose: str) -> np.random.Generator:
        """An independent generator per purpose (layout, camera noise, candidates, …)."""
        tag = int.from_bytes(hashlib.sha256(purpose.encode()).digest()[:4], "little")
        return np.random.default_rng(np.random.SeedSequence([self.seed, self.index, tag]))

    def to_dict(self) -> dict:
        return asdict(self)


def plan_scene(index: int, seed: int = 0, layout: str = "isolated", split: str = "train",
               n_objects: int | None = None, materials=("opaque",), kinds=KINDS) -> ScenePlan:
    """Draw scene ``index`` of the run seeded ``seed``: which objects, which materials."""
    _check_one_of("layout", layout, LAYOUTS)
    materials = _known("materials", materials, MATERIALS)
    names = object_names(split, kinds)
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    if n_objects is None:
        n_objects = {"isolated": 1, "nonclutter": 4, "clutter": 5}[layout]
    if layout == "isolated":
        n_objects = 1
    if n_objects > len(names):
        raise ValueError(f"the {split} split of kinds {','.join(kinds)} has {len(names)} "
                         f"object(s) but a {layout} scene takes {n_objects}: ask for at most "
                         f"{len(names)} objects per scene (n_objects, --n-objects) or add kinds")
    chosen = [names[i] for i in rng.choice(len(names), size=n_objects, replace=False)]
    mats = [materials[i] for i in rng.integers(len(materials), size=n_objects)]
    shade = rng.uniform(0.55, 0.9)
    tint = rng.uniform(-0.05, 0.05, size=3)
    table = tuple(float(c) for c in np.clip(shade + tint, 0, 1)) + (1.0,)
    return ScenePlan(int(index), int(seed), layout, chosen, mats, table_rgba=table)


# ----------------------------------------------------------------------------- building


@dataclass
class Scene:
    """A built scene: body ids of its objects (in plan order; removed ones are dropped)."""

    plan: ScenePlan
    bodies: list[int]
    names: list[str]
    materials: dict[int, str]
    settle_time: float = 0.0

    def to_dict(self, world: World) -> dict:
        objs = []
        for b, n in zip(self.bodies, self.names, strict=True):
            T = world.pose(b)
            objs.append({"body": b, "name": n, "material": self.materials[b],
                         "T_world_com": T.tolist()})
        return {"plan": self.plan.to_dict(), "objects": objs}


def build_scene(world: World, plan: ScenePlan, settle_time: float = 1.0) -> Scene:
    """Reset ``world`` and build ``plan``'s layout, then let the physics settle."""
    world.reset(table_rgba=plan.table_rgba)
    rng = plan.rng("layout")
    specs = [object_spec(n) for n in plan.objects]
    bodies: list[int] = []
    mats: dict[int, str] = {}
    park = np.array([0.0, 0.0, 2.0])
    if plan.layout in ("isolated", "nonclutter"):
        placed: list[tuple[float, float, float, float]] = []  # x, y, half sizes of the AABB
        for spec, mat in zip(specs, plan.materials, strict=True):
            b = add_object(world, spec, park, drop_orientation(spec, rng))
            lo, hi = world.aabb(b)
            hx, hy = (hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2
            for _ in range(200):
                if plan.layout == "isolated":
                    x, y = rng.uniform(-0.03, 0.03, size=2)
                else:
                    x = rng.uniform(-1, 1) * max(WORKSPACE - hx, 0.0)
                    y = rng.uniform(-1, 1) * max(WORKSPACE - hy, 0.0)
                if all(abs(x - px) > hx + qx + GAP or abs(y - py) > hy + qy + GAP
                       for px, py, qx, qy in placed):
                    break
            else:  # no room left: the scene has fewer objects
                world.remove(b)
                continue
            world.move_to_rest_on(b, x, y, TABLE_Z + 0.005)
            placed.append((x, y, hx, hy))
            bodies.append(b)
            mats[b] = mat
    else:  # clutter: drop one after another into a small disc
        for spec, mat in zip(specs, plan.materials, strict=True):
            b = add_object(world, spec, park, drop_orientation(spec, rng))
            top = max([world.aabb(o)[1][2] for o in bodies] + [TABLE_Z])
            rad, ang = 0.04 * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
            world.move_to_rest_on(b, rad * np.cos(ang), rad * np.sin(ang), top + 0.01)
            bodies.append(b)
            mats[b] = mat
            world.step(36)  # 0.15 s: let it land before the next one
    t = world.settle(max_time=settle_time)
    # objects that rolled out of the camera's view or off the table are removed
    keep = []
    for b in bodies:
        pos = world.position(b)
        if abs(pos[0]) > WORKSPACE + 0.02 or abs(pos[1]) > WORKSPACE + 0.02 or pos[2] < -0.05:
            world.remove(b)
            mats.pop(b)
        else:
            keep.append(b)
    names = [world.objects[b] for b in keep]
    return Scene(plan, keep, names, mats, settle_time=t)
