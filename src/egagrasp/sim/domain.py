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
* scenery: a floor 0.4–0.8 m below the table (as Cornell's frames show), bin walls around the
  workspace, a robot-base-like block or clamps at the edge of the view;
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
#: what a randomised scene looks like: bumped whenever :func:`draw_domain` (or what it
#: draws) changes the scenes of a seed, so ``sim generate`` refuses to resume a folder
#: of the earlier version (recorded in ``generate.json`` from version 2 on)
DOMAIN_VERSION = 1

CAMERAS = {
    "kinect": (640, 480, 585.0, 640),
    "d435-720p": (1280, 720, 910.0, 640),
    "d435-480p": (640, 480, 610.0, 640),
    "d415-720p": (1280, 720, 940.0, 640),
    "sim-224": (224, 224, 448.0, 224),
}
TABLE_KINDS = ("white", "wood", "cloth", "green", "dark", "grey")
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
    sensor: dict = field(default_factory=dict)
    texture_seed: int = 0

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
                tilt_max_deg: float = 60.0, distance=(0.3, 1.0)) -> Domain:
    """Draw one scene's domain (module doc) from ``rng``; ``centre`` = where the objects are."""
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
    scenery = []
    if rng.random() < 0.6:  # a floor below the table, visible past its edges
        drop = float(rng.uniform(0.4, 0.8))
        scenery.append(((3.0, 3.0, 0.01), (0.0, 0.0, -drop - 0.04),
                        (*_table_colour("cloth", rng), 1.0)))
    if rng.random() < 0.3:  # bin walls around the workspace
        half = float(rng.uniform(0.2, 0.3))
        wall_h = float(rng.uniform(0.05, 0.15))
        rgba = (*_table_colour(["white", "grey", "dark"][int(rng.integers(3))], rng), 1.0)
        for dx, dy, hx, hy in ((half, 0, 0.01, half), (-half, 0, 0.01, half),
                               (0, half, half, 0.01), (0, -half, half, 0.01)):
            scenery.append(((hx, hy, wall_h / 2), (centre[0] + dx, centre[1] + dy,
                                                   wall_h / 2), rgba))
    if rng.random() < 0.4:  # a robot base / clamp / box at the edge of the view
        ang = rng.uniform(0, 2 * np.pi)
        r = rng.uniform(0.22, 0.35)
        size = (float(rng.uniform(0.03, 0.1)), float(rng.uniform(0.03, 0.1)),
                float(rng.uniform(0.05, 0.3)))
        rgba = (*_hsv_to_rgb(0, 0, rng.uniform(0.3, 0.9)), 1.0)
        scenery.append((size, (centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang),
                               size[2]), rgba))
    sensor = {
        "z2_noise": float(rng.uniform(0.0, 0.004)),  # σ = k·z² (m), Kinect ≈ 0.0028
        "quantise": float(rng.choice([0.0, 0.0, 1 / 8.0])),  # disparity step (px)
        "dark_dropout": float(rng.uniform(0.0, 0.6)),
        "bright_dropout": float(rng.uniform(0.0, 0.3)),
        "shift_px": [int(rng.integers(-3, 4)), int(rng.integers(-2, 3))],
        "bend": float(rng.uniform(-0.012, 0.012)),  # m at the image corner
        "edge_holes": float(rng.uniform(0.0, 0.5)),
    }
    return Domain(
        camera=cam, intrinsics=k.to_dict(), distance=dist, tilt_deg=tilt,
        azimuth_deg=float(rng.uniform(0, 360)), target=tuple(float(c) for c in target),
        light=light, table_kind=kind, table_rgb=_table_colour(kind, rng), table_pattern=pattern,
        object_rgb=[_object_colour(rng) for _ in range(n_objects)],
        object_pattern=[PATTERNS[int(rng.integers(len(PATTERNS)))] if rng.random() < 0.3
                        else "plain" for _ in range(n_objects)],
        scenery=[(list(a), list(b), list(c)) for a, b, c in scenery],
        sensor=sensor, texture_seed=int(rng.integers(2**31)))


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
