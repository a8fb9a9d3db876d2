"""Domain randomisation: cameras, views, lighting, colours, textures, scenery, depth artefacts.

A simulation-trained grasp detector only works on real cameras if the simulated images span
what real setups look like.  :func:`draw_domain` draws everything that is *not* the objects
and their physics from a scene's seed (so a scene is reproducible):

* the camera: a model (:data:`CAMERAS`: Kinect v1 640×480, RealSense D435/D415 at 1280×720 and
  640×480 — rendered at most 640 px wide with the intrinsics scaled, as the cameras' own
  low-resolution modes), a distance 0.3–1.0 m, a tilt 0–60° from the vertical and any azimuth,
  aimed at the objects with a few cm of jitter;
* the light: direction, ambient/diffuse/specular coefficients, shadows on or off;
* the table: plain white paper, wood, cloth, green or dark mats, grey — a base colour and a
  procedural texture (noise, stripes, grain, checks) applied in the image through the
  segmentation mask, times the rendered shading;
* the objects: a random colour each (any hue, sometimes dark or white), some with a
  pattern;
* scenery (static boxes, :func:`_scenery`, kept clear of the objects: :func:`keep_out`): a
  floor 0.4–0.8 m below the table (as Cornell's frames show) or only 1–3 cm below it (the
  table is a board on a carpet); raised edges next to the objects — a board 1–3 cm thick
  beside them, tray rims 1–3 cm high around them, mats 2–5 mm thick — or bin walls around
  the workspace; a robot-base-like block or clamps at the edge of the view;
* depth artefacts on top of the stereo model (:func:`sensor_artefacts`): noise growing with
  z², Kinect-style disparity quantisation, missing returns on dark and on saturated surfaces,
  a depth–colour misalignment of 0–3 px, a radial bend of the depth (a few mm at the corners),
  more holes at edges.  Their statistics are measured in ``tests/sim/test_domain.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from egagrasp.camera import CameraIntrinsics

#: camera models: (full width, height, fx at that size, render width)
CAMERAS = {
    "kinect": (640, 480, 585.0, 640),
    "d435-720p": (1280, 720, 910.0, 640),
    "d435-480p": (640, 480, 610.0, 640),
    "d415-720p": (1280, 720, 940.0, 640),
    "sim-224": (224, 224, 448.0, 224),
}
TABLE_KINDS = ("white", "wood", "cloth", "green", "dark", "grey")
#: what a randomised scene looks like: bumped whenever :func:`draw_domain` (or what it
#: draws) changes the scenes of a seed, so ``sim generate`` refuses to resume a folder of
#: the earlier version (recorded in ``generate.json`` from version 2 on, and in every
#: scene's domain): 1 = the first model; 2 = raised-edge scenery (low floor, boards, tray
#: rims, mats), scenery kept clear of the objects, the glass/metal camera model of
#: :mod:`.materials` v2
DOMAIN_VERSION = 2
#: the scenery boxes' roles
SCENERY_KINDS = ("floor", "low floor", "board", "tray rim", "bin wall", "mat", "block")
#: the table top (x0, y0, x1, y1; :meth:`World.reset`: a 1.2 m square centred at x = 0.15)
#: and the gripper's bin with a margin (:class:`~.world.Bin`: centred at x = 0.45, 0.32 m
#: across its walls), which raised-edge scenery stays inside and out of
TABLE_XY = (-0.45, -0.6, 0.75, 0.6)
BIN_XY = (0.28, -0.18, 0.62, 0.18)
#: how far from its CoM any catalogue object reaches (m; the everyday kinds are ≤ 25 cm
#: long): the keep-out of scenery drawn without the objects' footprints
REACH = 0.26
#: CoMs beyond this (m, either axis) are removed from a scene (scenes.WORKSPACE + 2 cm)
_COM_LIMIT = 0.18
PATTERNS = ("plain", "noise", "stripes", "grain", "checks")


@dataclass
class Domain:
    """Everything a scene's appearance and camera were drawn with (JSON-serialisable)."""

    camera: str = "sim-224"
    intrinsics: dict = field(default_factory=dict)
    distance: float = 0.8
    tilt_deg: float = 0.0
    azimuth_deg: float = 0.0
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    light: dict = field(default_factory=dict)
    table_kind: str = "grey"
    table_rgb: tuple[float, float, float] = (0.8, 0.8, 0.78)
    table_pattern: str = "plain"
    object_rgb: list = field(default_factory=list)
    object_pattern: list = field(default_factory=list)
    scenery: list = field(default_factory=list)  # (half extents, position, rgba) static boxes
    #: what each scenery box is (:data:`SCENERY_KINDS`)
    scenery_kind: list = field(default_factory=list)
    sensor: dict = field(default_factory=dict)
    texture_seed: int = 0
    #: :data:`DOMAIN_VERSION` of the code that drew it
    version: int = DOMAIN_VERSION

    def camera_intrinsics(self) -> CameraIntrinsics:
        return CameraIntrinsics.from_dict(self.intrinsics)

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


def _hsv_to_rgb(h: float, s: float, v: float) -> tuple[float, float, float]:
    hsv = np.array([[[h * 179.0, s * 255.0, v * 255.0]]], np.float32).astype(np.uint8)
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0] / 255.0
    return tuple(float(c) for c in rgb)


def _table_colour(kind: str, rng: np.random.Generator) -> tuple[float, float, float]:
    if kind == "white":
        v = rng.uniform(0.85, 1.0)
        return _hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0, 0.08), v)
    if kind == "wood":
        return _hsv_to_rgb(rng.uniform(0.05, 0.1), rng.uniform(0.35, 0.7), rng.uniform(0.45, 0.8))
    if kind == "cloth":
        return _hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.2, 0.7), rng.uniform(0.35, 0.85))
    if kind == "green":
        return _hsv_to_rgb(rng.uniform(0.3, 0.5), rng.uniform(0.4, 0.9), rng.uniform(0.3, 0.7))
    if kind == "dark":
        return _hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0, 0.4), rng.uniform(0.08, 0.3))
    return _hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0, 0.1), rng.uniform(0.45, 0.8))


def _object_colour(rng: np.random.Generator) -> tuple[float, float, float]:
    r = rng.random()
    if r < 0.12:  # dark objects (missing depth returns on some sensors)
        return _hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0, 0.5), rng.uniform(0.05, 0.2))
    if r < 0.22:  # white / light grey
        return _hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0, 0.1), rng.uniform(0.8, 1.0))
    return _hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.3, 1.0), rng.uniform(0.3, 1.0))


def draw_domain(rng: np.random.Generator, centre=(0.0, 0.0, 0.0), n_objects: int = 1,
                cameras: tuple[str, ...] = ("kinect", "d435-720p", "d435-480p", "d415-720p"),
                tilt_max_deg: float = 60.0, distance=(0.3, 1.0), footprints=None) -> Domain:
    """Draw one scene's domain (module doc) from ``rng``; ``centre`` = where the objects are.

    ``footprints``: the objects' (x0, y0, x1, y1) world bounding boxes (m,
    :func:`object_footprints`), which the scenery keeps clear of; without them it keeps clear
    of everywhere an object of the scene's layout can be (:func:`keep_out`).  The footprints
    only move the scenery: every other draw is the same with or without them.
    """
    cam = cameras[int(rng.integers(len(cameras)))]
    w, h, fx, rw = CAMERAS[cam]
    s = rw / w
    k = CameraIntrinsics(int(round(w * s)), int(round(h * s)), fx * s, fx * s,
                         (w * s - 1) / 2 + rng.normal(0, 2), (h * s - 1) / 2 + rng.normal(0, 2))
    # tilt: as often near-vertical as oblique (uniform in [0, max])
    tilt = float(rng.uniform(0.0, tilt_max_deg))
    dist = float(rng.uniform(*distance))
    target = np.asarray(centre, float) + np.r_[rng.normal(0, 0.03, 2), 0.0]
    light = {
        "lightDirection": [float(c) for c in (rng.normal(0, 0.6), rng.normal(0, 0.6),
                                              rng.uniform(0.6, 1.2))],
        "lightColor": [float(c) for c in np.clip(1.0 - rng.uniform(0, 0.15, 3), 0, 1)],
        "lightAmbientCoeff": float(rng.uniform(0.35, 0.8)),
        "lightDiffuseCoeff": float(rng.uniform(0.25, 0.7)),
        "lightSpecularCoeff": float(rng.uniform(0.0, 0.4)),
        "shadow": int(rng.random() < 0.7),
    }
    kind = TABLE_KINDS[int(rng.integers(len(TABLE_KINDS)))]
    pattern = PATTERNS[int(rng.integers(len(PATTERNS)))] if kind not in ("white",) \
        else ("plain" if rng.random() < 0.6 else "noise")
    # the scenery has its own generator, seeded by exactly the draws version 1 made for its
    # scenery: every other draw (the azimuth, the sensor, the colours, …) is version 1's
    scenery_rng = _scenery_rng(rng)
    sensor = {
        "z2_noise": float(rng.uniform(0.0, 0.004)),  # σ = k·z² (m), Kinect ≈ 0.0028
        "quantise": float(rng.choice([0.0, 0.0, 1 / 8.0])),  # disparity step (px)
        "dark_dropout": float(rng.uniform(0.0, 0.6)),
        "bright_dropout": float(rng.uniform(0.0, 0.3)),
        "shift_px": [int(rng.integers(-3, 4)), int(rng.integers(-2, 3))],
        "bend": float(rng.uniform(-0.012, 0.012)),  # m at the image corner
        "edge_holes": float(rng.uniform(0.0, 0.5)),
    }
    azimuth = float(rng.uniform(0, 360))
    table_rgb = _table_colour(kind, rng)
    object_rgb = [_object_colour(rng) for _ in range(n_objects)]
    object_pattern = [PATTERNS[int(rng.integers(len(PATTERNS)))] if rng.random() < 0.3
                      else "plain" for _ in range(n_objects)]
    texture_seed = int(rng.integers(2**31))
    a = np.deg2rad(azimuth)  # where a tilted camera stands, seen from the objects
    towards_camera = (np.sin(a), -np.cos(a)) if tilt > 15.0 else None
    scenery, roles = _scenery(scenery_rng, centre, n_objects, footprints, kind,
                              towards_camera)
    return Domain(
        camera=cam, intrinsics=k.to_dict(), distance=dist, tilt_deg=tilt,
        azimuth_deg=azimuth, target=tuple(float(c) for c in target),
        light=light, table_kind=kind, table_rgb=table_rgb, table_pattern=pattern,
        object_rgb=object_rgb, object_pattern=object_pattern,
        scenery=[(list(a), list(b), list(c)) for a, b, c in scenery], scenery_kind=roles,
        sensor=sensor, texture_seed=texture_seed)

# ------------------------------------------------------------------------- scenery


def object_footprints(world, bodies) -> list[tuple[float, float, float, float]]:
    """(x0, y0, x1, y1) of each body's world AABB (pybullet's, a little loose), m."""
    out = []
    for b in bodies:
        lo, hi = world.aabb(b)
        out.append((float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))
    return out


def keep_out(centre, n_objects: int, footprints=None) -> tuple[float, float, float, float]:
    """The rectangle (x0, y0, x1, y1) scenery must stay out of: the union of the objects'
    footprints + 5 mm, or — without footprints — everywhere they can be: within
    :data:`REACH` of the one object's CoM (``centre``) or of any CoM a multi-object scene
    keeps (±0.18 m)."""
    if footprints:
        f = np.asarray(footprints, float).reshape(-1, 4)
        return (float(f[:, 0].min() - 0.005), float(f[:, 1].min() - 0.005),
                float(f[:, 2].max() + 0.005), float(f[:, 3].max() + 0.005))
    if n_objects <= 1:
        cx, cy = float(centre[0]), float(centre[1])
        return (cx - REACH, cy - REACH, cx + REACH, cy + REACH)
    r = _COM_LIMIT + REACH
    return (-r, -r, r, r)


def _overlaps(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _inside(a, b) -> bool:
    return b[0] <= a[0] and a[2] <= b[2] and b[1] <= a[1] and a[3] <= b[3]


def _minus(r, b) -> list[tuple]:
    """Rectangle ``r`` without rectangle ``b`` (up to four rectangles)."""
    if not _overlaps(r, b):
        return [r]
    x0, y0, x1, y1 = r
    out = []
    if b[1] > y0:
        out.append((x0, y0, x1, b[1]))
    if b[3] < y1:
        out.append((x0, b[3], x1, y1))
    my0, my1 = max(y0, b[1]), min(y1, b[3])
    if b[0] > x0:
        out.append((x0, my0, b[0], my1))
    if b[2] < x1:
        out.append((b[2], my0, x1, my1))
    return out


def _clip(r, box=TABLE_XY):
    return (max(r[0], box[0]), max(r[1], box[1]), min(r[2], box[2]), min(r[3], box[3]))


def _slab_boxes(rects, z0: float, height: float, rgba) -> list[tuple]:
    """Static boxes (half extents, centre, rgba) of rectangles ``rects`` from z0 up."""
    out = []
    for x0, y0, x1, y1 in rects:
        if x1 - x0 > 1e-3 and y1 - y0 > 1e-3:
            out.append(((float((x1 - x0) / 2), float((y1 - y0) / 2), float(height / 2)),
                        (float((x0 + x1) / 2), float((y0 + y1) / 2), float(z0 + height / 2)),
                        rgba))
    return out


def _side_region(k, side: int, gap: float):
    """The half plane beyond side ``side`` (0 = +x, 1 = +y, 2 = −x, 3 = −y) of rectangle
    ``k`` at ``gap``, cut to the table."""
    big = 10.0
    x0, y0, x1, y1 = k
    r = [(x1 + gap, -big, big, big), (-big, y1 + gap, big, big),
         (-big, -big, x0 - gap, big), (-big, -big, big, y0 - gap)][side]
    return _clip(r)


def _other_colour(rng, avoid: str) -> tuple[float, float, float, float]:
    kinds = [k for k in ("white", "white", "wood", "grey", "dark", "cloth") if k != avoid]
    return (*_table_colour(kinds[int(rng.integers(len(kinds)))], rng), 1.0)


def _scenery_rng(rng: np.random.Generator) -> np.random.Generator:
    """A generator for the scenery, seeded by the draws :data:`DOMAIN_VERSION` 1 made for its
    scenery (a floor, bin walls, a block) — consumed exactly as it did, so the draws after
    them are those of version 1 and only the scenery differs."""
    vals = [rng.random()]
    if vals[-1] < 0.6:
        vals += [rng.uniform(0.4, 0.8), *_table_colour("cloth", rng)]
    vals.append(rng.random())
    if vals[-1] < 0.3:
        vals += [rng.uniform(0.2, 0.3), rng.uniform(0.05, 0.15)]
        vals += _table_colour(["white", "grey", "dark"][int(rng.integers(3))], rng)
    vals.append(rng.random())
    if vals[-1] < 0.4:
        vals += [rng.uniform(0, 2 * np.pi), rng.uniform(0.22, 0.35), rng.uniform(0.03, 0.1),
                 rng.uniform(0.03, 0.1), rng.uniform(0.05, 0.3), rng.uniform(0.3, 0.9)]
    words = np.frombuffer(np.asarray(vals, np.float64).tobytes(), np.uint32)
    return np.random.default_rng(np.random.SeedSequence(words.tolist()))


def _scenery(rng, centre, n_objects: int, footprints, table_kind: str,
             towards_camera=None):
    """The static boxes of a scene's scenery and their roles (module doc, docs/simulation.md
    for the probabilities): all kept out of :func:`keep_out`'s rectangle, raised-edge ones
    (boards, tray rims, mats) also out of the bin and on the table; the block never stands
    within 60° of ``towards_camera`` (the horizontal direction from the objects to a tilted
    camera), where it could hide the objects."""
    k = keep_out(centre, n_objects, footprints)
    boxes: list[tuple] = []
    roles: list[str] = []
    supports: list[tuple] = []  # (rect, top) of boards and mats other scenery may stand on

    def add(new, role):
        boxes.extend(new)
        roles.extend([role] * len(new))

    if rng.random() < 0.6:  # a floor below the table, visible past its edges
        if rng.random() < 0.4:  # 1–3 cm below: the table is a board lying on a carpet
            drop = float(rng.uniform(0.01, 0.03))
            rgba = (*_table_colour(["cloth", "dark", "green", "grey"][int(rng.integers(4))],
                                   rng), 1.0)
            add([((3.0, 3.0, 0.01), (0.0, 0.0, -drop - 0.01), rgba)], "low floor")
        else:
            drop = float(rng.uniform(0.4, 0.8))
            add([((3.0, 3.0, 0.01), (0.0, 0.0, -drop - 0.04),
                  (*_table_colour("cloth", rng), 1.0))], "floor")
    u = rng.random()
    free_sides = [0, 1, 2, 3]
    if u < 0.3:  # a board 1–3 cm thick beside the objects: one straight edge, or an L of two
        t = float(rng.uniform(0.01, 0.03))
        gap = float(rng.uniform(0.02, 0.12))
        side = int(rng.integers(4))
        rgba = _other_colour(rng, table_kind)
        sides = [side] + ([(side + int(rng.choice([1, 3]))) % 4] if rng.random() < 0.35
                          else [])
        taken: list[tuple] = []
        for sd in sides:
            rects = [_side_region(k, sd, gap)]
            for b in [BIN_XY, *taken]:
                rects = [piece for r in rects for piece in _minus(r, b)]
            rects = [r for r in rects if r[2] - r[0] > 0.01 and r[3] - r[1] > 0.01]
            taken += rects
            add(_slab_boxes(rects, 0.0, t, rgba), "board")
            supports += [(r, t) for r in rects]
            free_sides.remove(sd)
    elif u < 0.5:  # tray rims 1–3 cm high round the objects, 2–8 cm away
        h, w = float(rng.uniform(0.01, 0.03)), float(rng.uniform(0.006, 0.015))
        gap = float(rng.uniform(0.02, 0.08))
        rgba = (*_table_colour(table_kind, rng), 1.0) if rng.random() < 0.6 \
            else _other_colour(rng, table_kind)
        x0, y0, x1, y1 = k[0] - gap, k[1] - gap, k[2] + gap, k[3] + gap
        rims = [(x0 - w, y0 - w, x0, y1 + w), (x1, y0 - w, x1 + w, y1 + w),
                (x0, y0 - w, x1, y0), (x0, y1, x1, y1 + w)]
        outer = (x0 - w, y0 - w, x1 + w, y1 + w)
        if not _overlaps(outer, BIN_XY) and _clip(outer) == outer:
            add(_slab_boxes(rims, 0.0, h, rgba), "tray rim")
        free_sides = []
    elif u < 0.75:  # bin walls 5–15 cm high around the workspace
        half = float(rng.uniform(0.2, 0.3))
        wall_h = float(rng.uniform(0.05, 0.15))
        rgba = (*_table_colour(["white", "grey", "dark"][int(rng.integers(3))], rng), 1.0)
        cx, cy = float(centre[0]), float(centre[1])
        need = max(cx - k[0], k[2] - cx, cy - k[1], k[3] - cy) + 0.02  # walls clear of k
        half = max(half, need)
        walls = []
        for dx, dy, hx, hy in ((half, 0, 0.01, half), (-half, 0, 0.01, half),
                               (0, half, half, 0.01), (0, -half, half, 0.01)):
            walls.append(((hx, hy, wall_h / 2), (cx + dx, cy + dy, wall_h / 2), rgba))
        add(walls, "bin wall")
        free_sides = []
    if free_sides and rng.random() < 0.35:  # mats 2–5 mm thick beside the objects
        for _ in range(2 if rng.random() < 0.3 else 1):
            if not free_sides:
                break
            sd = free_sides.pop(int(rng.integers(len(free_sides))))
            t = float(rng.uniform(0.002, 0.005))
            depth, along = float(rng.uniform(0.15, 0.35)), float(rng.uniform(0.2, 0.45))
            gap = float(rng.uniform(0.005, 0.06))
            shift = float(rng.uniform(-0.1, 0.1))
            mx, my = (k[0] + k[2]) / 2 + shift, (k[1] + k[3]) / 2 + shift
            r = [(k[2] + gap, my - along / 2, k[2] + gap + depth, my + along / 2),
                 (mx - along / 2, k[3] + gap, mx + along / 2, k[3] + gap + depth),
                 (k[0] - gap - depth, my - along / 2, k[0] - gap, my + along / 2),
                 (mx - along / 2, k[1] - gap - depth, mx + along / 2, k[1] - gap)][sd]
            rects = [_clip(r)]
            for b in [BIN_XY, *(s for s, _ in supports)]:
                rects = [piece for q in rects for piece in _minus(q, b)]
            rgba = _other_colour(rng, table_kind)
            rects = [q for q in rects if q[2] - q[0] > 0.05 and q[3] - q[1] > 0.05]
            add(_slab_boxes(rects, 0.0, t, rgba), "mat")
            supports += [(q, t) for q in rects]
    if rng.random() < 0.4:  # a robot base / clamp / box at the edge of the view
        ang = rng.uniform(0, 2 * np.pi)
        if towards_camera is not None and \
                np.cos(ang) * towards_camera[0] + np.sin(ang) * towards_camera[1] > 0.5:
            ang += np.pi  # not between the camera and the objects
        r = rng.uniform(0.22, 0.35)
        size = (float(rng.uniform(0.03, 0.1)), float(rng.uniform(0.03, 0.1)),
                float(rng.uniform(0.05, 0.3)))
        rgba = (*_hsv_to_rgb(0, 0, rng.uniform(0.3, 0.9)), 1.0)
        for _ in range(200):  # pushed outwards until clear of the objects, and standing
            x, y = centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang)  # wholly on a
            foot = (x - size[0], y - size[1], x + size[0], y + size[1])  # board/mat or off
            under = [q for q, _ in supports if _overlaps(foot, q)]
            if (not _overlaps(foot, (k[0] - 0.01, k[1] - 0.01, k[2] + 0.01, k[3] + 0.01))
                    and all(_inside(foot, q) for q in under) and len(under) <= 1):
                break
            r += 0.01
        base = max([top for q, top in supports if _overlaps(foot, q)], default=0.0)
        add([(size, (float(x), float(y), float(base + size[2])), rgba)], "block")
    return boxes, roles


# ------------------------------------------------------------------------- textures


def pattern_image(kind: str, shape: tuple[int, int], rng: np.random.Generator,
                  scale: float = 1.0) -> np.ndarray:
    """A multiplicative texture H×W float32 around 1.0 (``plain`` = ones)."""
    h, w = shape
    if kind == "plain":
        return np.ones(shape, np.float32)
    if kind == "noise":
        f = max(2, int(rng.integers(4, 40) * scale))
        lo = rng.normal(size=(max(h // f, 2), max(w // f, 2))).astype(np.float32)
        t = cv2.resize(lo, (w, h), interpolation=cv2.INTER_CUBIC)
        return 1.0 + rng.uniform(0.05, 0.2) * t
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    a = rng.uniform(0, np.pi)
    coord = xx * np.cos(a) + yy * np.sin(a)
    period = rng.uniform(6, 40) * scale
    if kind == "stripes":
        return 1.0 + rng.uniform(0.1, 0.3) * np.sign(np.sin(2 * np.pi * coord / period))
    if kind == "grain":
        wob = 3 * np.sin(2 * np.pi * (xx * -np.sin(a) + yy * np.cos(a)) / (period * 7))
        return 1.0 + rng.uniform(0.05, 0.2) * np.sin(2 * np.pi * (coord + wob) / period)
    other = xx * -np.sin(a) + yy * np.cos(a)
    chk = np.sign(np.sin(np.pi * coord / period) * np.sin(np.pi * other / period))
    return 1.0 + rng.uniform(0.1, 0.25) * chk


def texture(rgb: np.ndarray, seg: np.ndarray, domain: Domain, table: int,
            bodies: list[int]) -> np.ndarray:
    """Apply the table's and objects' patterns to a render (uint8 H×W×3 → the same)."""
    rng = np.random.default_rng(domain.texture_seed)
    out = rgb.astype(np.float32)
    shape = seg.shape
    areas = [(seg == table, domain.table_pattern)]
    areas += [(seg == b, p) for b, p in zip(bodies, domain.object_pattern, strict=False)]
    for mask, kind in areas:
        if kind == "plain" or not mask.any():
            continue
        t = pattern_image(kind, shape, rng)
        out[mask] *= t[mask][:, None]
    return np.clip(out, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------- depth artefacts


def sensor_artefacts(depth: np.ndarray, rgb: np.ndarray, k: CameraIntrinsics,
                     params: dict, rng: np.random.Generator) -> np.ndarray:
    """Real-camera depth artefacts on top of the stereo model (module doc); NaN = hole.

    ``params``: ``z2_noise`` (σ = k·z², m), ``quantise`` (disparity step, px; Kinect-like
    baseline 7.5 cm), ``dark_dropout`` / ``bright_dropout`` (probability of a hole on pixels
    darker than 40 / brighter than 245 in every channel), ``shift_px`` (dx, dy: depth moved
    relative to colour), ``bend`` (m added at the image corners, quadratic in the radius),
    ``edge_holes`` (extra hole probability at depth edges).
    """
    z = np.array(depth, dtype=np.float64, copy=True)
    h, w = z.shape
    valid = np.isfinite(z)
    if params.get("bend", 0.0):
        u = (np.arange(w) - k.cx) / (w / 2)
        v = (np.arange(h) - k.cy) / (h / 2)
        r2 = (u[None, :] ** 2 + v[:, None] ** 2) / 2.0
        z = z + params["bend"] * r2
    if params.get("z2_noise", 0.0):
        lo = rng.normal(size=(max(h // 8, 1), max(w // 8, 1)))
        corr = cv2.resize(lo.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        z = z + params["z2_noise"] * z ** 2 * (0.5 * corr + 0.5 * rng.normal(size=(h, w)))
    q = params.get("quantise", 0.0)
    if q:
        fb = k.fx * 0.075
        with np.errstate(divide="ignore", invalid="ignore"):
            disp = np.round(fb / z / q) * q
            z = fb / disp
    holes = ~valid
    grey = rgb.min(axis=2)
    if params.get("dark_dropout", 0.0):
        holes |= (rgb.max(axis=2) < 40) & (rng.random((h, w)) < params["dark_dropout"])
    if params.get("bright_dropout", 0.0):
        holes |= (grey > 245) & (rng.random((h, w)) < params["bright_dropout"])
    if params.get("edge_holes", 0.0):
        zf = np.nan_to_num(depth, nan=10.0)
        gy, gx = np.gradient(zf)
        edge = np.hypot(gx, gy) > 0.01
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        holes |= edge & (rng.random((h, w)) < params["edge_holes"])
    z[holes] = np.nan
    dx, dy = params.get("shift_px", (0, 0))
    if dx or dy:
        m = np.float32([[1, 0, dx], [0, 1, dy]])
        z = cv2.warpAffine(z.astype(np.float32), m, (w, h), flags=cv2.INTER_NEAREST,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))
    with np.errstate(invalid="ignore"):
        z[~(z > 0)] = np.nan
    return z.astype(np.float32)
