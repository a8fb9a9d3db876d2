"""Simulated RGB-D camera: pybullet rendering through :class:`egagrasp.camera.CameraIntrinsics`.

The pose is a 4×4 ``T_world_camera`` in OpenCV's camera frame (x right, y down, z forward);
the default is the paper's setup: 0.8 m above the table centre looking straight down
(:func:`egagrasp.camera.camera_pose` gives tilted ones).  Renders give

* ``rgb`` H×W×3 uint8, ``perfect_depth`` H×W float32 z-depth in metres, linearised from the
  OpenGL depth buffer with the near/far planes, and ``seg`` H×W int32 body ids (−1 = none);
* ``depth``: what a stereo depth camera would measure (:mod:`.materials`: transparent and
  specular objects, disparity noise, occlusion shadows and edge dropouts; holes are NaN).

Renderer: ``tiny`` (pybullet's CPU TinyRenderer: ≈ 20 ms at 224², ≈ 96 ms at 640×480 on the
project's 2-core machine) or ``egl`` (the eglRenderer plugin, Mesa llvmpipe without a GPU:
≈ 25–40 ms at 224², ≈ 30–50 ms at 640×480); ``auto`` takes TinyRenderer up to
:data:`EGL_FROM_PX` px and EGL above.  EGL must be loaded before the bodies exist, so it is a
:class:`~.world.World` option (``World(egl=True)``); without it, or when the plugin fails to
load, rendering falls back to TinyRenderer with a warning.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from egagrasp.camera import CameraIntrinsics, camera_pose

from . import materials as mat
from .world import World, quiet_stdout

#: the default image side and focal length: 224 px cover 0.40 m at 0.8 m
DEFAULT_SIZE = 224
_F_PER_PX = 448.0 / 224.0


def default_intrinsics(size: int = DEFAULT_SIZE) -> CameraIntrinsics:
    """Square ``size``² image with the same field of view at any size: 0.40 m of table at
    0.8 m (fx = 2·size), about what a 300-px centre crop of a 640×480 RealSense D435 colour
    image (fx ≈ 615) sees from 0.8 m."""
    f = _F_PER_PX * size
    return CameraIntrinsics(size, size, f, f, (size - 1) / 2, (size - 1) / 2)


#: images larger than this use EGL under ``renderer='auto'`` (measured crossover, see docs)
EGL_FROM_PX = 320


def wants_egl(renderer: str, intrinsics: CameraIntrinsics) -> bool:
    """Should a world rendering these images load the EGL plugin? (``egl``: yes; ``auto``:
    for images over :data:`EGL_FROM_PX` on either side, where EGL is the faster one)."""
    if renderer not in ("auto", "tiny", "egl"):
        raise ValueError(f"renderer must be 'auto', 'tiny' or 'egl', got {renderer!r}")
    return renderer == "egl" or (renderer == "auto" and
                                 max(intrinsics.width, intrinsics.height) > EGL_FROM_PX)


def check_distance(distance: float, name: str = "distance_m") -> float:
    """``distance`` (m, camera to the table centre) if the simulated cell can use it (0.2–3 m),
    else a ValueError naming ``name``."""
    d = float(distance)
    if not 0.2 <= d <= 3.0:
        raise ValueError(f"{name} must be 0.2–3 m (the camera from the table centre), got "
                         f"{distance!r}")
    return d


def default_pose(distance: float = 0.8, tilt_deg: float = 0.0,
                 azimuth_deg: float = 0.0) -> np.ndarray:
    """``T_world_camera``: ``distance`` m from the table centre, tilted ``tilt_deg``."""
    return camera_pose(distance, tilt_deg, azimuth_deg, target=(0.0, 0.0, 0.0))


def view_matrix(T_world_camera: np.ndarray) -> list[float]:
    """pybullet (OpenGL, column-major) view matrix of an OpenCV-frame camera pose."""
    T = np.asarray(T_world_camera, dtype=np.float64)
    T_camera_world = np.eye(4)
    T_camera_world[:3, :3] = T[:3, :3].T
    T_camera_world[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    gl = np.diag([1.0, -1.0, -1.0, 1.0]) @ T_camera_world  # OpenCV → OpenGL camera axes
    return gl.flatten(order="F").tolist()


#: where each renderer puts OpenCV's pixel centres, in OpenGL window pixels (measured: masks of
#: 80 random boxes vs. their projections; OpenGL/EGL follows the half-pixel rule, TinyRenderer
#: is shifted by (−½, +½) px)
PIXEL_CENTRE = {"egl": (0.5, 0.5), "tiny": (0.0, 1.0)}


def projection_matrix(k: CameraIntrinsics, near: float, far: float,
                      pixel_centre: tuple[float, float] = PIXEL_CENTRE["egl"]) -> list[float]:
    """pybullet (OpenGL, column-major) projection matrix of pinhole intrinsics.

    ``pixel_centre`` = the window coordinates of pixel (0, 0)'s centre for the renderer
    (:data:`PIXEL_CENTRE`), so that a point projected with ``egagrasp.camera.project`` lands
    on the pixel the renderer draws it in (to ≈ 0.4 px rms, the rasteriser's own accuracy).
    """
    w, h = k.width, k.height
    ou, ov = pixel_centre
    P = np.array([
        [2 * k.fx / w, 0.0, 1 - 2 * (k.cx + ou) / w, 0.0],
        [0.0, 2 * k.fy / h, 2 * (k.cy + ov) / h - 1, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return P.flatten(order="F").tolist()


def linearize_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL depth buffer values in [0, 1] → z-depth (m); the far plane (nothing) → NaN."""
    b = np.asarray(buffer, dtype=np.float64)
    z = far * near / (far - (far - near) * b)
    z[b >= 1.0 - 1e-7] = np.nan
    return z.astype(np.float32)


@dataclass
class Frame:
    """One RGB-D observation (the inputs a grasp planner gets, plus privileged truth).

    ``rgb`` and ``depth`` are what the camera measures (materials and stereo noise applied;
    depth holes NaN); ``perfect_depth``, ``seg`` and ``clean_rgb`` are simulator truth.
    """

    rgb: np.ndarray
    depth: np.ndarray
    perfect_depth: np.ndarray
    seg: np.ndarray
    intrinsics: CameraIntrinsics
    T_world_camera: np.ndarray
    clean_rgb: np.ndarray | None = None
    ms_render: float = 0.0
    info: dict = field(default_factory=dict)

    def mask(self, bodies=None) -> np.ndarray:
        """Bool mask of the given bodies (all objects in ``info['bodies']`` by default)."""
        bodies = self.info.get("bodies", []) if bodies is None else bodies
        return np.isin(self.seg, np.asarray(list(bodies), dtype=np.int32))


class SimCamera:
    """A pybullet RGB-D camera.

    Args:
        intrinsics: image size and pinhole parameters (default :func:`default_intrinsics`).
        T_world_camera: 4×4 pose (default :func:`default_pose`: 0.8 m above, looking down).
        near, far: clipping planes (m).
        renderer: ``tiny`` | ``egl`` | ``auto`` (EGL when the world loaded the plugin, else
            TinyRenderer; module doc).
        noise: the stereo depth model (:class:`~.materials.StereoNoise`); None = perfect depth.
    """

    def __init__(self, intrinsics: CameraIntrinsics | None = None, T_world_camera=None,
                 near: float = 0.1, far: float = 2.0, renderer: str = "auto",
                 noise: mat.StereoNoise | None = mat.StereoNoise(),
                 light: dict | None = None) -> None:
        if renderer not in ("auto", "tiny", "egl"):
            raise ValueError(f"renderer must be 'auto', 'tiny' or 'egl', got {renderer!r}")
        self.intrinsics = intrinsics or default_intrinsics()
        self.T_world_camera = np.asarray(default_pose() if T_world_camera is None
                                         else T_world_camera, dtype=np.float64)
        self.near, self.far = float(near), float(far)
        self.renderer = renderer
        self.noise = noise
        #: getCameraImage lighting options (domain randomisation draws them per scene)
        self.light = dict(light) if light else {"shadow": 1, "lightDirection": [0.4, -0.3, 1.0]}
        self._warned = False
        self._view = view_matrix(self.T_world_camera)
        self._proj = {r: projection_matrix(self.intrinsics, self.near, self.far, c)
                      for r, c in PIXEL_CENTRE.items()}

    def _renderer_flag(self, world: World) -> int:
        pb = world.pb
        if self.renderer == "tiny":
            return pb.ER_TINY_RENDERER
        if world.egl:
            return pb.ER_BULLET_HARDWARE_OPENGL
        if self.renderer == "egl" and not self._warned:
            warnings.warn("renderer='egl' needs World(egl=True) (the plugin must load before "
                          "the bodies): using TinyRenderer", RuntimeWarning, stacklevel=3)
            self._warned = True
        return pb.ER_TINY_RENDERER

    def render_raw(self, world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb uint8 H×W×3, z-depth float32 H×W (NaN = nothing), seg int32 H×W)."""
        k = self.intrinsics
        flag = self._renderer_flag(world)
        proj = self._proj["egl" if flag == world.pb.ER_BULLET_HARDWARE_OPENGL else "tiny"]
        egl = flag == world.pb.ER_BULLET_HARDWARE_OPENGL
        with quiet_stdout() if egl else contextlib.nullcontext():  # the plugin prints
            _, _, rgba, buf, seg = world.p.getCameraImage(
                k.width, k.height, self._view, proj, renderer=flag, **self.light)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(k.height, k.width, 4)[..., :3].copy()
        depth = linearize_depth(np.asarray(buf, dtype=np.float32).reshape(k.height, k.width),
                                self.near, self.far)
        seg = np.asarray(seg, dtype=np.int32).reshape(k.height, k.width)
        return rgb, depth, seg

    def capture(self, world: World, materials: dict[int, str] | None = None,
                rng: np.random.Generator | None = None) -> Frame:
        """Render a :class:`Frame`; ``materials`` maps object body ids to a material."""
        t0 = time.perf_counter()
        rng = rng if rng is not None else np.random.default_rng(0)
        materials = dict(materials or {})
        bodies = sorted(materials) if materials else sorted(world.objects)
        rgb, depth, seg = self.render_raw(world)
        see_through = [b for b, m in materials.items() if m == "transparent"]
        background = None
        if see_through:  # what is behind the transparent objects: render without them
            p = world.p
            kept = [(b, p.getBasePositionAndOrientation(b), p.getBaseVelocity(b))
                    for b in see_through]
            for b in see_through:  # moved away and back without a physics step
                p.resetBasePositionAndOrientation(b, [5.0 + b, 5.0, -5.0], [0, 0, 0, 1])
            background = self.render_raw(world)[:2]
            for b, (pos, orn), (lin, ang) in kept:
                p.resetBasePositionAndOrientation(b, pos, orn)
                p.resetBaseVelocity(b, lin, ang)
        rgb_obs, depth_obs = mat.apply_materials(rgb, depth, seg, materials, self.intrinsics,
                                                 rng, background=background, noise=self.noise)
        ms = 1000 * (time.perf_counter() - t0)
        return Frame(rgb=rgb_obs, depth=depth_obs, perfect_depth=depth, seg=seg,
                     intrinsics=self.intrinsics, T_world_camera=self.T_world_camera.copy(),
                     clean_rgb=rgb, ms_render=ms, info={"bodies": bodies})

    def table_depth(self, z_table: float = 0.0) -> np.ndarray:
        """Expected z-depth of the table plane z = ``z_table`` at every pixel (NaN where the
        ray misses it): what a calibrated robot knows without any object."""
        k = self.intrinsics
        u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
        rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], -1)
        R, o = self.T_world_camera[:3, :3], self.T_world_camera[:3, 3]
        dz = rays @ R[2]  # world z component of each ray (camera z = 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (z_table - o[2]) / dz
        s[~(s > 0)] = np.nan
        return s.astype(np.float32)
