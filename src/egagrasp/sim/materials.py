"""Material and stereo-depth models, applied to rendered images through segmentation masks.

The physics is the same for every material (friction, mass); what differs is what the
camera *sees* (docs/simulation.md gives the parameters and the measured statistics;
:data:`MATERIALS_VERSION` 2):

* ``opaque``: the rendered RGB, the depth of the stereo model below.
* ``transparent`` (glass, clear plastic) — colour: the background (rendered without the
  transparent objects) seen *through* the object, shifted by refraction along the surface
  normals, tinted and dimmed, with a little of the object's own colour, Fresnel reflection
  growing towards grazing angles, a dark or bright outline at the silhouette (the edges that
  show a glass) and sharp highlights of the light.  Depth (what a RealSense D4xx does on
  glass): holes on the rim, at grazing angles, on highlights and in smooth random blobs;
  the true surface only where the projector pattern reflects (facing the camera); elsewhere
  the depth of the background behind it, refracted as the colour is.
* ``specular`` (metal) — colour: desaturated, with smooth bright/dark bands of the
  reflected surroundings (a function of the normal) and Blinn–Phong highlights plus glints
  that saturate to white.  Depth: holes on the saturated spots (dilated 1 px) and at grazing
  angles, 3× the disparity noise elsewhere.

The light of the highlights is drawn per frame 10–45° off the camera's axis
(``light_camera`` fixes it); normals come from the true depth.

Stereo model (:class:`StereoNoise`, all objects and the table): disparity d = f·b/z with a
D435-like baseline b = 55 mm; Gaussian disparity noise (spatially correlated at ¼ resolution
plus a per-pixel part), sub-pixel quantisation of d, occlusion shadows (pixels the second
camera cannot see: the rows' right-to-left visibility test), random dropouts at depth edges
and a few random speckle holes.  Holes are NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from egagrasp.camera import CameraIntrinsics


@dataclass(frozen=True)
class StereoNoise:
    """Parameters of the stereo depth model (see the module doc)."""

    baseline: float = 0.055  # m
    sigma_disparity: float = 0.08  # px, correlated part
    sigma_pixel: float = 0.04  # px, independent part
    subpixel: float = 1 / 16  # disparity quantisation step (px); 0 = none
    edge_threshold: float = 0.01  # m: a depth jump this large is an edge
    edge_dropout: float = 0.5  # probability that an edge pixel is a hole
    speckle_rate: float = 5e-4  # seeds of random holes per pixel
    shadows: bool = True


def _normals(depth: np.ndarray, k: CameraIntrinsics) -> np.ndarray:
    """Unit surface normals (camera frame, facing the camera) from a z-depth map."""
    h, w = depth.shape
    z = np.nan_to_num(depth, nan=0.0).astype(np.float64)
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    pts = np.stack([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z], -1)
    du = np.gradient(pts, axis=1)
    dv = np.gradient(pts, axis=0)
    n = np.cross(du, dv)
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
    flip = n[..., 2] > 0  # make them face the camera (−z)
    n[flip] *= -1
    return n


def _occluded(disparity: np.ndarray) -> np.ndarray:
    """Pixels of the left image the right camera (baseline +x) cannot see.

    A left pixel u lands at u − d(u) in the right image; it is hidden when a pixel further
    right lands at or left of it (a closer surface in front).
    """
    h, w = disparity.shape
    d = np.nan_to_num(disparity, nan=0.0)
    r = np.arange(w)[None, :] - d
    suffix = np.minimum.accumulate(r[:, ::-1], axis=1)[:, ::-1]  # min over u' ≥ u
    nxt = np.concatenate([suffix[:, 1:], np.full((h, 1), np.inf)], axis=1)  # u' > u
    return nxt < r - 0.5


def stereo_depth(depth: np.ndarray, k: CameraIntrinsics, rng: np.random.Generator,
                 noise: StereoNoise = StereoNoise(), extra_sigma: np.ndarray | None = None
                 ) -> np.ndarray:
    """The stereo model applied to a z-depth map (NaN = nothing): a noisy, holed copy.

    ``extra_sigma`` (H×W, optional) multiplies the disparity noise per pixel.
    """
    z = np.asarray(depth, dtype=np.float64)
    h, w = z.shape
    fb = k.fx * noise.baseline
    with np.errstate(divide="ignore", invalid="ignore"):
        disp = fb / z
    valid = np.isfinite(disp) & (disp > 0)
    holes = ~valid
    if noise.shadows:
        holes |= _occluded(np.where(valid, disp, 0.0))
    lo = rng.normal(size=(max(h // 4, 1), max(w // 4, 1))).astype(np.float32)
    corr = cv2.resize(lo, (w, h), interpolation=cv2.INTER_LINEAR)
    n = noise.sigma_disparity * corr + noise.sigma_pixel * rng.normal(size=(h, w))
    if extra_sigma is not None:
        n = n * extra_sigma
    d = disp + n
    if noise.subpixel > 0:
        d = np.round(d / noise.subpixel) * noise.subpixel
    # dropouts at depth discontinuities
    zf = np.nan_to_num(z, nan=10.0)
    jump = np.zeros((h, w), bool)
    jump[:, 1:] |= np.abs(np.diff(zf, axis=1)) > noise.edge_threshold
    jump[:, :-1] |= np.abs(np.diff(zf, axis=1)) > noise.edge_threshold
    jump[1:] |= np.abs(np.diff(zf, axis=0)) > noise.edge_threshold
    jump[:-1] |= np.abs(np.diff(zf, axis=0)) > noise.edge_threshold
    holes |= jump & (rng.random((h, w)) < noise.edge_dropout)
    if noise.speckle_rate > 0:
        seeds = (rng.random((h, w)) < noise.speckle_rate).astype(np.uint8)
        holes |= cv2.dilate(seeds, np.ones((3, 3), np.uint8)) > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        out = fb / d
    out[holes | ~(d > 0)] = np.nan
    return out.astype(np.float32)


def _blobs(mask: np.ndarray, fraction: float, rng: np.random.Generator,
           size: int = 7) -> np.ndarray:
    """Random smooth blobs covering about ``fraction`` of ``mask``."""
    h, w = mask.shape
    field = rng.random((max(h // size, 1), max(w // size, 1))).astype(np.float32)
    field = cv2.resize(field, (w, h), interpolation=cv2.INTER_CUBIC)
    if not mask.any():
        return np.zeros_like(mask)
    thr = np.quantile(field[mask], 1.0 - fraction)
    return mask & (field >= thr)


#: the camera model of glass and metal (1 = the first one: alpha-blend, a bright rim and
#: fixed hole/surface fractions for glass, Phong highlights from a fixed light for metal)
MATERIALS_VERSION = 2


def _view_dirs(k: CameraIntrinsics, h: int, w: int) -> np.ndarray:
    """Unit vectors from each pixel's surface point towards the camera (camera frame)."""
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    view = -np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones((h, w))], -1)
    return view / np.linalg.norm(view, axis=-1, keepdims=True)


def _rim(mask: np.ndarray, width: int) -> np.ndarray:
    kernel = np.ones((2 * width + 1, 2 * width + 1), np.uint8)
    return mask & ~(cv2.erode(mask.astype(np.uint8), kernel) > 0)


def _glass(out_rgb, z, holes, m, n, cos, hl_dir, rng, bg_rgb, bg_depth):
    """One transparent object (mask ``m``): colour and depth in place (module doc)."""
    h, w = m.shape
    ys, xs = np.nonzero(m)
    r_eq = np.sqrt(len(xs) / np.pi)
    # refraction: the background seen through the object moves along the normal
    strength = rng.uniform(0.1, 0.3) * r_eq
    mx, my = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    mx[m] = np.clip(xs + strength * n[m][:, 0], 0, w - 1)
    my[m] = np.clip(ys + strength * n[m][:, 1], 0, h - 1)
    through = cv2.remap(bg_rgb.astype(np.float32), mx, my, cv2.INTER_LINEAR)[m]
    behind = cv2.remap(bg_depth.astype(np.float32), mx, my, cv2.INTER_NEAREST)[m]
    tint = np.clip(1.0 - np.abs(rng.normal(0, 0.05, 3)), 0.85, 1.0) * rng.uniform(0.8, 0.95)
    alpha = rng.uniform(0.08, 0.3)  # the glass's own (rendered, shaded) colour
    col = (1 - alpha) * through * tint + alpha * out_rgb[m]
    c = cos[m][:, None]
    fresnel = 0.04 + 0.96 * (1 - c) ** 5
    col = (1 - fresnel) * col + fresnel * rng.uniform(190, 240)
    highlight = np.clip((n[m] * hl_dir[m]).sum(-1), 0, 1) ** rng.uniform(150, 400)
    highlight *= rng.uniform(1.0, 1.6)
    col = col + 255.0 * highlight[:, None]
    out_rgb[m] = col
    width = max(1, int(round(min(h, w) / 300)))
    rim = _rim(m, width)
    if rim.any():
        if bg_rgb[rim].mean() > 140:  # a dark outline on a bright background, else bright
            out_rgb[rim] *= rng.uniform(0.35, 0.6)
        else:
            out_rgb[rim] = 0.5 * out_rgb[rim] + 0.5 * 235.0
    # depth: the pattern reflects where the glass faces the camera, elsewhere it is seen
    # through; holes on the rim, at grazing angles, on highlights and in random blobs
    surface = _blobs(m, rng.uniform(0.1, 0.3), rng) & (cos > 0.5)
    zz = z[m]
    zz[~surface[m]] = behind[~surface[m]]
    z[m] = zz
    grazing = m & (cos < 0.25) & (rng.random((h, w)) < 0.7)
    hot = np.zeros((h, w), bool)
    hot[m] = highlight > 0.6
    holes |= (_blobs(m, rng.uniform(0.2, 0.4), rng) & ~surface) | grazing | hot
    holes |= (cv2.dilate(rim.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0) & m


def _metal(out_rgb, holes, sigma, m, n, cos, hl_dir, rng):
    """One specular object (mask ``m``): colour, holes and noise in place (module doc)."""
    h, w = m.shape
    col = out_rgb[m]
    grey = col.mean(-1, keepdims=True)
    sat = rng.uniform(0.2, 0.7)  # how much of its colour a metal keeps
    col = grey + sat * (col - grey)
    # smooth bands of the reflected surroundings, a function of the normal
    phi, f, psi = rng.uniform(0, 2 * np.pi), rng.uniform(3, 8), rng.uniform(0, 2 * np.pi)
    nm = n[m]
    env = 0.5 + 0.5 * np.sin(f * (nm[:, 0] * np.cos(phi) + nm[:, 1] * np.sin(phi)) + psi)
    col = col * (0.45 + 0.8 * env)[:, None]
    spec = np.clip((nm * hl_dir[m]).sum(-1), 0, 1) ** rng.uniform(30, 80)
    intensity = rng.uniform(1.0, 1.6) * spec
    glints = _blobs(m, rng.uniform(0.02, 0.06), rng, size=5)[m]
    intensity = np.maximum(intensity, np.where(glints, 1.2, 0.0))
    s = np.clip(intensity, 0, 1)[:, None]
    out_rgb[m] = col * (1 - s) + 255.0 * s
    saturated = np.zeros((h, w), bool)
    saturated[m] = intensity > 0.8
    holes |= cv2.dilate(saturated.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    holes |= m & (cos < rng.uniform(0.15, 0.3)) & (rng.random((h, w)) < 0.6)
    sigma[m] = 3.0


def apply_materials(rgb: np.ndarray, depth: np.ndarray, seg: np.ndarray,
                    materials: dict[int, str], k: CameraIntrinsics, rng: np.random.Generator,
                    background: tuple[np.ndarray, np.ndarray] | None = None,
                    noise: StereoNoise | None = StereoNoise(),
                    light_camera=None) -> tuple[np.ndarray, np.ndarray]:
    """Rendered (rgb, true z-depth, seg) → what an RGB-D camera measures (rgb, depth).

    Args:
        materials: body id → ``opaque`` | ``transparent`` | ``specular``.
        background: (rgb, depth) rendered without the transparent objects (needed when any
            object is transparent).
        noise: stereo model; None = perfect depth (material effects still apply).
        light_camera: direction towards the light of the highlights in the camera frame;
            None = drawn from ``rng``, 10–45° off the optical axis (a lamp above the
            table, near the camera).
    """
    out_rgb = rgb.astype(np.float32)
    z = np.array(depth, dtype=np.float32, copy=True)
    h, w = z.shape
    holes = np.zeros((h, w), bool)
    sigma = np.ones((h, w), np.float32)
    trans = [b for b, m in sorted(materials.items()) if m == "transparent" and (seg == b).any()]
    spec = [b for b, m in sorted(materials.items()) if m == "specular" and (seg == b).any()]
    if trans or spec:
        if light_camera is None:
            off, az = np.deg2rad(rng.uniform(10, 45)), rng.uniform(0, 2 * np.pi)
            light_camera = (np.sin(off) * np.cos(az), np.sin(off) * np.sin(az), -np.cos(off))
        light = np.asarray(light_camera, dtype=np.float64)  # towards the light
        light /= np.linalg.norm(light)
        n = _normals(depth, k)
        view = _view_dirs(k, h, w)
        half = view + light
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        cos = np.clip((n * view).sum(-1), 0, 1)
    if trans:
        if background is None:
            raise ValueError("transparent objects need the background render")
        bg_rgb, bg_depth = background
        for b in trans:
            _glass(out_rgb, z, holes, seg == b, n, cos, half, rng, bg_rgb, bg_depth)
    for b in spec:
        _metal(out_rgb, holes, sigma, seg == b, n, cos, half, rng)
    if noise is not None:
        z = stereo_depth(z, k, rng, noise, extra_sigma=sigma)
    z[holes] = np.nan
    return np.clip(out_rgb, 0, 255).astype(np.uint8), z
