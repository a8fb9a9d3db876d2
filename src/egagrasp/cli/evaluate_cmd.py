"""``egagrasp evaluate``: rectangle-metric accuracy of a checkpoint or a published state dict."""

from __future__ import annotations

import argparse
import json
import sys


def add_parser(sub: argparse._SubParsersAction) -> None:
    from egagrasp.cli.weights_options import add_weights_arguments

    p = sub.add_parser(
        "evaluate", help="rectangle-metric accuracy of a model on Cornell/Jacquard/folder data",
        description="Evaluate an egagrasp checkpoint, or a published GR-ConvNet/GG-CNN state "
        "dict (give --model), with the rectangle metric (IoU > 0.25, angle < 30°; "
        "--iou-threshold and --angle-threshold change it).")
    p.add_argument("--dataset", required=True, choices=["cornell", "jacquard", "folder"])
    p.add_argument("--root", required=True, help="dataset folder")
    add_weights_arguments(p, backend=False)
    p.add_argument("--input-size", type=int, default=None, help="network input side (px)")
    p.add_argument("--split", default="all", choices=["all", "iw", "ow"],
                   help="all images, or the test part of an image-/object-wise split")
    p.add_argument("--fold", type=int, default=0, help="test fold of the split (0-based)")
    p.add_argument("--folds", type=int, default=10, help="number of folds (10 = 90/10 split)")
    p.add_argument("--seed", type=int, default=0, help="split seed (as in training)")
    p.add_argument("--crop", default=None, choices=["center", "gt"],
                   help="crop protocol (default: the checkpoint's; 'gt' = reference protocol)")
    p.add_argument("--depth", default="perfect", choices=["perfect", "stereo"],
                   help="Jacquard/folder depth image")
    p.add_argument("--top-k", type=int, default=1, help="grasps per image scored (top-k peaks)")
    p.add_argument("--iou-threshold", type=_thresholds, default=[0.25], metavar="T[,T…]",
                   help="correct = IoU > T with a label (default 0.25); several, e.g. "
                   "0.25,0.3,0.4,0.5, score the same predictions at each (the first is the "
                   "headline accuracy)")
    p.add_argument("--angle-threshold", type=_angle, default=30.0, metavar="DEG",
                   help="and an angle within DEG of that label's (default 30)")
    p.add_argument("--reach", type=float, default=None, metavar="M",
                   help="camera-aware models: search only the square of ±M metres of table "
                   "around the point under the image centre (default: the whole frame)")
    p.add_argument("--batch-size", type=int, default=1)
    p.add_argument("--device", default="cpu")
    p.add_argument("--cache-dir", default=None, help="decoded-sample cache folder")
    p.add_argument("--jacquard-output", default=None,
                   help="write top-1 grasps per image for Jacquard's SGT server to this file")
    p.add_argument("--save", default=None, help="write per-image results as JSON here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def _thresholds(text: str) -> list[float]:
    from egagrasp.engine.evaluate import check_thresholds

    try:
        values = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 0.25,0.5, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one threshold")
    try:
        check_thresholds(values, 30.0)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return values


def _angle(text: str) -> float:
    from egagrasp.engine.evaluate import check_thresholds

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected degrees, got {text!r}") from None
    try:
        check_thresholds((), value)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return value


def _load_model(args):
    from torch import nn

    from egagrasp.cli.weights_options import open_weights

    model = open_weights(args)  # a state dict's width and input channels come from its tensors
    if not isinstance(model, nn.Module):  # an exported .onnx: ONNX Runtime on the CPU
        if args.device != "cpu":
            raise ValueError(f"{args.weights}: an ONNX file runs on the CPU here; drop "
                             f"--device {args.device}")
        from egagrasp.engine.quantize import precision_of

        return model, (f"ONNX Runtime, {precision_of(model.path)} "
                       "(preprocessing from the file's metadata)")
    if not (getattr(model, "meta", None) or {}).get("published"):
        return model, "egagrasp checkpoint: preprocessing from its config"
    p = model.preprocessing
    return model, (f"published {model.model_config['name']} weights: evaluated with its authors' training "
                   f"preprocessing (depth - mean clipped to ±1, RGB/255 - mean, depth first, "
                   f"width scale {p.width_scale:g} px)")


def run(args) -> int:
    from egagrasp.data import open_dataset
    from egagrasp.engine.evaluate import evaluate, save_result

    model, note = _load_model(args)
    prep = model.preprocessing
    changes = {}
    if args.input_size:
        changes["input_size"] = args.input_size
    if args.crop:
        changes["crop"] = args.crop
    if changes:
        prep = prep.replace(**changes)
    kw = {"depth": args.depth} if args.dataset != "cornell" else {}
    dataset = open_dataset(args.dataset, args.root, prep=prep, augment=False,
                           cache_dir=args.cache_dir, **kw)
    indices = None
    if args.split != "all":
        from egagrasp.engine.config import TrainConfig
        from egagrasp.engine.train import split_indices

        cfg = TrainConfig(dataset=args.dataset, root=args.root, split=args.split,
                          folds=args.folds, fold=args.fold, seed=args.seed, val_fraction=0.0)
        _, _, indices = split_indices(cfg, dataset)
    workspace = None
    if args.reach is not None:
        from egagrasp.topdown import Workspace

        workspace = Workspace(reach_m=args.reach)
    result = evaluate(model, dataset, indices, preprocessing=prep, top_k=args.top_k,
                      batch_size=args.batch_size, device=args.device,
                      progress=not args.json and sys.stderr.isatty(),
                      jacquard_output=args.jacquard_output,
                      iou_threshold=args.iou_threshold[0], iou_sweep=args.iou_threshold[1:],
                      angle_threshold_deg=args.angle_threshold, workspace=workspace)
    if args.save:
        save_result(result, args.save)
    from egagrasp.grasp.metric import FEW_IMAGES, accuracy_text, wilson_interval

    out = result.to_dict()
    out.update({"ci95": list(wilson_interval(result.correct, result.total)),"note": note, "crop": prep.crop, "input_size": prep.input_size,
                "split": args.split, "fold": args.fold if args.split != "all" else None,
                "model": model.model_config["name"], "iou_threshold": args.iou_threshold[0],
                "angle_threshold_deg": args.angle_threshold})
    if result.view_warning:
        print(f"warning: {result.view_warning}", file=sys.stderr)
    if args.json:
        print(json.dumps(out))
        return 0
    skipped = sum(out["skipped"].values())
    print(f"model     {out['model']}  ({note})")
    print(f"data      {args.dataset} {args.root}  split={args.split}"
          + (f" fold={args.fold}/{args.folds}" if args.split != "all" else "")
          + f"  crop={prep.crop}  input={prep.input_size}²")
    rule = f"IoU > {args.iou_threshold[0]:g}, angle < {args.angle_threshold:g}°"
    print(f"accuracy  {accuracy_text(result.correct, result.total, digits=2)}, top-{args.top_k}"
          f" ({rule})")
    for t, c in list(result.by_iou.items())[1:]:
        print(f"  IoU > {t:<5} {accuracy_text(c, result.total, digits=2)}")
    if result.total < FEW_IMAGES:
        print(f"warning: {result.total} image(s) (fewer than {FEW_IMAGES}): this accuracy says "
              "little beyond its 95 % interval", file=sys.stderr)
    print(f"skipped   {skipped}" + (f"  {out['skipped']}" if skipped else ""))
    print(f"time      network {result.ms_network:.2f} ms/image (batch {result.batch_size}), "
          f"post-processing {result.ms_postprocess:.2f} ms/image, on {args.device}")
    if args.jacquard_output:
        print(f"wrote     {args.jacquard_output}")
    return 0
