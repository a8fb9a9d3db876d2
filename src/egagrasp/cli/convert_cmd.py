"""``egagrasp convert``: a published checkpoint → a self-describing egagrasp checkpoint.

    egagrasp convert epoch_19_iou_0.98 --model grconvnet --out grconvnet.pt
    egagrasp convert ggcnn2_weights_cornell/epoch_50_cornell_statedict.pt --model ggcnn2 \\
        --out ggcnn2.pt

Reads a pickled whole model of the GR-ConvNet or GG-CNN authors (``torch.save(model)``, in
torch's legacy format like the released ``trained-models/`` files, or zip) without running it
(:mod:`egagrasp.models.pickle_import`, which checks every tensor's size against the file's
storages before making it), or a plain state dict, infers what
its tensors tell (width, input channels, GG-CNN2 layout), and writes weights + model options +
the authors' preprocessing, which every ``--weights`` then opens without ``--model``.
"""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    from egagrasp.cli.weights_options import parse_model_option

    p = sub.add_parser(
        "convert", help="published weights (pickled whole model or state dict) → egagrasp "
        "checkpoint",
        description="Convert a GR-ConvNet/GG-CNN authors' checkpoint into an egagrasp "
        "checkpoint. A pickled whole model (torch.save(model), e.g. GR-ConvNet's "
        "trained-models/.../epoch_NN_iou_0.97, torch's legacy or zip format) is read by a "
        "restricted unpickler that imports and runs nothing; anything but tensors, torch.nn "
        "layers and the known model classes is refused, and so is a tensor larger than the "
        "storage it views.")
    p.add_argument("source", metavar="WEIGHTS",
                   help="pickled whole model or plain state dict (.pt/.pth, or no extension)")
    p.add_argument("--model", default=None,
                   help="architecture (grconvnet, ggcnn, ggcnn2, ...); needed for a plain state "
                   "dict, read from the class of a pickled model")
    p.add_argument("--model-option", action="append", type=parse_model_option, default=[],
                   metavar="KEY=VALUE",
                   help="constructor option where the weights do not tell (repeatable)")
    p.add_argument("--out", required=True, help="egagrasp checkpoint to write (.pt)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from egagrasp.models.hub import convert
    from egagrasp.models.state_dicts import describe_options

    net = convert(args.source, args.out, model=args.model, **dict(args.model_option))
    cfg = net.model_config
    what = net.meta.get("pickled_class") or "plain state dict"
    options = describe_options({"in_channels": cfg["in_channels"], **cfg["options"]})
    n = sum(p.numel() for p in net.parameters())
    print(f"read      {args.source} ({what}; nothing in it was run)")
    print(f"model     {cfg['name']}  {options}  ({n:,} parameters)")
    prep = net.preprocessing
    print(f"prep      channels={prep.channels} crop={prep.crop} width_scale={prep.width_scale:g} "
          "(the authors' training preprocessing)")
    print(f"wrote     {args.out}  (use it with --weights {args.out})")
    return 0
