"""``egagrasp sim generate|manifest|benchmark``: simulated datasets and the pick-and-place benchmark.

Thin: parses options and calls :func:`egagrasp.sim.generate.generate` and
:func:`egagrasp.sim.benchmark.run_benchmark` (pybullet is imported only when a command runs).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

LAYOUTS = ("isolated", "nonclutter", "clutter")


def add_parser(sub: argparse._SubParsersAction) -> None:
    from egagrasp.cli.weights_options import add_weights_arguments

    p = sub.add_parser("sim", help="PyBullet simulation: generate verified data, benchmark grasps",
                       description="PyBullet simulation (needs pip install 'egagrasp[sim]').")
    ssub = p.add_subparsers(dest="sim", metavar="WHAT", required=True)

    g = ssub.add_parser("generate", help="write a Jacquard-format dataset of simulated scenes "
                        "whose every grasp was verified by a simulated trial")
    g.add_argument("--out", required=True, help="output folder (resumable: done scenes skip)")
    g.add_argument("--scenes", type=int, required=True, help="number of scenes in the run")
    g.add_argument("--layout", choices=LAYOUTS, default="isolated")
    g.add_argument("--objects", choices=("train", "test", "all"), default="train",
                   help="object split: test = ids ending in 0 (default train)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--workers", type=int, default=1, help="processes (one World each)")
    g.add_argument("--shard", default=None, help="i/N: only every N-th scene, from i (0-based)")
    g.add_argument("--candidates", type=int, default=48,
                   help="candidate grasps simulated per scene (default 48)")
    g.add_argument("--n-objects", type=int, default=None,
                   help="objects per scene (default: isolated 1, nonclutter 4, clutter 5)")
    _add_object_options(g)
    g.add_argument("--size", type=int, default=224, help="image side in pixels")
    g.add_argument("--tilt", type=float, default=0.0, help="camera tilt from vertical (deg)")
    g.add_argument("--distance", type=float, default=0.8,
                   help="camera distance from the table centre in m (default 0.8; e.g. 1.5 "
                        "for a camera on the ceiling)")
    g.add_argument("--force", action="store_true",
                   help="go on in a folder generated with other settings (recorded in its "
                        "generate.json), mixing the two")
    g.add_argument("--domain", choices=("fixed", "random"), default="fixed",
                   help="random = domain randomisation per scene: camera model, distance "
                        "0.3–1 m, tilt 0–60°, light, table/object colours and textures, "
                        "scenery, depth artefacts (docs/simulation.md)")
    g.add_argument("--renderer", choices=("auto", "tiny", "egl"), default="auto",
                   help="auto: TinyRenderer up to 320 px, EGL above (if it loads)")
    g.add_argument("--views", type=int, default=1,
                   help="images per scene with --domain random (default 1): each view its "
                        "own camera, light, colours and sensor; the verified grasps are "
                        "projected into every view that sees them (docs/simulation.md)")
    g.add_argument("--no-progress", action="store_true")
    g.add_argument("--json", action="store_true", help="print the summary as JSON")
    g.set_defaults(func=_generate)

    m = ssub.add_parser("manifest", help="join the folders of sim generate --shard i/N runs "
                        "into one dataset (checks they are the shards of one run)")
    m.add_argument("roots", nargs="+", help="generated folders (one per shard, or shared)")
    m.add_argument("--out", required=True,
                   help="manifest file to write (.json); train/evaluate --root MANIFEST")
    m.add_argument("--json", action="store_true", help="print the manifest as JSON")
    m.set_defaults(func=_manifest)

    b = ssub.add_parser("benchmark", help="simulated pick-and-place success of a model or a "
                        "baseline policy")
    b.add_argument("--policy", choices=("oracle", "random", "analytic"),
                   help="a baseline instead of a network")
    add_weights_arguments(b)
    b.add_argument("--layout", choices=LAYOUTS, default="isolated")
    _add_object_options(b)
    b.add_argument("--trials", type=int, default=20)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--objects", choices=("train", "test", "all"), default="test")
    b.add_argument("--n-objects", type=int, default=None)
    b.add_argument("--depth", choices=("stereo", "perfect"), default="stereo",
                   help="depth the planner and executor see (default: the stereo camera model)")
    b.add_argument("--approach", choices=("vertical", "camera"), default="vertical")
    b.add_argument("--size", type=int, default=224)
    b.add_argument("--tilt", type=float, default=0.0, help="camera tilt from vertical (deg)")
    b.add_argument("--distance", type=float, default=0.8,
                   help="camera distance from the table centre in m (default 0.8)")
    b.add_argument("--renderer", choices=("auto", "tiny", "egl"), default="auto",
                   help="auto: TinyRenderer up to 320 px, EGL above (if it loads)")
    b.add_argument("--device", default="cpu", help="torch device of the network")
    b.add_argument("--no-support-check", action="store_true",
                   help="plan even where nothing stands above the fitted support (a depth "
                        "camera barely sees glass: docs/model-card.md)")
    b.add_argument("--push", metavar="CM", default=None,
                   help="push the object nearest the planned grasp this far at the start of "
                        "the approach, e.g. 3-5 (cm, drawn per trial) or 4")
    b.add_argument("--closed-loop", action="store_true",
                   help="re-detect during the approach and follow the grasp (docs/"
                        "simulation.md, 'Closed loop')")
    b.add_argument("--loop-hz", type=float, default=20.0,
                   help="the closed loop's re-detection rate (default 20 Hz)")
    b.add_argument("--transit", type=float, default=0.5,
                   help="the approach's transit time in s (default 0.5)")
    b.add_argument("--log", default=None,
                   help="JSONL trial rows (default SAVE_DIR/trials.jsonl when --save-dir)")
    b.add_argument("--save-dir", default=None, help="keep an image per trial, grasp drawn")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--no-progress", action="store_true")
    b.set_defaults(func=_benchmark)


def _add_object_options(p: argparse.ArgumentParser) -> None:
    """``--materials`` and ``--kinds``: what the scenes of generate and benchmark are made of."""
    p.add_argument("--materials", default="opaque",
                   help="comma list drawn per object: opaque,transparent,specular")
    p.add_argument("--kinds", default="urdf,box,cyl",
                   help="comma list of object kinds: urdf,box,cyl (the default), the everyday "
                        "bottle,can,mug,bowl,fruit,tool,toy,flat,mesh, the thin objects thin, or "
                        "'everyday' / 'all'")


def _materials(text: str) -> tuple[str, ...]:
    from egagrasp.pipeline.factories import parse_materials

    return parse_materials(text)


def _kinds(text: str) -> tuple[str, ...]:
    from egagrasp.pipeline.factories import parse_kinds

    return parse_kinds(text)


def _generate(args) -> int:
    from egagrasp.sim.generate import GenerateConfig, generate

    config = GenerateConfig(scenes=args.scenes, layout=args.layout, objects=args.objects,
                            seed=args.seed, candidates=args.candidates, size=args.size,
                            materials=_materials(args.materials), n_objects=args.n_objects,
                            tilt_deg=args.tilt, distance_m=args.distance,
                            renderer=args.renderer, domain=args.domain,
                            kinds=_kinds(args.kinds), views=args.views)
    s = generate(args.out, config, workers=args.workers, shard=args.shard,
                 progress=not args.no_progress, force=args.force)
    d = s.to_dict()
    if args.json:
        print(json.dumps(d))
    else:
        print(f"{d['done']} scenes written ({d['skipped']} already done), {d['labelled']} "
              f"labelled images, {d['grasps']} verified grasps in {d['seconds']:.1f} s with "
              f"{d['workers']} worker(s): {d['labelled_images_per_minute']:.1f} labelled "
              f"images/min")
    return 0


def _manifest(args) -> int:
    from egagrasp.sim.shards import write_manifest

    doc = write_manifest(args.roots, args.out)
    if args.json:
        print(json.dumps(doc))
        return 0
    t = doc["totals"]
    for s in doc["shards"]:
        print(f"shard {s['shard']}: {s['done']}/{s['assigned']} scenes, {s['labelled']} "
              f"labelled, {s['grasps']} grasps ({s['root'] or 'missing'})")
    state = "complete" if doc["complete"] else (
        f"incomplete: {doc['scenes'] - t.get('done', 0)} scenes to go"
        + (f", shards {', '.join(doc['missing_shards'])} missing" if doc["missing_shards"]
           else ""))
    print(f"wrote {args.out}: {t.get('done', 0)} scenes, {t.get('labelled', 0)} labelled "
          f"images, {t.get('grasps', 0)} grasps in {len(doc['roots'])} folder(s); {state}")
    print(f"train with: egagrasp train --dataset folder --root {args.out} …")
    return 0


def _model_policy(args):
    """The network of --weights (default: the packaged EGA-Net), or with --model alone an
    untrained --model (timing)."""
    from egagrasp.engine.predict import Predictor
    from egagrasp.errors import CheckpointError
    from egagrasp.models import DEFAULT_WEIGHTS, open_model
    from egagrasp.sim.policies import ModelPolicy

    if args.weights == DEFAULT_WEIGHTS and args.model:
        if args.backend != "torch":
            raise ValueError("an untrained --model runs on --backend torch only")
        return ModelPolicy.from_files(None, args.model, device=args.device,
                                      require_object=not args.no_support_check)
    try:
        net = open_model(args.weights, model=args.model, backend=args.backend,
                         **dict(args.model_option))
    except CheckpointError as exc:
        if args.weights != DEFAULT_WEIGHTS:
            raise
        raise CheckpointError(f"{exc}, or --policy oracle|random|analytic for a baseline") \
            from exc
    name = (getattr(net, "model_config", None) or {}).get("name", "model")
    return ModelPolicy(Predictor(net, device=args.device), name=name,
                       require_object=not args.no_support_check)


def _push_range(text: str | None) -> tuple[float, float] | None:
    """``--push`` "3-5" / "4" (cm) → (m, m)."""
    from egagrasp.pipeline.factories import parse_push_cm

    return parse_push_cm(text)


def _benchmark(args) -> int:
    from egagrasp.models import DEFAULT_WEIGHTS
    from egagrasp.sim.benchmark import (
        BenchmarkConfig,
        format_summary,
        run_benchmark,
        summarize,
    )

    policy = None
    if args.policy is None:
        policy = _model_policy(args)
    elif args.model or args.weights != DEFAULT_WEIGHTS:
        raise ValueError("give either --policy or --weights/--model, not both")
    config = BenchmarkConfig(policy=args.policy or "model", layout=args.layout,
                             materials=_materials(args.materials), trials=args.trials,
                             seed=args.seed, objects=args.objects, n_objects=args.n_objects,
                             depth=args.depth, approach=args.approach, size=args.size,
                             tilt_deg=args.tilt, distance_m=args.distance,
                             renderer=args.renderer, kinds=_kinds(args.kinds),
                             push_m=_push_range(args.push), closed_loop=args.closed_loop,
                             loop_hz=args.loop_hz, transit_s=args.transit)
    if not (0 < args.loop_hz <= 1000 and 0 < args.transit <= 10):
        raise ValueError("--loop-hz must be in (0, 1000] and --transit in (0, 10] s")
    log = args.log or (os.path.join(args.save_dir, "trials.jsonl") if args.save_dir else None)
    rows = run_benchmark(config, policy=policy, log=log, save_dir=args.save_dir,
                         progress=not args.no_progress and not args.json)
    summary = summarize(rows)
    summary.update(materials=list(config.materials), seed=config.seed, depth=config.depth,
                   log=log)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary))
        if log:
            print(f"trial rows: {log}", file=sys.stderr)
    return 0
