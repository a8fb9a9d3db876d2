"""A thin PyBullet wrapper that owns its own physics client (VGN style, no global state).

Every :class:`World` connects its own ``p.DIRECT`` client, so several worlds can live in one
process and each worker process of a pool runs its own.  All pybullet calls go through
``world.p`` (a :class:`pybullet_utils.bullet_client.BulletClient`, which passes the client id).

Frames: the world frame has z up; the table top is the plane z = 0.  Note that pybullet's base
pose of a body is the pose of its *centre of mass* (inertial frame), not its URDF link frame;
poses here are placed and read through axis-aligned bounding boxes or explicitly as CoM poses.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass, field

import numpy as np

from egagrasp.errors import require

#: table top height (world z, m)
TABLE_Z = 0.0


def pybullet():
    """The pybullet module (optional dependency: ``pip install 'egagrasp[sim]'``); the
    build-time banner its C library prints on first import is discarded."""
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    with quiet_stdout(stderr=True):
        return require("pybullet", "sim")


def quat_to_matrix(q) -> np.ndarray:
    """pybullet quaternion (x, y, z, w) → 3×3 rotation."""
    x, y, z, w = (float(c) for c in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(R) -> tuple[float, float, float, float]:
    """3×3 rotation → pybullet quaternion (x, y, z, w)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, \
            (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, \
            (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, \
            (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, \
            (R[1, 2] + R[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return tuple(float(c) for c in q)


def random_quaternion(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """Uniformly random rotation as (x, y, z, w)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return tuple(float(c) for c in q)


@contextlib.contextmanager
def quiet_stdout(stderr: bool = False):
    """Discard what C code prints to file descriptor 1 (pybullet's "argv[0]=", the EGL
    plugin's banner) and, with ``stderr``, to 2 (pybullet's "pybullet build time" at import),
    so every sim command's output is its own and ``--json`` stays machine-readable.  With
    ``EGAGRASP_DEBUG`` set it goes to stderr instead."""
    # the C library writes to the descriptors themselves, whatever sys.stdout is now
    fds = [1, 2] if stderr else [1]
    streams = [s for s in (sys.stdout, sys.stderr) if s is not None]
    debug = bool(os.environ.get("EGAGRASP_DEBUG"))
    try:
        saved = [os.dup(fd) for fd in fds]
    except OSError:  # a closed descriptor: nothing to silence
        yield
        return
    sink = os.dup(2) if debug else os.open(os.devnull, os.O_WRONLY)

    def flush() -> None:
        for s in streams:
            try:
                s.flush()
            except (OSError, ValueError):  # pragma: no cover
                pass

    flush()
    try:
        for fd in fds:
            if not (debug and fd == 2):
                os.dup2(sink, fd)
        yield
    finally:
        flush()
        for fd, old in zip(fds, saved, strict=True):
            os.dup2(old, fd)
            os.close(old)
        os.close(sink)


def _load_egl(client) -> bool:
    """Load the eglRenderer plugin into a client; False (with a warning) when it fails."""
    import pkgutil
    import warnings

    try:
        egl = pkgutil.get_loader("eglRenderer")
        plugin = (client.loadPlugin(egl.get_filename(), "_eglRendererPlugin") if egl
                  else client.loadPlugin("eglRendererPlugin"))
        ok = plugin >= 0
    except Exception:  # no EGL library on this machine
        ok = False
    if not ok:
        warnings.warn("pybullet's eglRenderer plugin did not load: rendering with TinyRenderer",
                      RuntimeWarning, stacklevel=3)
    return ok


@dataclass
class Bin:
    """The box objects are placed in: an open box on the table (world frame, m)."""

    centre: tuple[float, float] = (0.45, 0.0)
    inner: float = 0.30  # inner side length
    wall_height: float = 0.08
    wall: float = 0.01
    bodies: list[int] = field(default_factory=list)

    def contains(self, position) -> bool:
        """Is a point (a body's CoM) inside the box?"""
        x, y, z = (float(c) for c in position)
        h = self.inner / 2
        return (abs(x - self.centre[0]) < h and abs(y - self.centre[1]) < h
                and TABLE_Z - 0.01 < z < TABLE_Z + self.wall_height + 0.05)


class World:
    """One PyBullet physics client with a table, a bin, and the scene's objects.

    Args:
        time_step: physics step (s); 1/240 is pybullet's default.
        solver_iterations: constraint-solver iterations per step.
        egl: load pybullet's eglRenderer plugin (OpenGL rendering without a display; Mesa
            llvmpipe on a CPU machine); ``world.egl`` says whether it loaded.

    Use as a context manager or call :meth:`close`; :meth:`reset` empties the world and
    rebuilds the table and bin (cheaper than a new client; a reset world is deterministic).
    """

    def __init__(self, time_step: float = 1.0 / 240.0, solver_iterations: int = 50,
                 egl: bool = False) -> None:
        pb = pybullet()
        from pybullet_utils import bullet_client

        self.pb = pb
        with quiet_stdout():
            self.p = bullet_client.BulletClient(connection_mode=pb.DIRECT)
            # the EGL plugin only renders bodies created after it is loaded: load it first
            self.egl = _load_egl(self.p) if egl else False
        self.time_step = float(time_step)
        self.solver_iterations = int(solver_iterations)
        self.sim_time = 0.0
        self.table: int = -1
        self.bin = Bin()
        self.objects: dict[int, str] = {}  # body id → object name
        self._recipe: list[tuple] = []  # how the bodies since reset() were made (replayable)
        self._replaying = False
        self._states: dict[int, dict] = {}
        self._next_state = 0
        self._hooks: list[tuple] = []
        #: build bodies with visual shapes; False for worlds that only simulate (the label
        #: trials of ``sim generate``): the same collision shapes, masses and body ids,
        #: so the same physics, in about half a restore's time — nothing can be rendered
        self.visuals = True
        self.reset()

    # ------------------------------------------------------------------ lifecycle
    def reset(self, table_rgba=(0.82, 0.80, 0.76, 1.0)) -> None:
        """Remove everything; rebuild the table (top at z = 0) and the bin."""
        p = self.p
        self.table_rgba = tuple(table_rgba)
        if not self._replaying:
            self._recipe = []
            self._hooks = []
        with quiet_stdout():
            p.resetSimulation()
        p.setGravity(0, 0, -9.81)
        p.setPhysicsEngineParameter(fixedTimeStep=self.time_step,
                                    numSolverIterations=self.solver_iterations,
                                    deterministicOverlappingPairs=1)
        self.sim_time = 0.0
        self.objects = {}
        replaying, self._replaying = self._replaying, True  # table and bin: not recorded
        self.table = self.add_box((0.6, 0.6, 0.02), (0.15, 0.0, TABLE_Z - 0.02), mass=0.0,
                                  rgba=table_rgba, friction=0.8, register=False)
        b = self.bin
        b.bodies = []
        cx, cy = b.centre
        h, t, hh = b.inner / 2, b.wall / 2, b.wall_height / 2
        for dx, dy, hx, hy in ((h + t, 0, t, h + 2 * t), (-h - t, 0, t, h + 2 * t),
                               (0, h + t, h, t), (0, -h - t, h, t)):
            b.bodies.append(self.add_box((hx, hy, hh), (cx + dx, cy + dy, TABLE_Z + hh),
                                         mass=0.0, rgba=(0.3, 0.3, 0.35, 1), register=False))
        self._replaying = replaying

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        p = getattr(self, "p", None)
        if p is not None and getattr(p, "_client", -1) >= 0:
            try:
                with quiet_stdout():
                    p.disconnect()
            except Exception:  # already gone
                pass
            p._client = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ bodies
    def _register(self, body: int, name: str | None) -> int:
        if name is not None:
            self.objects[body] = name
        return body

    def _record(self, fn, *args, **kwargs) -> None:
        """Remember a body-creating call so :meth:`restore_state` can replay it."""
        if not self._replaying:
            self._recipe.append((fn, args, kwargs))

    def on_restore(self, build, get_state=None, set_state=None) -> None:
        """Register ``build()`` (e.g. a gripper's constructor body) to be replayed, in
        creation order, when a state is restored; call it right after building.

        ``get_state()`` / ``set_state(value)``: extra state that is not a body pose or joint
        state (constraint targets, motor commands), saved with :meth:`save_state` and set
        again after a restore.
        """
        self._record(build)
        if get_state is not None and set_state is not None and not self._replaying:
            self._hooks.append((get_state, set_state))

    def add_box(self, half_extents, position, orientation=(0, 0, 0, 1), mass: float = 0.1,
                rgba=(0.8, 0.3, 0.2, 1.0), friction: float = 1.0, name: str | None = None,
                register: bool = True) -> int:
        """A box (half extents in m), its CoM at ``position``."""
        self._record(self.add_box, half_extents, position, orientation, mass, rgba, friction,
                     name, register)
        p = self.p
        col = p.createCollisionShape(self.pb.GEOM_BOX, halfExtents=list(half_extents))
        vis = p.createVisualShape(self.pb.GEOM_BOX, halfExtents=list(half_extents),
                                  rgbaColor=list(rgba)) if self.visuals else -1
        body = p.createMultiBody(mass, col, vis, list(position), list(orientation))
        self._dynamics(body, friction)
        return self._register(body, name if register else None)

    def add_cylinder(self, radius: float, height: float, position, orientation=(0, 0, 0, 1),
                     mass: float = 0.1, rgba=(0.2, 0.5, 0.8, 1.0), friction: float = 1.0,
                     name: str | None = None) -> int:
        """A cylinder along its local z axis, its CoM at ``position``."""
        self._record(self.add_cylinder, radius, height, position, orientation, mass, rgba,
                     friction, name)
        p = self.p
        col = p.createCollisionShape(self.pb.GEOM_CYLINDER, radius=radius, height=height)
        vis = p.createVisualShape(self.pb.GEOM_CYLINDER, radius=radius, length=height,
                                  rgbaColor=list(rgba)) if self.visuals else -1
        body = p.createMultiBody(mass, col, vis, list(position), list(orientation))
        self._dynamics(body, friction)
        return self._register(body, name)

    def add_urdf(self, path: str, position, orientation=(0, 0, 0, 1), scale: float = 1.0,
                 friction: float = 1.0, name: str | None = None,
                 mass: float | None = None) -> int:
        """Load a URDF (``position`` is its base link frame; pybullet then reports the CoM);
        ``mass`` (kg) replaces the URDF's base mass."""
        self._record(self.add_urdf, path, position, orientation, scale, friction, name, mass)
        flags = 0 if self.visuals else self.pb.URDF_IGNORE_VISUAL_SHAPES
        body = self.p.loadURDF(str(path), list(position), list(orientation),
                               globalScaling=float(scale), flags=flags)
        if mass is not None:
            self.p.changeDynamics(body, -1, mass=float(mass))
        self._dynamics(body, friction)
        return self._register(body, name)

    def add_mesh(self, path: str, position, orientation=(0, 0, 0, 1), scale: float = 1.0,
                 mass: float = 0.1, rgba=None, friction: float = 1.0, name: str | None = None,
                 com=(0.0, 0.0, 0.0)) -> int:
        """A rigid body from an OBJ file (collision: one convex hull per ``o`` group, so a
        file of several groups is a compound; visual: the same file; ``rgba`` None keeps its
        materials); ``com`` is the centre of mass in the file's frame (scaled with it)."""
        self._record(self.add_mesh, path, position, orientation, scale, mass, rgba, friction,
                     name, com)
        p, s = self.p, [float(scale)] * 3
        col = p.createCollisionShape(self.pb.GEOM_MESH, fileName=str(path), meshScale=s)
        vis_kw = {} if rgba is None else {"rgbaColor": list(rgba)}
        vis = p.createVisualShape(self.pb.GEOM_MESH, fileName=str(path), meshScale=s,
                                  **vis_kw) if self.visuals else -1
        body = p.createMultiBody(mass, col, vis, list(position), list(orientation),
                                 baseInertialFramePosition=[c * scale for c in com])
        self._dynamics(body, friction)
        return self._register(body, name)

    def _dynamics(self, body: int, friction: float) -> None:
        # a little rolling/spinning friction stops lying cylinders rolling off the table;
        # no sleeping: a body's sleep timer is not part of saveState, so a sleeping body
        # would make trials from the same restored state differ
        self.p.changeDynamics(body, -1, lateralFriction=friction, rollingFriction=2e-3,
                              spinningFriction=1e-3,
                              activationState=self.pb.ACTIVATION_STATE_DISABLE_SLEEPING)

    def remove(self, body: int) -> None:
        self._record(self.remove, body)
        self.p.removeBody(body)
        self.objects.pop(body, None)

    # ------------------------------------------------------------------ state
    def pose(self, body: int) -> np.ndarray:
        """4×4 ``T_world_body`` of the body's centre-of-mass frame."""
        pos, orn = self.p.getBasePositionAndOrientation(body)
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(orn)
        T[:3, 3] = pos
        return T

    def position(self, body: int) -> np.ndarray:
        return np.array(self.p.getBasePositionAndOrientation(body)[0])

    def aabb(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.p.getAABB(body)
        return np.array(lo), np.array(hi)

    def move_to_rest_on(self, body: int, x: float, y: float, z_bottom: float = TABLE_Z) -> None:
        """Translate a body so its AABB is centred at (x, y) with its bottom at ``z_bottom``
        (frame-agnostic: works whatever the URDF frame vs. CoM offset)."""
        lo, hi = self.aabb(body)
        pos, orn = self.p.getBasePositionAndOrientation(body)
        shift = np.array([x - (lo[0] + hi[0]) / 2, y - (lo[1] + hi[1]) / 2, z_bottom - lo[2]])
        self.p.resetBasePositionAndOrientation(body, list(np.add(pos, shift)), orn)

    def step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            self.p.stepSimulation()
        self.sim_time += n * self.time_step

    def settle(self, max_time: float = 1.5, linear_tol: float = 5e-3, angular_tol: float = 5e-2,
               check_every: int = 12, bodies=None) -> float:
        """Step until every object is at rest (or ``max_time`` s); returns the time simulated."""
        bodies = list(self.objects) if bodies is None else list(bodies)
        t = 0.0
        while t < max_time:
            self.step(check_every)
            t += check_every * self.time_step
            if all(np.linalg.norm(v) < linear_tol and np.linalg.norm(w) < angular_tol
                   for v, w in (self.p.getBaseVelocity(b) for b in bodies)):
                break
        return t

    def save_state(self) -> int:
        """Snapshot of the simulation (in memory); restore it with :meth:`restore_state`.

        The snapshot holds every body's base pose and velocity and joint states, plus the
        recipe of the bodies made since :meth:`reset`.
        """
        p = self.p
        bodies = []
        for i in range(p.getNumBodies()):
            b = p.getBodyUniqueId(i)
            pos, orn = p.getBasePositionAndOrientation(b)
            lin, ang = p.getBaseVelocity(b)
            joints = [p.getJointState(b, j)[:2] for j in range(p.getNumJoints(b))]
            bodies.append((b, pos, orn, lin, ang, joints))
        self._next_state += 1
        self._states[self._next_state] = {"recipe": list(self._recipe), "bodies": bodies,
                                          "table_rgba": self.table_rgba,
                                          "objects": dict(self.objects),
                                          "hooks": [(h, h[0]()) for h in self._hooks]}
        return self._next_state

    def restore_state(self, state: int) -> None:
        """Restore a :meth:`save_state` snapshot exactly: the world is rebuilt from scratch
        (reset, the recorded creation calls replayed — bodies get the same ids) and every
        body's pose, velocity and joint state set from the snapshot (≈ 5–10 ms).

        Why not pybullet's ``saveState``/``restoreState``: it leaves solver caches behind —
        contact data of compound (multi-convex) shapes (bullet3 issue #4387) and the
        warm-start impulses of motors and constraints — so trials from "the same" restored
        state depend on what ran before.  A rebuilt world has no history: trials from it are
        bit-identical, which the oracle and the label verification rely on.
        """
        snap = self._states[state]
        self._replaying = True
        try:
            self.reset(snap["table_rgba"])
            for fn, args, kwargs in snap["recipe"]:
                fn(*args, **kwargs)
        finally:
            self._replaying = False
        self._recipe = list(snap["recipe"])
        p = self.p
        for b, pos, orn, lin, ang, joints in snap["bodies"]:
            p.resetBasePositionAndOrientation(b, pos, orn)
            p.resetBaseVelocity(b, lin, ang)
            for j, (q, qd) in enumerate(joints):
                p.resetJointState(b, j, q, qd)
        self.objects = dict(snap["objects"])
        self._hooks = [h for h, _ in snap["hooks"]]
        for (_, set_state), value in snap["hooks"]:
            set_state(value)

    def remove_state(self, state: int) -> None:
        self._states.pop(state, None)

    def contacts(self, a: int, b: int | None = None, link_a: int | None = None) -> list:
        """Contact points of body ``a`` (optionally link ``link_a``) with ``b`` (any if None)."""
        kw = {"bodyA": a}
        if b is not None:
            kw["bodyB"] = b
        if link_a is not None:
            kw["linkIndexA"] = link_a
        return self.p.getContactPoints(**kw)
