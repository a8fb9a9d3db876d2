"""Factories: the predictor, cameras, robots and the simulated cell from the specs the command
line takes (``--weights``, ``--camera realsense[:SERIAL] | replay:DIR | sim``,
``--robot ur:HOST | sim | dry-run | none``, the ``--sim-*`` options).

Library code, so that every entry point — ``egagrasp run``, ``capture``, ``calibrate``,
``label``, ``serve`` and the benchmarks of :mod:`egagrasp.bench` — opens things the same way
without importing the CLI.  Only the standard library is imported here; each factory imports
what it opens.
"""

from __future__ import annotations

from typing import Any

__all__ = ["CAMERAS", "ROBOTS", "load_predictor", "open_camera", "open_robot", "open_sim_cell",
           "parse_kinds", "parse_materials", "parse_push_cm"]

CAMERAS = "realsense[:SERIAL] | replay:DIR | sim"
ROBOTS = "ur:HOST | sim | dry-run | none"


def load_predictor(weights: str, model: str | None = None, device: str = "cpu",
                   threshold: float | None = None, backend: str = "torch",
                   model_options: dict | None = None) -> Any:
    """A :class:`~egagrasp.engine.predict.Predictor` of ``weights`` (anything
    :func:`egagrasp.models.open_model` opens, with ``--model-option`` pairs as
    ``model_options``) on ``backend``."""
    from egagrasp.engine.predict import Predictor
    from egagrasp.models import open_model

    post = {} if threshold is None else {"threshold": float(threshold)}
    return Predictor(open_model(weights, model=model, backend=backend,
                                **(model_options or {})),
                     device=device, postprocess=post)


def parse_push_cm(text: str | None, option: str = "--push") -> tuple[float, float] | None:
    """``--push`` "3-5" / "4" (cm, 0–30) → (low, high) in m; None stays None."""
    if text is None:
        return None
    import math

    try:
        parts = [float(v) for v in str(text).split("-")]
    except ValueError:
        parts = []
    if len(parts) not in (1, 2) or not all(math.isfinite(v) for v in parts) or min(parts) < 0 \
            or max(parts) > 30 or parts[0] > parts[-1]:
        raise ValueError(f"{option}: give a distance in cm (0-30) or a range LO-HI, got "
                         f"{text!r}")
    return parts[0] / 100, parts[-1] / 100


def parse_materials(text: str, option: str = "--materials") -> tuple[str, ...]:
    """``"opaque,specular"`` → the materials (:data:`egagrasp.sim.scenes.MATERIALS`), or a
    ValueError naming ``option``."""
    from egagrasp.sim.scenes import MATERIALS

    mats = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in mats if m not in MATERIALS]
    if not mats or bad:
        raise ValueError(f"{option} must be a comma list of {', '.join(MATERIALS)}; "
                         f"got {text!r}")
    return mats


def parse_kinds(text: str, option: str = "--kinds") -> tuple[str, ...]:
    """``"urdf,box"``, ``"everyday"`` or ``"all"`` → object kinds
    (:data:`egagrasp.sim.scenes.ALL_KINDS`), or a ValueError naming ``option``."""
    from egagrasp.sim.scenes import ALL_KINDS, EVERYDAY_KINDS

    kinds: list[str] = []
    for k in (k.strip() for k in text.split(",") if k.strip()):
        kinds += {"everyday": EVERYDAY_KINDS, "all": ALL_KINDS}.get(k, (k,))
    bad = [k for k in kinds if k not in ALL_KINDS]
    if not kinds or bad:
        raise ValueError(f"{option} must be a comma list of {', '.join(ALL_KINDS)} (or "
                         f"'everyday', 'all'); got {text!r}")
    return tuple(dict.fromkeys(kinds))


def open_sim_cell(args: Any) -> Any:
    """The simulated cell (:class:`egagrasp.hardware.simulated.SimCell`) of the ``--sim-*``
    options: ``args`` has ``sim_layout``, ``seed``, ``sim_split``, ``sim_kinds`` (a comma
    list or None), ``sim_fresh_scenes``, ``sim_tilt``, ``sim_distance``, ``sim_n_objects``,
    ``sim_materials`` (a comma list) and optionally ``push`` (``run --push``, cm)."""
    from egagrasp.hardware.simulated import SimCell

    kinds = parse_kinds(args.sim_kinds, "--sim-kinds") if args.sim_kinds else None
    return SimCell(layout=args.sim_layout, seed=args.seed, split=args.sim_split, kinds=kinds,
                   fresh_scenes=args.sim_fresh_scenes, tilt_deg=args.sim_tilt,
                   distance_m=args.sim_distance, n_objects=args.sim_n_objects,
                   materials=parse_materials(args.sim_materials, "--sim-materials"),
                   push_m=parse_push_cm(getattr(args, "push", None)))


def _split(spec: str, kinds: tuple[str, ...], what: str) -> tuple[str, str | None]:
    kind, _, arg = spec.partition(":")
    if kind not in kinds:
        raise ValueError(f"--{what} {spec!r}: expected {CAMERAS if what == 'camera' else ROBOTS}")
    return kind, (arg or None)


def open_camera(spec: str, args: Any, cell_cfg: dict[str, Any], sim_cell: Any = None) -> Any:
    """The camera of ``--camera SPEC``: a replay folder (looping), the simulated cell's
    camera, or a RealSense (``args.resolution`` "WxH", ``args.fps``, the cell file's
    ``realsense`` section)."""
    kind, arg = _split(spec, ("realsense", "replay", "sim"), "camera")
    if kind == "replay":
        if not arg:
            raise ValueError("--camera replay:DIR needs the folder")
        from egagrasp.hardware.replay import ReplayCamera

        return ReplayCamera(arg, loop=True)
    if kind == "sim":
        from egagrasp.hardware.simulated import SimulatedCamera

        return SimulatedCamera(sim_cell)
    from egagrasp.hardware.realsense import RealSenseCamera

    try:
        w, h = (int(v) for v in args.resolution.lower().split("x"))
    except ValueError:
        raise ValueError(f"--resolution must be WxH, got {args.resolution!r}") from None
    opts = {"width": w, "height": h, "fps": args.fps, **cell_cfg.get("realsense", {})}
    return RealSenseCamera(serial=arg, **opts)


def open_robot(spec: str, args: Any, cell_cfg: dict[str, Any], limits: Any,
               sim_cell: Any = None) -> Any:
    """The robot of ``--robot SPEC`` (None for ``none``): a dry run (the cell file's
    ``loop.home``), the simulated cell's gripper, or a UR arm (the cell file's ``ur``
    section, ``args.gripper``), each checked against ``limits``."""
    kind, arg = _split(spec, ("ur", "sim", "dry-run", "none"), "robot")
    if kind == "none":
        return None
    if kind == "dry-run":
        from egagrasp.hardware.robot import DryRunRobot

        home = cell_cfg.get("loop", {}).get("home")
        if home is not None:
            from egagrasp.pipeline.cell import parse_pose

            home = parse_pose(home, "loop.home")
        return DryRunRobot(limits, home=home)
    if kind == "sim":
        from egagrasp.hardware.simulated import SimulatedRobot, sim_limits

        return SimulatedRobot(sim_cell, limits if "safety" in cell_cfg else sim_limits())
    if not arg:
        raise ValueError("--robot ur:HOST needs the controller's address")
    from egagrasp.hardware.ur import URRobot

    opts = dict(cell_cfg.get("ur", {}))
    if args.gripper:
        opts["gripper"] = args.gripper
    return URRobot(arg, limits, **opts)
