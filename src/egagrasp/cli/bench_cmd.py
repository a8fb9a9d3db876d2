"""``egagrasp bench models|data|train|inference|camera|service|startup|label|generate``: measure and print; with
``--update-docs``, also record the table into docs/benchmarks.md."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark and print its table (--update-docs: "
                       "also record it in docs/benchmarks.md)")
    bsub = p.add_subparsers(dest="bench", metavar="WHAT", required=True)

    m = bsub.add_parser("models", help="ms per forward of every model, GFLOP/s vs matmul")
    m.add_argument("--models", default=None, help="comma-separated names (default: all)")
    m.add_argument("--input-size", type=int, default=224)
    m.add_argument("--repeats", type=int, default=20)
    _common(m)
    m.set_defaults(func=_models)

    d = bsub.add_parser("data", help="ms per training sample, per IoU pair, per post-processing")
    d.add_argument("--root", default=None,
                   help="Cornell root (default: $EGAGRASP_SAMPLES/cornell)")
    d.add_argument("--samples", type=int, default=200)
    _common(d)
    d.set_defaults(func=_data)

    t = bsub.add_parser("train", help="training images/s and data-wait share per model")
    t.add_argument("--models", default="eganet,unet,ggcnn2,grconvnet")
    t.add_argument("--root", default=None, help="Cornell root (default: samples)")
    t.add_argument("--steps", type=int, default=10)
    t.add_argument("--batch-size", type=int, default=8)
    t.add_argument("--input-size", type=int, default=224)
    t.add_argument("--device", default="auto")
    _common(t)
    t.set_defaults(func=_train)

    i = bsub.add_parser("inference", help="ms per forward: PyTorch eager vs optimized vs ONNX "
                        "Runtime, and how far ONNX Runtime's maps are from eager's")
    i.add_argument("--models", default=None, help="comma-separated names (default: eganet, "
                   "unet, ggcnn, ggcnn2, grconvnet, se-resunet, and the packaged eganet-s-sim at its "
                   "own input size)")
    i.add_argument("--input-size", type=int, default=224)
    i.add_argument("--repeats", type=int, default=20)
    _common(i)
    i.set_defaults(func=_inference)

    sv = bsub.add_parser("service", help="HTTP service: latency, 503s and peak memory for "
                         "100 concurrent requests")
    sv.add_argument("--requests", type=int, default=100, help="requests sent at once")
    sv.add_argument("--size", default="1280x720", help="frame WxH of each request")
    from egagrasp.cli.weights_options import add_weights_arguments

    add_weights_arguments(sv)
    sv.add_argument("--configs", default=None, help="MAX_PENDING:MAX_QUEUED,… (default "
                    "4:32 and REQUESTS:0, i.e. unbounded)")
    _common(sv)
    sv.set_defaults(func=_service)

    cm = bsub.add_parser("camera", help="camera-aware path on the real sample frames: ms to "
                         "build the top-down view and to predict, per camera, with the plane "
                         "fitted and kept")
    cm.add_argument("--samples", default=None,
                    help="sample data folder (default $EGAGRASP_SAMPLES or ../shared/data)")
    from egagrasp.cli.weights_options import add_weights_arguments as _weights

    _weights(cm, backend=False)
    cm.add_argument("--repeats", type=int, default=3)
    _common(cm)
    cm.set_defaults(func=_camera)

    gn = bsub.add_parser("generate", help="sim generate: labelled images per minute, today's "
                         "labelling vs the first generator's on the same scenes, and what the "
                         "approach pre-check refused")
    gn.add_argument("--scenes", type=int, default=40)
    gn.add_argument("--workers", type=int, default=2)
    gn.add_argument("--layout", choices=("isolated", "nonclutter", "clutter"),
                    default="isolated")
    gn.add_argument("--domain", choices=("fixed", "random"), default="random")
    gn.add_argument("--candidates", type=int, default=48)
    gn.add_argument("--seed", type=int, default=1234)
    gn.add_argument("--views", type=int, default=5,
                    help="a third run with this many images per scene (sim generate --views; "
                         "1 = leave it out)")
    _common(gn)
    gn.set_defaults(func=_generate)

    ft = bsub.add_parser("finetune", help="wall time of a few-shot fine-tune (train --init) "
                         "on N frames of a folder dataset")
    ft.add_argument("--root", required=True, help="folder dataset with ≥ N labelled frames")
    ft.add_argument("--frames", type=int, default=30, help="frames to fine-tune on (30)")
    ft.add_argument("--init", default="ggcnn2-dr",
                    help="starting weights, as train --init (default ggcnn2-dr)")
    ft.add_argument("--epochs", type=int, default=None,
                    help="epochs (default: the few-shot default)")
    ft.add_argument("--depth", default=None, help="folder depth: perfect | stereo")
    _common(ft)
    ft.set_defaults(func=_finetune)

    lb = bsub.add_parser("label", help="labelling speed in a real headless browser: frames "
                         "per minute with suggestions, human-paced and machine-only")
    lb.add_argument("--frames-dir", default=None,
                    help="frame folder to label a copy of (default: frames made from the "
                    "samples' scenes/tabletop_rgbd)")
    lb.add_argument("--samples", default=None,
                    help="sample data folder (default $EGAGRASP_SAMPLES or ../shared/data)")
    lb.add_argument("--frames", type=int, default=10, help="frames per pass (default 10)")
    lb.add_argument("--think", type=float, default=1.5,
                    help="human think time before each key or click, s (default 1.5); a "
                    "second pass always runs with 0")
    from egagrasp.cli.weights_options import add_weights_arguments as _label_weights

    _label_weights(lb, backend=False)
    _common(lb)
    lb.set_defaults(func=_label)

    s = bsub.add_parser("startup", help="ms until `egagrasp --help` and every "
                        "`egagrasp SUB --help` exit (fresh interpreters)")
    s.add_argument("--commands", default=None,
                   help="comma-separated subcommands (default: all, and the top-level --help)")
    s.add_argument("--repeats", type=int, default=5, help="runs per command; the median is "
                   "shown (default 5)")
    _common(s)
    s.set_defaults(func=_startup)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--update-docs", action="store_true",
                   help="also write the table into --doc (its section between bench markers); "
                   "without it nothing is written")
    p.add_argument("--doc", default="docs/benchmarks.md",
                   help="markdown file --update-docs writes (default docs/benchmarks.md)")
    p.add_argument("--json", action="store_true", help="print the raw figures as JSON")


def _default_cornell(root: str | None) -> Path:
    if root:
        return Path(root)
    import os

    base = os.environ.get("EGAGRASP_SAMPLES", "../shared/data")
    return Path(base) / "cornell"


def _emit(args, name: str, rows, markdown: str) -> int:
    if args.json:
        print(json.dumps(rows, indent=1, default=float))
    else:
        print(markdown)
    if args.update_docs:
        from egagrasp.bench.report import update_section

        path = update_section(args.doc, name, markdown)
        print(f"\nrecorded in {path}")
    else:
        import sys

        print(f"\n(not recorded: --update-docs writes this table into {args.doc})",
              file=sys.stderr)
    return 0


def _models(args) -> int:
    from egagrasp.bench.models import bench_models

    names = args.models.split(",") if args.models else None
    rows, md = bench_models(names, input_size=args.input_size, repeats=args.repeats)
    return _emit(args, "models", rows, md)


def _data(args) -> int:
    from egagrasp.bench.data import bench_sample
    from egagrasp.bench.grasp_ops import bench_iou, bench_postprocess, bench_targets
    from egagrasp.bench.report import describe_machine

    sample = bench_sample(_default_cornell(args.root), n=args.samples)
    iou, post, targets = bench_iou(), bench_postprocess(), bench_targets()
    rows = {"sample": sample, "iou": iou, "postprocess": post, "targets": targets}
    ref = {"sample": 120.0, "iou": 1.4, "postprocess": 4.6}
    got = {"sample": sample["ms_per_sample"], "iou": iou["ms_per_pair"],
           "postprocess": post["ms_per_call"]}
    lines = [
        "## Data pipeline, metric and post-processing (`egagrasp bench data`)",
        "",
        f"Machine: {describe_machine()}",
        "",
        "| operation | egagrasp (median ms) | reference code (ms, REFERENCE.md §4) | speed-up |",
        "|---|---:|---:|---:|",
        f"| Cornell training sample, augmented, warm cache | {got['sample']:.3f} | 120 | "
        f"{ref['sample'] / got['sample']:.0f}x |",
        f"| rectangle-pair IoU (exact polygon; reference: rasterised) | {got['iou']:.5f} | 1.4 | "
        f"{ref['iou'] / got['iou']:.0f}x |",
        f"| post-processing of one 224² map set | {got['postprocess']:.3f} | 4.6 | "
        f"{ref['postprocess'] / got['postprocess']:.1f}x |",
        f"| training targets, {targets.get('rectangles', '?')} rectangles into 224² | "
        f"{targets['ms_per_call']:.3f} | – | – |",
    ]
    return _emit(args, "data", rows, "\n".join(lines))


def _generate(args) -> int:
    from egagrasp.bench.generate import bench_generate

    if args.scenes < 1 or args.workers < 1:
        raise ValueError(f"need --scenes ≥ 1 and --workers ≥ 1, got {args.scenes}, "
                         f"{args.workers}")
    rows, md = bench_generate(args.scenes, args.workers, args.layout, args.seed,
                              args.candidates, args.domain, views=args.views)
    return _emit(args, "generate", rows, md)


def _finetune(args) -> int:
    from egagrasp.bench.finetune import bench_finetune

    if args.frames < 1:
        raise ValueError(f"--frames must be ≥ 1, got {args.frames}")
    opts = {"depth": args.depth} if args.depth else {}
    rows, md = bench_finetune(args.root, args.frames, args.init, args.epochs, opts)
    return _emit(args, "finetune", rows, md)


def _train(args) -> int:
    from egagrasp.bench.train import bench_train

    rows, md = bench_train(args.models.split(","), dataset_root=_default_cornell(args.root),
                           steps=args.steps, batch_size=args.batch_size,
                           input_size=args.input_size, device=args.device)
    return _emit(args, "train", rows, md)


def _inference(args) -> int:
    import sys

    from egagrasp.bench.inference import bench_inference

    names = [n.strip() for n in args.models.split(",") if n.strip()] if args.models else None
    rows, md = bench_inference(names, input_size=args.input_size, repeats=args.repeats,
                               progress=lambda n: print(f"measuring {n} …", file=sys.stderr))
    return _emit(args, "inference", rows, md)


def _startup(args) -> int:
    import sys

    from egagrasp.bench.startup import bench_startup

    names = None
    if args.commands is not None:
        names = [n.strip() for n in args.commands.split(",") if n.strip()]
    rows, md = bench_startup(names, repeats=args.repeats,
                             progress=lambda r, n: print(f"run {r}/{n} done", file=sys.stderr))
    return _emit(args, "startup", rows, md)


def _camera(args) -> int:
    import os

    from egagrasp.bench.camera import bench_camera

    samples = args.samples or os.environ.get("EGAGRASP_SAMPLES") or str(
        Path(__file__).resolve().parents[3].parent / "shared" / "data")
    from egagrasp.cli.weights_options import open_weights

    rows, md = bench_camera(samples, weights=args.weights, repeats=args.repeats,
                            model=open_weights(args))
    return _emit(args, "camera", rows, md)


def _service(args) -> int:
    from egagrasp.bench.service import bench_service

    w, h = (int(v) for v in args.size.lower().split("x"))
    configs = [tuple(int(v) for v in c.split(":")) for c in args.configs.split(",")] \
        if args.configs else None
    extra: list[str] = []
    if args.model:
        extra += ["--model", args.model]
    for key, value in args.model_option:
        extra += ["--model-option", f"{key}={value}"]
    rows, md = bench_service(configs, requests=args.requests, width=w, height=h,
                             weights=args.weights, backend=args.backend,
                             serve_args=tuple(extra))
    return _emit(args, "service", rows, md)


def _label(args) -> int:
    import os
    import sys

    from egagrasp.bench.label import bench_label
    from egagrasp.cli.run_cmd import load_predictor
    from egagrasp.cli.weights_options import model_options

    if not 1 <= args.frames <= 1000 or not 0 <= args.think <= 60:
        raise ValueError(f"need 1 ≤ --frames ≤ 1000 and 0 ≤ --think ≤ 60, got {args.frames}, "
                         f"{args.think}")
    samples = args.samples or os.environ.get("EGAGRASP_SAMPLES") or str(
        Path(__file__).resolve().parents[3].parent / "shared" / "data")
    predictor = load_predictor(args.weights, args.model, model_options=model_options(args))
    rows, md = bench_label(args.frames_dir, samples, n=args.frames, think_s=args.think,
                           weights=str(args.weights), predictor=predictor,
                           progress=lambda m: print(m, file=sys.stderr))
    return _emit(args, "label", rows, md)
