"""Everyday objects: procedural household shapes built from their name, and pybullet_data's
household-like meshes.

Procedural kinds (``bottle_000`` … ``flat_199``; 200 names each):

* ``bottle``: a lathe profile (bevelled foot, body, a curved shoulder, neck, cap);
* ``can``: a bevelled cylinder (tuna tin to tall drink can);
* ``mug``: a hollow cylinder (base + wall sectors) with a half-ring handle;
* ``bowl``: a concave shell of revolution (foot disc + curved wall sectors);
* ``fruit``: banana, cucumber and chili (capsule chains along an arc), apple/orange, pear;
* ``tool``: hammer, screwdriver, spatula (a handle cylinder and a head);
* ``toy``: L and T blocks, a duck (ellipsoid blobs), a car (box body, wheel cylinders);
* ``flat``: book, phone/remote, coaster (1–2.5 cm thick plates);
* ``thin`` (:data:`THIN_KINDS`, not part of :data:`EVERYDAY_KINDS`): objects 4–15 mm high
  lying flat, on which a depth camera sees almost nothing — pen/marker, key, fork/spoon/knife,
  cable (coil or segment), wallet/card case, folded sunglasses.

How they are built: every object is a list of *convex parts* (point sets; each one's convex
hull is a part).  pybullet gives a dynamic body one convex hull per collision shape, and a
mesh file with several ``o`` groups becomes a compound of one hull per group — so each object
is written as one Wavefront OBJ, one group per part, and loaded once as both its collision and
its visual shape (:meth:`World.add_mesh`): a single rigid base body, so AABBs, poses, colour
changes and segmentation ids work as for a box.  Concave shapes (bowls, mugs) are concave
because their parts are.  The mesh is centred on the parts' centre of mass (parts have their
own densities: a hammer's head is steel, its handle wood), which pybullet takes as the body's
CoM.

Everything follows from the name: a generator seeded by it draws the variant and the sizes,
the OBJ text is a pure function of those, and its file name carries a hash of the text, so the
same name is always the same file, bit for bit, in every process.  Files are written
atomically to ``$EGAGRASP_CACHE/meshes`` (default ``~/.cache/egagrasp/meshes``) and reused.

``mesh_000`` … ``mesh_011``: pybullet_data's household-like models (:data:`PYBULLET_MESHES`),
scaled from the name to household sizes.
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PROCEDURAL_KINDS = ("bottle", "can", "mug", "bowl", "fruit", "tool", "toy", "flat")
#: pybullet_data's meshes
MESH_KIND = "mesh"
EVERYDAY_KINDS = (*PROCEDURAL_KINDS, MESH_KIND)
#: thin and flat objects (4–15 mm high); not in ``everyday``, so folders generated with
#: ``--kinds everyday`` before they existed still resume
THIN_KINDS = ("thin",)
#: every kind built from convex parts by :func:`build_shape` (one OBJ per object)
BUILT_KINDS = (*PROCEDURAL_KINDS, *THIN_KINDS)
#: overall height (m) of a ``thin`` object lying in its own frame, all variants; below the
#: gripper's fingertip clearance above the table (3 mm) a grasp can never be verified, so
#: every variant has a part at least 4 mm high
THIN_HEIGHT = (0.004, 0.0155)
#: the least mass (kg) a ``thin`` object is simulated with: squeezed by the gripper's 40 N
#: fingers (50 g each), lighter bodies tunnel through them in Bullet — measured on a pen,
#: 4 grasps each: 0/4 at 10 g, 3/4 at 20 g, 4/4 from 30 g; a key's head 1/3 at 30 g, 3/3
#: at 45 g — so the plausible mass (:attr:`Shape.nominal_mass`, 6–80 g) is raised to this
THIN_SIM_MIN_MASS = 0.045
#: names per procedural kind
PROCEDURAL_COUNT = 200
#: overall size (largest AABB side, m) every everyday object keeps, and the most its
#: narrowest side may be (so a parallel jaw opening 0.14 m fits round it in some pose)
SIZE_RANGE = (0.03, 0.25)
GRASP_SIDE = 0.10

#: the ring resolution of round parts (segments round the axis)
_SEG = 20


@dataclass(frozen=True)
class PybulletMesh:
    """One of pybullet_data's models: its file (relative to ``pybullet_data.getDataPath()``),
    the range its scale is drawn from (so its largest side is 5–20 cm) and its mass (kg)."""

    label: str
    file: str
    scale: tuple[float, float]
    mass: float


#: ``mesh_NNN`` is ``PYBULLET_MESHES[NNN]``; test objects (number ends in 0): mug, teddy
PYBULLET_MESHES = (
    PybulletMesh("mug", "objects/mug.urdf", (0.75, 0.95), 0.25),
    PybulletMesh("duck", "duck_vhacd.urdf", (0.8, 1.4), 0.08),
    PybulletMesh("lego brick", "lego/lego.urdf", (1.4, 2.5), 0.04),
    PybulletMesh("soccer ball", "soccerball.urdf", (0.06, 0.09), 0.06),
    PybulletMesh("jenga block", "jenga/jenga.urdf", (0.8, 1.2), 0.05),
    PybulletMesh("domino", "domino/domino.urdf", (1.6, 2.4), 0.03),
    PybulletMesh("stick", "block.urdf", (1.0, 1.5), 0.03),
    PybulletMesh("toy prism", "toys/prism.obj", (0.6, 1.0), 0.05),
    PybulletMesh("toy cylinder", "toys/cylinder.obj", (0.6, 1.0), 0.05),
    PybulletMesh("toy cube", "toys/cube.obj", (0.6, 1.0), 0.05),
    PybulletMesh("teddy", "teddy_vhacd.urdf", (0.9, 1.5), 0.1),
    PybulletMesh("bunny", "bunny.obj", (0.04, 0.06), 0.08),
)


def pybullet_data_path(file: str) -> str:
    import pybullet_data

    return os.path.join(pybullet_data.getDataPath(), file)


@functools.lru_cache(maxsize=64)
def mesh_centre(path: str) -> tuple[float, float, float]:
    """Centre of an OBJ's vertex bounding box (its unscaled frame): where a pybullet_data OBJ
    without a URDF gets its centre of mass."""
    vs = [line.split()[1:4] for line in Path(path).read_text().splitlines()
          if line.startswith("v ")]
    v = np.asarray(vs, dtype=np.float64)
    return tuple(float(c) for c in (v.min(0) + v.max(0)) / 2)


# --------------------------------------------------------------------------- parts


def _ring(r: float, z: float, n: int = _SEG) -> np.ndarray:
    a = np.arange(n) * 2 * np.pi / n
    return np.stack([r * np.cos(a), r * np.sin(a), np.full(n, z)], 1)


def _frustum(r0: float, z0: float, r1: float, z1: float, n: int = _SEG) -> np.ndarray:
    """A truncated cone along z (radius r0 at z0, r1 at z1)."""
    return np.vstack([_ring(r0, z0, n), _ring(r1, z1, n)])


def _box(centre, size) -> np.ndarray:
    c, h = np.asarray(centre, float), np.asarray(size, float) / 2
    corners = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    return c + corners * h


def _ellipsoid(centre, radii, n_lat: int = 7, n_lon: int = 14, z_min: float = -1.0
               ) -> np.ndarray:
    """Points of an ellipsoid; ``z_min`` (in units of the z radius) flattens its bottom."""
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 2)
    lon = np.arange(n_lon) * 2 * np.pi / n_lon
    la, lo = np.meshgrid(lat[1:-1], lon, indexing="ij")
    u = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1)
    u = np.vstack([u.reshape(-1, 3), [[0, 0, -1], [0, 0, 1]]])
    u[:, 2] = np.maximum(u[:, 2], z_min)
    return np.asarray(centre, float) + u * np.asarray(radii, float)


def _capsule(c0, r0: float, c1, r1: float) -> np.ndarray:
    """The hull of two spheres (a tapered capsule)."""
    return np.vstack([_ellipsoid(c0, (r0,) * 3, 5, 12), _ellipsoid(c1, (r1,) * 3, 5, 12)])


def _tube(a, b, r: float, n: int = _SEG) -> np.ndarray:
    """A cylinder of radius ``r`` from point ``a`` to point ``b``."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = (b - a) / np.linalg.norm(b - a)
    ref = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(axis, ref)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    t = np.arange(n) * 2 * np.pi / n
    circle = r * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * v)
    return np.vstack([a + circle, b + circle])


def _lathe(profile) -> list[np.ndarray]:
    """A solid of revolution about z: one frustum per step of the (r, z) profile."""
    parts = []
    for (r0, z0), (r1, z1) in zip(profile[:-1], profile[1:], strict=True):
        if z1 - z0 > 1e-4:
            parts.append(_frustum(r0, z0, r1, z1))
    return parts


def _shell(profile, thickness: float, n_az: int = 12) -> list[np.ndarray]:
    """A thin wall of revolution about z whose outer surface follows the (r, z) ``profile``,
    cut into ``n_az`` sectors × profile steps (each sector's hull is one convex part)."""
    prof = np.asarray(profile, float)
    tangent = np.gradient(prof, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    inward = np.stack([-tangent[:, 1], tangent[:, 0]], 1)  # towards the axis / up
    inner = prof + thickness * inward
    parts = []
    for i in range(len(prof) - 1):
        rz = np.vstack([prof[i:i + 2], inner[i:i + 2]])  # 4 (r, z) corners of the step
        for j in range(n_az):
            a = (j + np.array([0.0, 0.5, 1.0])) * 2 * np.pi / n_az
            pts = [(r * np.cos(t), r * np.sin(t), z) for r, z in rz for t in a]
            parts.append(np.array(pts))
    return parts


def _arc(length: float, radius: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points along a circular arc in the xy plane (centred on the origin's chord) and
    the arc parameter s ∈ [0, 1] of each."""
    s = np.linspace(0, 1, n)
    phi = (s - 0.5) * length / radius
    pts = np.stack([radius * np.sin(phi), radius * (1 - np.cos(phi)), np.zeros(n)], 1)
    return pts, s


def _hull(points: np.ndarray):
    from scipy.spatial import ConvexHull

    return ConvexHull(points)


def _volume_centroid(points: np.ndarray) -> tuple[float, np.ndarray]:
    """Volume (m³) and centroid of a point set's convex hull."""
    hull = _hull(points)
    o = points[hull.vertices].mean(0)
    tri = points[hull.simplices]  # (F, 3, 3)
    vol = np.abs(np.einsum("ij,ij->i", tri[:, 0] - o,
                           np.cross(tri[:, 1] - o, tri[:, 2] - o))) / 6
    cen = (tri.sum(1) + o) / 4
    return float(vol.sum()), (vol[:, None] * cen).sum(0) / vol.sum()


# --------------------------------------------------------------------------- shapes


@dataclass(frozen=True)
class Shape:
    """A procedural object: convex parts (point sets, m, centred on the CoM), its mass (kg),
    colour and which variant of its kind it is."""

    name: str
    kind: str
    variant: str
    parts: tuple[np.ndarray, ...]
    mass: float
    rgba: tuple[float, float, float, float]
    #: the plausible real mass (kg) where the simulated ``mass`` differs from it
    #: (:data:`THIN_SIM_MIN_MASS`), else the same
    nominal_mass: float = 0.0

    @property
    def extents(self) -> np.ndarray:
        """Full AABB sides (x, y, z) in the object's own frame, m."""
        pts = np.vstack(self.parts)
        return pts.max(0) - pts.min(0)

    def obj_text(self) -> str:
        """Wavefront OBJ: one ``o`` group (a convex hull, outward faces, flat normals) per
        part."""
        lines = [f"# egagrasp procedural object {self.name} ({self.kind}: {self.variant})"]
        nv = nn = 0
        for k, pts in enumerate(self.parts):
            hull = _hull(pts)
            idx = {int(v): i for i, v in enumerate(hull.vertices)}
            centre = pts[hull.vertices].mean(0)
            lines.append(f"o part{k}")
            lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in pts[hull.vertices]]
            faces = []
            for tri in hull.simplices:
                a, b, c = pts[tri]
                n = np.cross(b - a, c - a)
                if np.dot(n, (a + b + c) / 3 - centre) < 0:
                    tri, n = tri[[0, 2, 1]], -n
                n /= np.linalg.norm(n)
                lines.append(f"vn {n[0]:.6f} {n[1]:.6f} {n[2]:.6f}")
                nn += 1
                faces.append("f " + " ".join(f"{nv + idx[int(t)] + 1}//{nn}" for t in tri))
            lines += faces
            nv += len(hull.vertices)
        return "\n".join(lines) + "\n"


def _colour(rng: np.random.Generator, base) -> tuple[float, float, float, float]:
    """A colour near ``base`` (one of a list of RGB triples)."""
    base = np.asarray(base, float)
    c = base[rng.integers(len(base))] if base.ndim == 2 else base
    c = np.clip(c + rng.uniform(-0.06, 0.06, 3), 0, 1)
    return (*(float(v) for v in c), 1.0)


_BRIGHT = [[0.85, 0.2, 0.15], [0.15, 0.5, 0.85], [0.95, 0.75, 0.1], [0.2, 0.65, 0.3],
           [0.6, 0.3, 0.75], [0.95, 0.5, 0.15], [0.9, 0.9, 0.88], [0.1, 0.65, 0.7]]


def _bottle(rng):
    R = rng.uniform(0.025, 0.045)
    body = rng.uniform(0.08, 0.145)
    shoulder = rng.uniform(0.02, 0.05)
    rn = rng.uniform(0.010, min(0.016, 0.5 * R))
    neck = rng.uniform(0.015, 0.035)
    cap_h = rng.uniform(0.012, 0.018)
    s = np.linspace(0, 1, 4)[1:]
    prof = [(R - 0.004, 0.0), (R, 0.006), (R, body)]
    prof += [(rn + (R - rn) * np.cos(np.pi / 2 * t), body + shoulder * t) for t in s]
    top = body + shoulder + neck
    prof += [(rn, top)]
    parts = _lathe(prof) + [_frustum(rn + 0.002, top, rn + 0.002, top + cap_h)]
    rgba = _colour(rng, [[0.3, 0.6, 0.35], [0.55, 0.75, 0.9], [0.45, 0.3, 0.2],
                         [0.9, 0.9, 0.9], [0.85, 0.25, 0.2]])
    return "bottle", parts, [350.0] * len(parts), (0.05, 0.35), rgba


def _can(rng):
    R = rng.uniform(0.026, 0.05)
    H = rng.uniform(0.05, 0.16)
    b = 0.004
    parts = _lathe([(R - b, 0.0), (R, 0.006), (R, H - 0.006), (R - b, H)])
    rgba = _colour(rng, _BRIGHT + [[0.75, 0.75, 0.78]])
    return ("drink can" if R < 0.035 and H > 0.1 else "food can"), parts, \
        [500.0] * len(parts), (0.05, 0.4), rgba


def _mug(rng):
    R = rng.uniform(0.035, 0.045)
    H = rng.uniform(0.075, 0.11)
    t = rng.uniform(0.004, 0.006)
    base = 0.008
    parts = [_frustum(R - t / 2, 0.0, R - t / 2, base)]
    parts += _shell([(R, 0.0), (R, H)], t, n_az=12)
    tube = rng.uniform(0.005, 0.007)
    a = rng.uniform(0.018, min(0.03, H / 2 - tube - 0.008))  # the handle fits the side
    zc = H / 2 + rng.uniform(-0.005, 0.01)
    phi = np.linspace(-np.pi / 2, np.pi / 2, 7)
    centres = np.stack([R - 0.003 + a * np.cos(phi), np.zeros_like(phi), zc + a * np.sin(phi)],
                       1)
    parts += [_capsule(c0, tube, c1, tube) for c0, c1 in zip(centres[:-1], centres[1:],
                                                              strict=True)]
    return "mug", parts, [2000.0] * len(parts), (0.12, 0.35), _colour(rng, _BRIGHT)


def _bowl(rng):
    # rim 9–12 cm across: candidates close on the whole silhouette (≤ 0.12 m), never the rim
    Rr = rng.uniform(0.045, 0.06)
    H = rng.uniform(0.035, 0.06)
    Rb = rng.uniform(0.4, 0.55) * Rr
    t = rng.uniform(0.004, 0.006)
    s = np.linspace(0, 1, 4)
    prof = np.stack([Rb + (Rr - Rb) * np.sin(np.pi / 2 * s), H * (1 - np.cos(np.pi / 2 * s))],
                    1)
    parts = [_frustum(Rb, 0.0, Rb, t)] + _shell(prof, t, n_az=12)
    return "bowl", parts, [2000.0] * len(parts), (0.1, 0.35), _colour(rng, _BRIGHT)


def _fruit(rng):
    u = rng.uniform()
    if u < 0.55:  # curved: banana, cucumber, chili
        if u < 0.3:
            variant, L, r, Ra = "banana", rng.uniform(0.15, 0.21), rng.uniform(0.016, 0.021), \
                rng.uniform(0.10, 0.16)
            rgba = _colour(rng, [0.95, 0.82, 0.2])
        elif u < 0.43:
            variant, L, r, Ra = "cucumber", rng.uniform(0.12, 0.22), rng.uniform(0.016, 0.025), \
                rng.uniform(0.3, 0.6)
            rgba = _colour(rng, [0.2, 0.45, 0.15])
        else:
            variant, L, r, Ra = "chili", rng.uniform(0.08, 0.14), rng.uniform(0.008, 0.014), \
                rng.uniform(0.06, 0.1)
            rgba = _colour(rng, [0.8, 0.1, 0.08])
        c, s = _arc(L, Ra, 9)
        radius = r * (0.35 + 0.65 * np.sin(np.pi * s) ** 0.6)
        parts = [_capsule(c[i], radius[i], c[i + 1], radius[i + 1]) for i in range(len(c) - 1)]
        stem_dir = c[0] - c[1]
        stem_dir /= np.linalg.norm(stem_dir)
        parts.append(_tube(c[0], c[0] + 0.012 * stem_dir, max(0.3 * r, 0.003), 8))
        dens = [900.0] * len(parts)
    elif u < 0.8:
        r = rng.uniform(0.03, 0.045)
        variant = "orange" if rng.uniform() < 0.4 else "apple"
        rgba = _colour(rng, [0.95, 0.55, 0.1] if variant == "orange"
                       else [[0.75, 0.12, 0.1], [0.55, 0.75, 0.2]])
        parts = [_ellipsoid((0, 0, 0), (r, r, 0.88 * r), z_min=-0.8),
                 _tube((0, 0, 0.8 * r), (0, 0, 0.88 * r + 0.012), 0.0025, 8)]
        dens = [850.0, 900.0]
    else:
        r = rng.uniform(0.03, 0.038)
        variant, rgba = "pear", _colour(rng, [0.7, 0.75, 0.25])
        body = np.vstack([_ellipsoid((0, 0, 0), (r,) * 3, z_min=-0.8),
                          _ellipsoid((0, 0, 1.15 * r), (0.55 * r,) * 3)])
        parts = [body, _tube((0, 0, 1.6 * r), (0, 0, 1.7 * r + 0.012), 0.0025, 8)]
        dens = [900.0, 900.0]
    return variant, parts, dens, (0.02, 0.25), rgba


def _tool(rng):
    u = rng.uniform()
    wood = _colour(rng, [[0.6, 0.42, 0.25], [0.15, 0.15, 0.15], [0.8, 0.2, 0.15],
                         [0.2, 0.35, 0.75]])
    if u < 0.35:
        r, L = rng.uniform(0.011, 0.016), rng.uniform(0.14, 0.19)
        head = (rng.uniform(0.022, 0.03), rng.uniform(0.07, 0.10), rng.uniform(0.022, 0.03))
        parts = [_tube((0, 0, 0), (L, 0, 0), r), _box((L + head[0] / 2 - 0.004, 0, 0), head)]
        return "hammer", parts, [700.0, 4000.0], (0.15, 0.4), wood
    if u < 0.7:
        r, Lh = rng.uniform(0.012, 0.017), rng.uniform(0.08, 0.11)
        rs, Ls = rng.uniform(0.003, 0.004), rng.uniform(0.06, 0.10)
        parts = _lathe([(0.7 * r, 0.0), (r, 0.01), (r, Lh - 0.015), (0.6 * r, Lh)])
        parts = [p[:, [2, 1, 0]] for p in parts]  # along x
        parts += [_tube((Lh - 0.005, 0, 0), (Lh + Ls, 0, 0), rs, 12),
                  _box((Lh + Ls + 0.004, 0, 0), (0.008, 2 * rs + 0.001, 0.0015))]
        return "screwdriver", parts, [700.0] * (len(parts) - 2) + [7800.0] * 2, (0.05, 0.3), \
            wood
    r, L = rng.uniform(0.009, 0.013), rng.uniform(0.10, 0.13)
    blade = (rng.uniform(0.07, 0.10), rng.uniform(0.06, 0.09), rng.uniform(0.003, 0.004))
    parts = [_tube((0, 0, 0), (L, 0, 0), r),
             _box((L + 0.01, 0, -r + blade[2] / 2), (0.03, 0.02, blade[2])),
             _box((L + 0.02 + blade[0] / 2, 0, -r + blade[2] / 2), blade)]
    return "spatula", parts, [700.0, 1200.0, 1200.0], (0.05, 0.25), wood


def _toy(rng):
    u = rng.uniform()
    rgba = _colour(rng, _BRIGHT)
    if u < 0.5:
        t, w = rng.uniform(0.02, 0.035), rng.uniform(0.025, 0.04)
        a, b = rng.uniform(0.05, 0.10), rng.uniform(0.05, 0.10)
        if u < 0.25:  # L: two arms meeting at a corner
            parts = [_box((a / 2, w / 2, 0), (a, w, t)), _box((w / 2, b / 2, 0), (w, b, t))]
            variant = "L block"
        else:  # T: a bar and a stem from its middle
            parts = [_box((0, 0, 0), (a, w, t)), _box((0, -(b + w) / 2 + 0.002, 0), (w, b, t))]
            variant = "T block"
        return variant, parts, [500.0] * 2, (0.02, 0.2), rgba
    if u < 0.75:
        s = rng.uniform(0.8, 1.3)
        parts = [_ellipsoid((0, 0, 0), (0.045 * s, 0.033 * s, 0.028 * s), z_min=-0.7),
                 _ellipsoid((0.03 * s, 0, 0.035 * s), (0.02 * s,) * 3),
                 _ellipsoid((0.052 * s, 0, 0.032 * s), (0.012 * s, 0.009 * s, 0.004 * s)),
                 _ellipsoid((-0.04 * s, 0, 0.012 * s), (0.012 * s, 0.01 * s, 0.01 * s))]
        return "duck", parts, [300.0] * 4, (0.02, 0.15), _colour(rng, [0.97, 0.85, 0.15])
    L, W, Hb = rng.uniform(0.08, 0.12), rng.uniform(0.04, 0.06), rng.uniform(0.02, 0.03)
    rw = rng.uniform(0.012, 0.017)
    parts = [_box((0, 0, rw + Hb / 2 - 0.004), (L, W, Hb)),
             _box((-0.1 * L, 0, rw + Hb - 0.004 + 0.01), (0.5 * L, 0.9 * W, 0.02))]
    for x in (-0.32 * L, 0.32 * L):
        for y in (-W / 2, W / 2):
            parts.append(_tube((x, y - np.sign(y) * 0.004, rw), (x, y + np.sign(y) * 0.008, rw),
                               rw, 16))
    return "car", parts, [400.0] * len(parts), (0.03, 0.2), rgba


def _flat(rng):
    u = rng.uniform()
    if u < 0.45:
        size = (rng.uniform(0.12, 0.22), rng.uniform(0.07, 0.10), rng.uniform(0.012, 0.025))
        return "book", [_box((0, 0, 0), size)], [600.0], (0.05, 0.35), _colour(rng, _BRIGHT)
    if u < 0.75:
        size = (rng.uniform(0.12, 0.2), rng.uniform(0.04, 0.06), rng.uniform(0.01, 0.022))
        return "phone", [_box((0, 0, 0), size)], [900.0], (0.05, 0.3), \
            _colour(rng, [[0.12, 0.12, 0.12], [0.3, 0.3, 0.32], [0.85, 0.85, 0.85]])
    r, t = rng.uniform(0.03, 0.05), rng.uniform(0.01, 0.02)
    parts = _lathe([(r - 0.002, 0.0), (r, 0.002), (r, t - 0.002), (r - 0.002, t)])
    return "coaster", parts, [700.0] * len(parts), (0.02, 0.15), _colour(rng, _BRIGHT)


# --------------------------------------------------------------------------- thin objects
#
# Built lying in their natural resting pose: z up, the lowest point at z = 0, the long side
# along x.  Height (z extent) 4–15 mm: a depth camera at 0.5–1 m barely separates them from
# the table (its noise is 1–5 mm), so colour is the cue.


def _disc(cx: float, cy: float, a: float, b: float, z0: float, z1: float, n: int = _SEG
          ) -> np.ndarray:
    """An elliptic plate (half axes ``a`` along x, ``b`` along y) from z0 to z1."""
    t = np.arange(n) * 2 * np.pi / n
    ring = np.stack([cx + a * np.cos(t), cy + b * np.sin(t)], 1)
    return np.vstack([np.c_[ring, np.full(n, z0)], np.c_[ring, np.full(n, z1)]])


def _slab(x0: float, x1: float, w0: float, w1: float, z0: float, z1: float,
          round_end: bool = False) -> np.ndarray:
    """A plate along x from x0 (width w0) to x1 (width w1), z0–z1; ``round_end``: a
    disc of diameter w1 rounds the x1 end."""
    pts = [np.array([[x, sy * w / 2, z] for x, w in ((x0, w0), (x1, w1))
                     for sy in (-1, 1) for z in (z0, z1)])]
    if round_end:
        pts.append(_disc(x1, 0.0, w1 / 2, w1 / 2, z0, z1, 12))
    return np.vstack(pts)


def _along_x(parts: list[np.ndarray]) -> list[np.ndarray]:
    """Lathe parts (axis z) turned to lie along x."""
    return [p[:, [2, 1, 0]] for p in parts]


def _chain(points: np.ndarray, r: float) -> list[np.ndarray]:
    """Capsules of radius ``r`` between consecutive points (a bendy tube: a cable)."""
    return [_capsule(a, r, b, r) for a, b in zip(points[:-1], points[1:], strict=True)]


def _pen(rng, marker: bool):
    if marker:
        r, L = rng.uniform(0.0055, 0.0068), rng.uniform(0.12, 0.15)
    else:
        r, L = rng.uniform(0.004, 0.0055), rng.uniform(0.12, 0.16)
    tip = rng.uniform(0.012, 0.02) if not marker else rng.uniform(0.008, 0.012)
    # lathe along z, then turned: the body, the cone of the tip, a cap on the other end
    prof = [(0.8 * r, 0.0), (r, 0.002), (r, L - tip), (0.25 * r if not marker else 0.5 * r, L)]
    parts = _along_x([_frustum(r0, z0, r1, z1, 12) for (r0, z0), (r1, z1)
                      in zip(prof[:-1], prof[1:], strict=True)])
    cap = rng.uniform(0.035, 0.05)
    if marker:  # the cap: a slightly larger tube over the tip end
        parts.append(_tube((L - cap, 0, 0), (L - 0.002, 0, 0), r + 0.0005, 12))
    elif rng.uniform() < 0.6:  # a pocket clip on top, near the back
        parts.append(_box((0.004 + cap / 2, 0, r + 0.0004), (cap, 0.003, 0.0016)))
    for p in parts:
        p[:, 2] += r + 0.0005 if marker else r
    rgba = _colour(rng, _BRIGHT + [[0.1, 0.1, 0.12], [0.15, 0.25, 0.7], [0.9, 0.9, 0.92]])
    return ("marker" if marker else "pen"), parts, [1000.0] * len(parts), \
        ((0.01, 0.03) if marker else (0.006, 0.025)), rgba


def _key(rng, ring: bool):
    tb = rng.uniform(0.0025, 0.0035)  # the metal blade: below the fingertips' 3 mm clearance
    th = rng.uniform(0.005, 0.008)  # the plastic-capped head (bow): what a gripper can hold
    Lb, wb = rng.uniform(0.028, 0.042), rng.uniform(0.007, 0.010)
    a, b = rng.uniform(0.011, 0.015), rng.uniform(0.010, 0.014)
    parts = [_disc(0.0, 0.0, a, b, 0.0, th),
             _slab(a - 0.003, a + Lb, wb, 0.7 * wb, 0.0, tb, round_end=True)]
    dens = [1300.0, 8500.0]
    variant = "key"
    if ring:  # a key ring lying flat beside the head
        variant = "key on a ring"
        rw, R = rng.uniform(0.0012, 0.0016), rng.uniform(0.010, 0.014)
        t = np.linspace(0, 2 * np.pi, 11)
        ring = np.stack([-a - R + 0.002 + R * np.cos(t), R * np.sin(t), np.full(11, rw)], 1)
        parts += _chain(ring, rw)
        dens += [7800.0] * 10
    colour = _colour(rng, [[0.1, 0.1, 0.1], [0.7, 0.1, 0.1], [0.1, 0.3, 0.7],
                           [0.85, 0.75, 0.3]])
    return variant, parts, dens, (0.005, 0.03), colour


def _cutlery(rng, variant: str):
    Lt = rng.uniform(0.15, 0.20)
    Lh = rng.uniform(0.55, 0.65) * Lt
    steel = rng.uniform() < 0.5
    th = rng.uniform(0.004, 0.006) if steel else rng.uniform(0.007, 0.010)
    wh = rng.uniform(0.012, 0.020)
    # the handle from x = 0 (its rounded end) to x = Lh, then the head to Lt
    parts = [_slab(Lh, wh / 2, 0.6 * wh, wh, 0.0, th, round_end=True)]
    dens = [3500.0 if steel else 1100.0]
    tm = rng.uniform(0.002, 0.003)  # the metal of the head
    if variant == "knife":
        wb = rng.uniform(0.015, 0.022)
        parts.append(_slab(Lh - 0.004, Lt - wb / 2, 0.7 * wb, wb, 0.0, tm, round_end=True))
    else:
        neck = rng.uniform(0.025, 0.035)
        parts.append(_slab(Lh - 0.004, Lh + neck, 0.6 * wh, 0.45 * wh, 0.0, tm))
        if variant == "spoon":
            a = (Lt - Lh - neck) / 2
            b, c = rng.uniform(0.6, 0.75) * a, rng.uniform(0.006, 0.009)
            bowl = _ellipsoid((Lh + neck + a - 0.002, 0, c), (a, b, c))
            bowl[:, 2] = np.minimum(bowl[:, 2], c)  # the solid underside of the bowl
            parts.append(bowl)
        else:
            wf = rng.uniform(0.022, 0.026)
            root = rng.uniform(0.012, 0.016)
            x0 = Lh + neck - 0.002
            parts.append(_slab(x0, x0 + root, 0.5 * wf, wf, 0.0, tm))
            tine = Lt - x0 - root
            for k in range(4):
                y = (k - 1.5) * wf / 4
                parts.append(_box((x0 + root + tine / 2 - 0.001, y, tm / 2),
                                  (tine, 0.0025, tm)))
    dens += [7800.0] * (len(parts) - 1)
    rgba = _colour(rng, [[0.75, 0.75, 0.78]] if steel else
                   [[0.1, 0.1, 0.1], [0.55, 0.38, 0.22], [0.9, 0.9, 0.88], [0.2, 0.4, 0.7]])
    return variant, parts, dens, (0.012, 0.09), rgba


def _cable(rng, coil: bool):
    r = rng.uniform(0.0025, 0.004)  # Ø 5–8 mm
    if coil:  # a flat spiral of 1.3–2 turns
        variant = "cable coil"
        R, turns = rng.uniform(0.03, 0.055), rng.uniform(1.3, 2.0)
        th = np.linspace(0, 2 * np.pi * turns, int(14 * turns) + 1)
        rad = R - 2.2 * r * th / (2 * np.pi)
        pts = np.stack([rad * np.cos(th), rad * np.sin(th), np.full(len(th), r)], 1)
        tangent = np.array([0.0, -1.0, 0.0])  # away from the spiral at θ = 0
    else:  # a segment along a wave
        variant = "cable"
        L = rng.uniform(0.15, 0.22)
        amp, lam = rng.uniform(0.01, 0.035), rng.uniform(0.12, 0.25)
        x = np.linspace(0, L, 13)
        pts = np.stack([x, amp * np.sin(2 * np.pi * x / lam), np.full(13, r)], 1)
        tangent = pts[0] - pts[1]
        tangent /= np.linalg.norm(tangent)
    parts = _chain(pts, r)
    dens = [1800.0] * len(parts)
    if rng.uniform() < 0.7:  # a plug at the outer end (USB, barrel, charger)
        pl, pw = rng.uniform(0.015, 0.025), rng.uniform(0.009, 0.015)
        ph = rng.uniform(max(2 * r, 0.006), 0.011)
        c = pts[0] + tangent * (pl / 2 - 0.002)
        plug = _box((0, 0, 0), (pl, pw, ph))
        ang = np.arctan2(tangent[1], tangent[0])
        rot = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
        parts.append(plug @ rot.T + np.array([c[0], c[1], ph / 2]))
        dens.append(1300.0)
    rgba = _colour(rng, [[0.08, 0.08, 0.08], [0.92, 0.92, 0.9], [0.3, 0.3, 0.32],
                         [0.15, 0.3, 0.75], [0.8, 0.2, 0.15]])
    return variant, parts, dens, (0.01, 0.08), rgba


def _wallet(rng, case: bool):
    if not case:
        variant, t = "wallet", rng.uniform(0.008, 0.015)
        L, W, dens, mass = rng.uniform(0.09, 0.12), rng.uniform(0.07, 0.10), 600.0, (0.03, 0.15)
    else:  # a card case: ≥ 4 mm (a bare card, < 1 mm, could never be picked from the table)
        variant, t = "card case", rng.uniform(0.004, 0.006)
        L, W, dens, mass = rng.uniform(0.09, 0.10), rng.uniform(0.055, 0.065), 900.0, \
            (0.015, 0.06)
    e = min(0.003, t / 3)  # rounded (bevelled) edges: the hull of two boxes
    part = np.vstack([_box((0, 0, t / 2), (L, W, t - 2 * e)),
                      _box((0, 0, t / 2), (L - 2 * e, W - 2 * e, t))])
    rgba = _colour(rng, [[0.35, 0.2, 0.1], [0.08, 0.08, 0.08], [0.6, 0.1, 0.12],
                         [0.2, 0.25, 0.45], [0.8, 0.65, 0.45]])
    return variant, [part], [dens], mass, rgba


def _sunglasses(rng):
    """Folded, lying on the front: two lens plates + bridge, hinge blocks at the outer
    ends, the two temples folded over the lenses (one ramps over the other's hinge)."""
    a, b = rng.uniform(0.024, 0.029), rng.uniform(0.018, 0.023)
    tf = rng.uniform(0.004, 0.006)  # the frame front (rims and lenses)
    br = rng.uniform(0.014, 0.02)
    rt = rng.uniform(0.0015, 0.002)  # temple radius
    hh = rng.uniform(0.010, 0.014)  # hinge blocks: the highest points
    xl = br / 2 + a
    parts = [_disc(-xl, 0, a, b, 0, tf), _disc(xl, 0, a, b, 0, tf),
             _box((0, 0.55 * b, tf / 2), (br + 0.006, 0.005, tf))]
    xh = xl + a + 0.002
    parts += [_box((-xh, 0.45 * b, hh / 2), (0.007, 0.009, hh)),
              _box((xh, 0.45 * b, hh / 2), (0.007, 0.009, hh))]
    span = 2 * xh - 0.008
    y1, y2 = rng.uniform(0.1, 0.25) * b, -rng.uniform(0.1, 0.3) * b
    # temple 1 from the left hinge along the front, lying on the lenses
    parts.append(_tube((-xh + 0.003, y1, tf + rt), (-xh + 0.003 + span, y1, tf + rt), rt, 10))
    # temple 2 from the right hinge, starting higher (over temple 1's hinge end) and coming
    # down on the lenses
    parts.append(_tube((xh - 0.003, y2, hh - rt), (xh - 0.03, y2, tf + rt), rt, 10))
    parts.append(_tube((xh - 0.03, y2, tf + rt), (xh - 0.003 - span, y2, tf + rt), rt, 10))
    dens = [1300.0] * len(parts)
    rgba = _colour(rng, [[0.05, 0.05, 0.06], [0.3, 0.18, 0.1], [0.12, 0.15, 0.3],
                         [0.6, 0.1, 0.15], [0.85, 0.85, 0.85]])
    return "sunglasses", parts, dens, (0.02, 0.05), rgba


#: the variant of ``thin_NNN`` is ``THIN_SLOTS[(11·(NNN // 10) + NNN % 10) % 20]``: the 20
#: test objects (NNN ends in 0) take every slot once, each slot has 9 train objects
THIN_SLOTS = ("sunglasses", "pen", "fork", "key", "cable coil", "wallet", "spoon",
              "sunglasses", "marker", "knife", "key on a ring", "cable", "card case", "fork",
              "sunglasses", "pen", "spoon", "knife", "cable coil", "wallet")


def thin_variant(number: int) -> str:
    """What ``thin_<number>`` is (:data:`THIN_SLOTS`)."""
    return THIN_SLOTS[(11 * (number // 10) + number % 10) % len(THIN_SLOTS)]


def _thin(rng, number: int):
    v = thin_variant(number)
    if v in ("pen", "marker"):
        return _pen(rng, v == "marker")
    if v.startswith("key"):
        return _key(rng, v != "key")
    if v in ("fork", "spoon", "knife"):
        return _cutlery(rng, v)
    if v.startswith("cable"):
        return _cable(rng, v == "cable coil")
    if v in ("wallet", "card case"):
        return _wallet(rng, v == "card case")
    return _sunglasses(rng)

_BUILDERS = {"bottle": _bottle, "can": _can, "mug": _mug, "bowl": _bowl, "fruit": _fruit,
             "tool": _tool, "toy": _toy, "flat": _flat, "thin": _thin}


@functools.lru_cache(maxsize=4096)
def build_shape(name: str, seed: int) -> Shape:
    """The procedural object ``name`` (kind = the part before ``_``), its sizes drawn from a
    generator seeded by ``seed`` (the catalogue seeds it from the name)."""
    kind, number = name.rsplit("_", 1)
    rng = np.random.default_rng(seed)
    if kind in THIN_KINDS:  # the variant follows from the number (a balanced split)
        variant, parts, dens, (lo, hi), rgba = _BUILDERS[kind](rng, int(number))
    else:
        variant, parts, dens, (lo, hi), rgba = _BUILDERS[kind](rng)
    vc = [_volume_centroid(p) for p in parts]
    m = np.array([d * v for d, (v, _) in zip(dens, vc, strict=True)])
    com = (m[:, None] * np.array([c for _, c in vc])).sum(0) / m.sum()
    nominal = float(np.clip(m.sum(), lo, hi))
    mass = max(nominal, THIN_SIM_MIN_MASS) if kind in THIN_KINDS else nominal
    parts = tuple(np.round(p - com, 6) for p in parts)
    return Shape(name, kind, variant, parts, mass, rgba, nominal_mass=nominal)


def cache_dir() -> Path:
    """Where procedural meshes are written: ``$EGAGRASP_CACHE/meshes`` or
    ``~/.cache/egagrasp/meshes``."""
    base = Path(os.environ.get("EGAGRASP_CACHE", Path.home() / ".cache" / "egagrasp"))
    return base / "meshes"


@functools.lru_cache(maxsize=4096)
def _text_and_digest(name: str, seed: int) -> tuple[str, str]:
    text = build_shape(name, seed).obj_text()
    return text, hashlib.sha256(text.encode()).hexdigest()[:12]


def mesh_file(name: str, seed: int) -> str:
    """The OBJ file of procedural object ``name`` (written once, atomically; the name and a
    hash of the text name the file, so a changed builder never reuses an old file)."""
    from egagrasp.fileio import atomic_write_bytes

    text, digest = _text_and_digest(name, seed)
    path = cache_dir() / f"{name}-{digest}.obj"
    if not path.is_file():
        atomic_write_bytes(path, text.encode())
    return str(path)
