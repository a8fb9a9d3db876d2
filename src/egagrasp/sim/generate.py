"""Simulated grasp datasets in Jacquard's format, every grasp verified by a simulated trial.

Layout on disk (read by :class:`egagrasp.data.FolderDataset`)::

    OUT/<folder>/<scene>_<tag>_RGB.png            colour image (materials applied)
    OUT/<folder>/<scene>_<tag>_perfect_depth.png   uint16 z-depth in 0.1 mm (simulator truth)
    OUT/<folder>/<scene>_<tag>_stereo_depth.png    uint16 0.1 mm, stereo camera model, 0 = hole
    OUT/<folder>/<scene>_<tag>_mask.png            object mask (255 = object)
    OUT/<folder>/<scene>_<tag>_seg.png             per-object index (k = objects[k-1] in json)
    OUT/<folder>/<scene>_<tag>_grasps.txt          x;y;θ;w;h lines (CRLF), only if any grasp
    OUT/<folder>/<scene>_<tag>_scene.json          plan, objects, camera, stats — written LAST

``isolated`` scenes: ``<folder>`` = ``<tag>`` = the object id (``urdf_123``, ``box_045``), so the
dataset's object id is the object and object-wise splits work as in Jacquard; scenes of other
layouts: ``<folder>`` = ``<layout>_<scene>``, ``<tag>`` = the layout (object-wise separation
then comes from generating with ``--objects train`` and ``--objects test``).

A scene is done when its ``_scene.json`` exists (every file is written atomically, that one
last), so an interrupted run resumes where it stopped.  Each label line is a candidate from
:func:`~.policies.sample_candidates` that, simulated from the saved physics state with the
perfect depth, put its target object in the bin.
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from egagrasp.data.frames import encode_depth_png, encode_png
from egagrasp.fileio import atomic_write_bytes
from egagrasp.grasp import geometry

from .scenes import KINDS, plan_scene

SUFFIXES = ("_RGB.png", "_perfect_depth.png", "_stereo_depth.png", "_mask.png", "_seg.png",
            "_grasps.txt", "_camera.json", "_scene.json")

#: metres per unit of the 16-bit depth PNGs: 0.1 mm steps up to 6.55 m (the simulated
#: cameras see at most 4 m), a rounding error of at most 0.05 mm — far below the stereo
#: model's noise (about 1 mm at 0.5 m) — in about a quarter of a float32 TIFF's bytes
DEPTH_SCALE = 1e-4

#: most images per scene (``--views``)
MAX_VIEWS = 16

#: a grasp projected into another view is kept only where that view sees its centre: the
#: pixel shows the grasp's object and the surface deprojected there is within this distance
#: (m) of the grasp centre — otherwise something else is in front of it
VISIBLE_TOLERANCE_M = 0.005


@dataclass(frozen=True)
class GenerateConfig:
    """What to generate (see ``egagrasp sim generate --help``)."""

    scenes: int = 10
    layout: str = "isolated"
    objects: str = "train"
    seed: int = 0
    candidates: int = 48
    size: int = 224
    materials: tuple[str, ...] = ("opaque",)
    n_objects: int | None = None
    approach: str = "vertical"
    tilt_deg: float = 0.0
    #: the fixed camera's distance from the table centre (m)
    distance_m: float = 0.8
    renderer: str = "auto"
    #: ``fixed`` = the one camera above the table (``size``, ``tilt_deg``, ``distance_m``); ``random`` = domain
    #: randomisation per scene (:mod:`.domain`: camera, view, light, textures, sensor)
    domain: str = "fixed"
    #: object kinds scenes draw from (:data:`.scenes.KINDS`, :data:`.scenes.EVERYDAY_KINDS`)
    kinds: tuple[str, ...] = KINDS
    #: images rendered per scene (``random`` domain only): view 0 as before, views 1… with
    #: their own camera, light, colours, textures and sensor; the scene's verified grasps
    #: are projected into every view where they are visible (:func:`project_grasps`)
    views: int = 1

    def __post_init__(self) -> None:
        from .camera import check_distance

        check_distance(self.distance_m)
        if self.domain not in ("fixed", "random"):
            raise ValueError(f"domain must be 'fixed' or 'random', got {self.domain!r}")
        if not (isinstance(self.views, int) and 1 <= self.views <= MAX_VIEWS):
            raise ValueError(f"views must be an integer in 1…{MAX_VIEWS}, got {self.views!r}")
        if self.views > 1 and self.domain != "random":
            raise ValueError("views > 1 needs domain='random' (--domain random): the fixed "
                             "camera would render the same image again")

    def plan(self, index: int):
        return plan_scene(index, self.seed, self.layout, self.objects, self.n_objects,
                          self.materials, kinds=self.kinds)


def scene_paths(root: str | os.PathLike, plan, view: int = 0) -> tuple[Path, str]:
    """(folder, file prefix) of a planned scene's image ``view`` (0 = the scene's first
    image, which also carries the ``_scene.json``; view v ≥ 1 = ``<scene>-v<v>_<tag>``).
    Every view of a scene is in the scene's folder, so object-wise splits keep them together."""
    if plan.layout == "isolated":
        folder, tag = plan.objects[0], plan.objects[0]
    else:
        folder, tag = f"{plan.layout}_{plan.name}", plan.layout
    name = plan.name if view == 0 else f"{plan.name}-v{view}"
    return Path(root) / folder, f"{name}_{tag}"


def is_done(root, plan) -> bool:
    folder, prefix = scene_paths(root, plan)
    return (folder / f"{prefix}_scene.json").is_file()


_atomic_bytes = atomic_write_bytes


# --------------------------------------------------------------------------- one scene


_WORKER: dict = {}


def _worker_sim(size: int, tilt_deg: float, renderer: str = "auto", domain: str = "fixed",
                distance_m: float = 0.8):
    """The process's World and camera (created once per worker process)."""
    key = (size, tilt_deg, distance_m, renderer, domain, os.getpid())  # a forked child never reuses a client
    if _WORKER.get("key") != key:
        from .camera import SimCamera, default_intrinsics, default_pose, wants_egl
        from .world import World

        if "world" in _WORKER and _WORKER["key"][-1] == os.getpid():
            _WORKER["world"].close()
        k = default_intrinsics(size)
        egl = wants_egl(renderer, k) and not (domain == "random" and renderer == "auto")
        _WORKER.update(key=key, world=World(egl=egl),
                       camera=SimCamera(k, default_pose(distance_m, tilt_deg), renderer=renderer))
    return _WORKER["world"], _WORKER["camera"]


def generate_scene(config: GenerateConfig, index: int, root: str | os.PathLike,
                   precheck: bool = True) -> dict:
    """Build, render, label (simulated trials) and write scene ``index``; returns its stats
    (``precheck``: see :func:`label_candidates`; the labels are the same either way).

    With ``config.views`` > 1 the settled scene is rendered again from ``views - 1`` other
    randomised cameras before the trials; the candidates come from view 0 and every verified
    grasp is projected into each other view where that view sees it (:func:`project_grasps`):
    one set of physics trials labels several images, as Jacquard's renders of one object do.
    """
    from .gripper import Gripper
    from .policies import sample_candidates
    from .scenes import build_scene

    t0, c0 = time.perf_counter(), time.process_time()
    plan = config.plan(index)
    world, camera = _worker_sim(config.size, config.tilt_deg, config.renderer, config.domain,
                                config.distance_m)
    scene = build_scene(world, plan)
    gripper = Gripper(world)
    domain = None
    views = []  # (frame, domain) of views 1…
    if config.domain == "random":
        # EGL's shadow maps keep state from the scene rendered before (up to 17/255 grey
        # levels apart): randomised scenes render with TinyRenderer so a resumed or sharded
        # run writes bit-identical images
        renderer = "tiny" if config.renderer == "auto" else config.renderer
        frame, domain = _randomised_frame(world, scene, plan, renderer)
        # rendered before the trials: their restored worlds carry no visual shapes
        views = [_randomised_frame(world, scene, plan, renderer, view=v, first=domain)
                 for v in range(1, config.views)]
    else:
        frame = camera.capture(world, scene.materials, plan.rng("camera"))
    t_render = time.perf_counter()
    grasps, targets = sample_candidates(frame.seg, frame.perfect_depth, frame.intrinsics,
                                        scene.bodies, plan.rng("candidates"), config.candidates,
                                        T_world_camera=frame.T_world_camera,
                                        approach=config.approach)
    outcomes = label_candidates(world, gripper, frame, scene.bodies, grasps, targets,
                                config.approach, precheck=precheck)
    success = np.array([o == "success" for o in outcomes], dtype=bool)
    keep = [g for g, ok in zip(grasps, success, strict=True) if ok]
    reasons = Counter(outcomes)
    t_label = time.perf_counter()

    folder, prefix = scene_paths(root, plan)
    index_of = {b: k + 1 for k, b in enumerate(scene.bodies)}
    folder.mkdir(parents=True, exist_ok=True)
    _write_frame(folder / prefix, frame, index_of, np.array(keep).reshape(-1, 5))
    view_stats = []
    verified, verified_targets = np.asarray(grasps)[success], np.asarray(targets)[success]
    for v, (frame_v, domain_v) in enumerate(views, start=1):
        labels = project_grasps(verified, verified_targets, frame, frame_v, config.approach)
        _write_frame(folder / scene_paths(root, plan, v)[1], frame_v, index_of, labels)
        view_stats.append({"view": v, "grasps": int(len(labels)),
                           "camera": {"intrinsics": frame_v.intrinsics.to_dict(),
                                      "T_world_camera": frame_v.T_world_camera.tolist()},
                           "domain": domain_v.to_dict()})
    labelled_images = int(len(keep) > 0) + sum(int(vs["grasps"] > 0) for vs in view_stats)
    stats = {"scene": plan.name, "index": int(index), "grasps": len(keep),
             "candidates": int(len(grasps)), "outcomes": dict(reasons),
             "candidate_outcomes": outcomes,
             "views": 1 + len(views), "labelled_images": labelled_images,
             "labels": len(keep) + sum(vs["grasps"] for vs in view_stats),
             "s_build_render": t_render - t0, "s_label": t_label - t_render,
             "s_total": time.perf_counter() - t0,
             # this process's CPU seconds: what the scene costs on an idle core
             "cpu_s": time.process_time() - c0}
    meta = {"format": "egagrasp-sim-scene", "version": 1, **scene.to_dict(world),
            "camera": {"intrinsics": frame.intrinsics.to_dict(),
                       "T_world_camera": frame.T_world_camera.tolist()},
            "config": {k: (list(v) if isinstance(v, tuple) else v)
                       for k, v in config.__dict__.items()},
            "domain": domain.to_dict() if domain is not None else None,
            "views": view_stats,
            "stats": stats}
    for obj in meta["objects"]:
        obj["seg_index"] = index_of[obj["body"]]
    _atomic_bytes(folder / f"{prefix}_scene.json", (json.dumps(meta, indent=1) + "\n").encode())
    return stats


def _write_frame(base: Path, frame, index_of: dict, labels: np.ndarray) -> None:
    """One image's files (module doc), ``_grasps.txt`` only when ``labels`` has any."""
    seg_idx = np.zeros(frame.seg.shape, np.uint8)
    for b, k in index_of.items():
        seg_idx[frame.seg == b] = k
    _atomic_bytes(Path(f"{base}_RGB.png"), encode_png(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)))
    for kind, depth in (("perfect", frame.perfect_depth), ("stereo", frame.depth)):
        path = Path(f"{base}_{kind}_depth.png")
        _atomic_bytes(path, encode_depth_png(depth, DEPTH_SCALE, path))
    _atomic_bytes(Path(f"{base}_mask.png"), encode_png(np.where(seg_idx > 0, 255, 0).astype(np.uint8)))
    _atomic_bytes(Path(f"{base}_seg.png"), encode_png(seg_idx))
    camera_json = {**frame.intrinsics.to_dict(), "depth_scale": DEPTH_SCALE,
                   "depth_units": "_perfect/_stereo_depth.png are uint16 z-depth; metres = "
                                  "value * depth_scale; 0 = no reading"}
    _atomic_bytes(Path(f"{base}_camera.json"), (json.dumps(camera_json, indent=1) + "\n").encode())
    if len(labels):
        _atomic_bytes(Path(f"{base}_grasps.txt"), geometry.format_jacquard(labels).encode())


def project_grasps(grasps: np.ndarray, targets: np.ndarray, source, view, approach: str,
                   tolerance_m: float = VISIBLE_TOLERANCE_M) -> np.ndarray:
    """Image grasps (N, 5) of frame ``source`` → the same 3-D grasps in frame ``view``'s
    pixels, only those ``view`` sees (M ≤ N rows).

    Each grasp becomes its 3-D pose as the trial executed it (:func:`~egagrasp.camera.
    grasp_to_pose` on the source's perfect depth, ``approach``), whose centre and fingers are
    projected into ``view`` (:func:`~egagrasp.camera.pose_to_pixel`; jaw = the finger pad's
    width at the centre's depth).  Kept where, in ``view``: both fingers are inside the image,
    the centre pixel shows the grasp's ``targets`` body, and the centre deprojected with the
    view's perfect depth lies within ``tolerance_m`` of the grasp centre (visible, not
    occluded) — so the label read back from ``view`` is the grasp that was verified.
    """
    from egagrasp.camera import (
        NoDepthError,
        deproject,
        grasp_to_pose,
        invert_transform,
        pose_to_pixel,
        transform_points,
    )

    from .gripper import PAD_WIDTH

    k, h, w = view.intrinsics, view.seg.shape[0], view.seg.shape[1]
    T_view_world = invert_transform(view.T_world_camera)
    out = []
    for g, target in zip(np.asarray(grasps).reshape(-1, 5), np.asarray(targets).ravel(),
                         strict=True):
        try:
            pose = grasp_to_pose(g, source.perfect_depth, source.intrinsics,
                                 source.T_world_camera, approach=approach)
        except NoDepthError:
            continue
        z = float(transform_points(T_view_world, pose.p_base[None])[0, 2])
        if not z > 0:
            continue  # behind the camera
        gv = pose_to_pixel(pose.p_base, pose.R_base_gripper, pose.width_m, k,
                           view.T_world_camera, jaw=PAD_WIDTH * float(k.fx) / z)
        axis = geometry.opening_axis(gv[geometry.ANGLE]) * gv[geometry.OPENING] / 2
        ends = np.array([gv[:2] - axis, gv[:2] + axis])
        if not (np.all(ends >= 0) and np.all(ends[:, 0] <= w - 1)
                and np.all(ends[:, 1] <= h - 1)):
            continue
        c, r = int(round(gv[0])), int(round(gv[1]))
        if not (0 <= r < h and 0 <= c < w) or int(view.seg[r, c]) != int(target):
            continue
        zd = float(view.perfect_depth[r, c])
        if not (np.isfinite(zd) and zd > 0):
            continue
        seen = view.T_world_camera[:3, :3] @ deproject(gv[0], gv[1], zd, k) \
            + view.T_world_camera[:3, 3]
        if np.linalg.norm(seen - pose.p_base) <= tolerance_m:
            out.append(gv)
    return np.array(out, dtype=np.float64).reshape(-1, 5)


def label_candidates(world, gripper, frame, bodies, grasps, targets, approach: str,
                     precheck: bool = True) -> list[str]:
    """The outcome of each candidate's grasp trial from the settled scene: ``success`` (its
    target object in the bin), ``other_object`` or the trial's reason of failure.

    Every trial starts from the same restored state, so the outcomes do not depend on the
    order or on each other.  With ``precheck`` (the default) the approach of every candidate
    is checked first, kinematically and without a restore between them
    (:func:`~.gripper.approach_clear`): one that collides is ``collision_on_approach``
    without any physics; and the restored worlds carry no visual shapes (the same physics,
    bit for bit).  ``precheck=False`` simulates every candidate as the first generator did
    (kept to measure the two against each other: ``egagrasp bench generate``).  The world
    is left in the settled state.
    """
    from egagrasp.camera import NoDepthError, grasp_to_pose

    from .gripper import approach_clear, attempt_grasp

    outcomes: list[str] = []
    world.visuals = not precheck  # from here on only physics: restores skip visual shapes
    try:
        state = world.save_state()
        clear = [True] * len(grasps)
        if precheck:
            world.restore_state(state)
            for k, g in enumerate(grasps):
                try:
                    pose = grasp_to_pose(g, frame.perfect_depth, frame.intrinsics,
                                         frame.T_world_camera, approach=approach)
                except NoDepthError:
                    pose = None  # the trial's no_grasp: let it say so
                clear[k] = pose is None or approach_clear(world, gripper, pose)
        for g, target, ok_approach in zip(grasps, targets, clear, strict=True):
            if not ok_approach:
                outcomes.append("collision_on_approach")
                continue
            world.restore_state(state)
            res, _ = attempt_grasp(world, gripper, g, frame.perfect_depth, frame.intrinsics,
                                   frame.T_world_camera, approach, objects=bodies)
            ok = res.success and world.objects.get(int(target)) in res.picked
            outcomes.append("success" if ok else
                            (res.reason if not res.success else "other_object"))
        world.restore_state(state)  # the settled poses (recorded in _scene.json)
        world.remove_state(state)
    finally:
        world.visuals = True
    return outcomes


def _randomised_frame(world, scene, plan, renderer: str, view: int = 0, first=None):
    """Draw the scene's domain, dress the world for it, render and degrade the frame.

    ``view`` 0 draws everything and places the scenery (boards, tray rims, mats) in the
    world; view v ≥ 1 (``first`` = view 0's domain) draws its own camera, light, colours,
    textures and sensor from generators of its own and keeps view 0's scenery, which is
    part of the physical scene."""
    import dataclasses

    from egagrasp.camera import camera_pose

    from . import materials as mat
    from .camera import SimCamera
    from .domain import draw_domain, object_footprints, sensor_artefacts, texture

    tag = "" if view == 0 else f"-view{view}"
    rng = plan.rng("domain" + tag)
    centre = (np.mean([world.position(b) for b in scene.bodies], axis=0) if scene.bodies
              else np.zeros(3))
    # the scenery keeps clear of the objects' footprints
    dom = draw_domain(rng, (float(centre[0]), float(centre[1]), 0.0), len(scene.bodies),
                      footprints=object_footprints(world, scene.bodies))
    if view == 0:
        for half, pos, rgba in dom.scenery:  # static; recorded, so restored states keep them
            world.add_box(tuple(half), tuple(pos), mass=0.0, rgba=tuple(rgba), register=False)
    else:
        dom = dataclasses.replace(dom, scenery=first.scenery, scenery_kind=first.scenery_kind)
    p = world.p
    p.changeVisualShape(world.table, -1, rgbaColor=[*dom.table_rgb, 1.0])
    for b, rgb in zip(scene.bodies, dom.object_rgb, strict=False):
        for link in range(-1, p.getNumJoints(b)):
            p.changeVisualShape(b, link, rgbaColor=[*rgb, 1.0])
    k = dom.camera_intrinsics()
    cam = SimCamera(k, camera_pose(dom.distance, dom.tilt_deg, dom.azimuth_deg, dom.target),
                    far=4.0, renderer=renderer, noise=mat.StereoNoise(), light=dom.light)
    frame = cam.capture(world, scene.materials, plan.rng("camera" + tag))
    frame.rgb = texture(frame.rgb, frame.seg, dom, world.table, scene.bodies)
    frame.depth = sensor_artefacts(frame.depth, frame.rgb, k, dom.sensor, plan.rng("sensor" + tag))
    return frame, dom


def _run_one(args):
    config, index, root, precheck = args
    return generate_scene(config, index, root, precheck)


# ---------------------------------------------------------------------------- a dataset


@dataclass
class GenerateSummary:
    """What a :func:`generate` call did."""

    done: int = 0
    skipped: int = 0
    labelled: int = 0  # images with at least one verified grasp (all views of a scene)
    grasps: int = 0
    seconds: float = 0.0
    workers: int = 1
    outcomes: Counter = field(default_factory=Counter)

    @property
    def labelled_per_minute(self) -> float:
        return 60.0 * self.labelled / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict:
        return {"done": self.done, "skipped": self.skipped, "labelled": self.labelled,
                "grasps": self.grasps, "seconds": round(self.seconds, 2),
                "workers": self.workers,
                "labelled_images_per_minute": round(self.labelled_per_minute, 2),
                "outcomes": dict(self.outcomes)}


def parse_shard(shard: str | None) -> tuple[int, int]:
    """``"i/N"`` (0 ≤ i < N) → (i, N); None → (0, 1)."""
    if not shard:
        return 0, 1
    try:
        i, n = (int(s) for s in shard.split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like i/N (e.g. 0/4), got {shard!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise ValueError(f"--shard i/N needs 0 <= i < N, got {shard!r}")
    return i, n


#: the file in a generated folder that records the settings its scenes were made with
SETTINGS = "generate.json"


def settings_of(config: GenerateConfig) -> dict:
    """The settings that decide what a scene looks like (all but the number of scenes)."""
    # the default kinds and distance are left out, so folders made before they existed
    # still resume; so is the randomised domain's first version
    from .domain import DOMAIN_VERSION

    out = {k: (list(v) if isinstance(v, tuple) else v) for k, v in config.__dict__.items()
           if k != "scenes" and not (k == "kinds" and tuple(v) == KINDS)
           and not (k == "distance_m" and v == 0.8) and not (k == "views" and v == 1)}
    if config.domain == "random" and DOMAIN_VERSION != 1:
        out["domain_version"] = DOMAIN_VERSION
    return out


def check_settings(root: Path, config: GenerateConfig, force: bool = False) -> None:
    """Record ``config``'s settings in ``root`` or, when the folder already holds scenes made
    with other settings, refuse (``force`` records the new ones and goes on)."""
    path = root / SETTINGS
    mine = settings_of(config)
    if path.is_file() and not force:
        try:
            old = json.loads(path.read_text())
        except ValueError as exc:
            raise ValueError(f"{path} is not readable JSON ({exc}); pass --force to "
                             "overwrite it") from None
        diff = {k: (old.get(k), v) for k, v in mine.items() if old.get(k) != v}
        if diff:
            what = ", ".join(f"{k}: {a!r} → {b!r}" for k, (a, b) in sorted(diff.items()))
            raise ValueError(f"{root} holds scenes generated with other settings ({what}); "
                             "use another --out, or --force to mix them knowingly")
    atomic_write_bytes(path, (json.dumps(mine, indent=1, sort_keys=True) + "\n").encode())


def generate(root: str | os.PathLike, config: GenerateConfig, workers: int = 1,
             shard: str | None = None, progress: bool = True,
             force: bool = False, precheck: bool = True) -> GenerateSummary:
    """Generate ``config.scenes`` scenes (this shard's share) into ``root``, skipping done
    ones; ``workers`` processes each run their own World.  The settings are recorded in
    ``root/generate.json``; a rerun with other settings is refused unless ``force``."""
    from .world import pybullet

    pybullet()  # an install hint when it is missing; its import banner silenced
    from tqdm import tqdm

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    check_settings(root, config, force)
    i, n = parse_shard(shard)
    if shard:
        from .shards import write_shard_record

        write_shard_record(root, settings_of(config), config.scenes, i, n)
    mine = list(range(i, config.scenes, n))
    todo = [k for k in mine if not is_done(root, config.plan(k))]
    summary = GenerateSummary(skipped=len(mine) - len(todo), workers=max(int(workers), 1))
    t0 = time.perf_counter()
    bar = tqdm(total=len(todo), desc="sim generate", unit="scene", disable=not progress)

    def record(stats: dict) -> None:
        summary.done += 1
        summary.grasps += stats["grasps"]
        summary.labelled += stats.get("labelled_images", int(stats["grasps"] > 0))
        summary.outcomes.update(stats["outcomes"])
        bar.update(1)
        bar.set_postfix(grasps=summary.grasps)

    try:
        if summary.workers == 1 or len(todo) <= 1:
            for k in todo:
                record(generate_scene(config, k, root, precheck))
        else:
            import multiprocessing as mp

            # fork where there is one: no pybullet client exists in this process yet, and
            # spawn would re-import the caller's __main__ (scripts without a main guard)
            methods = mp.get_all_start_methods()
            ctx = mp.get_context("fork" if "fork" in methods else "spawn")
            with ctx.Pool(summary.workers) as pool:
                jobs = [(config, k, str(root), precheck) for k in todo]
                for stats in pool.imap_unordered(_run_one, jobs):
                    record(stats)
    finally:
        bar.close()
    summary.seconds = time.perf_counter() - t0
    return summary
