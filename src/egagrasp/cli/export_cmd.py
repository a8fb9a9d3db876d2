"""``egagrasp export``: a checkpoint (or published state dict) → ONNX with dynamic batch."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    from egagrasp.cli.weights_options import add_weights_arguments

    p = sub.add_parser("export", help="export a model to ONNX (dynamic batch, opset 17)")
    add_weights_arguments(p, backend=False)
    p.add_argument("--format", default="onnx", choices=["onnx"])
    p.add_argument("--opset", type=int, default=None, help="ONNX opset (default 17)")
    p.add_argument("--input-size", type=int, default=None, help="traced input side (px)")
    p.add_argument("--out", required=True, help="output .onnx file")
    p.add_argument("--no-check", action="store_true",
                   help="skip comparing ONNX Runtime outputs with PyTorch's")
    p.add_argument("--precision", choices=("fp32", "int8"), default="fp32",
                   help="int8: static quantisation with ONNX Runtime, calibrated on the "
                        "frames of --calibrate (docs/benchmarks.md, 'INT8')")
    p.add_argument("--calibrate", metavar="DIR",
                   help="with --precision int8: a frame folder to calibrate on (e.g. from "
                        "egagrasp sim generate; not the frames you will measure on)")
    p.add_argument("--calibrate-dataset", choices=("folder", "cornell", "jacquard"),
                   default="folder", help="what --calibrate holds (default: a frame folder)")
    p.add_argument("--calibrate-frames", type=int, default=32, metavar="N",
                   help="how many of its frames (spread over the folder; default 32)")
    p.add_argument("--calibration-method", choices=("minmax", "percentile", "entropy"),
                   default="minmax", help="activation ranges (default minmax)")
    p.set_defaults(func=run)


def run(args) -> int:
    import torch

    from egagrasp.cli.weights_options import open_weights
    from egagrasp.models.export import OPSET, OnnxGraspModel, export_onnx

    if args.precision == "int8" and not args.calibrate:
        raise ValueError("--precision int8 needs --calibrate DIR (frames to calibrate on)")
    if args.calibrate and args.precision != "int8":
        raise ValueError("--calibrate goes with --precision int8")
    model = open_weights(args, backend="torch")
    if not isinstance(model, torch.nn.Module):
        raise ValueError(f"{args.weights} is already an ONNX model")
    if args.precision == "int8":
        return _int8(args, model)
    path = export_onnx(model, args.out, input_size=args.input_size, opset=args.opset or OPSET)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, opset {args.opset or OPSET}, "
          f"model {model.model_config['name']}, dynamic batch)")
    if not args.no_check:
        size = args.input_size or model.preprocessing.input_size
        x = torch.randn(2, model.model_config["in_channels"], size, size)
        with torch.inference_mode():
            ref = model.eval()(x)
        got = OnnxGraspModel(path)(x)
        err = max(float((a - b).abs().max()) for a, b in zip(ref, got, strict=True))
        print(f"check: max |onnxruntime - pytorch| = {err:.2e} over a batch of 2")
        if err > 1e-4:
            raise ValueError(f"exported model differs from PyTorch by {err:.2e} (> 1e-4)")
    return 0


def _int8(args, model) -> int:
    from tqdm import tqdm

    from egagrasp.engine.quantize import quantize_model

    bar = tqdm(total=args.calibrate_frames, desc="calibrating", unit="frame")

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        path = quantize_model(model, args.out, args.calibrate, frames=args.calibrate_frames,
                              method=args.calibration_method,
                              dataset=args.calibrate_dataset, progress=progress)
    finally:
        bar.close()
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, INT8 QDQ, model "
          f"{model.model_config['name']}, calibrated on up to {args.calibrate_frames} frames "
          f"of {args.calibrate}, {args.calibration_method})")
    return 0
