"""``egagrasp compare``: the paper's comparison / ablation study (Tables I–III), resumable.

Thin layer over :func:`egagrasp.engine.compare.compare`; see docs/compare.md.
"""

from __future__ import annotations

import argparse

from egagrasp.cli.weights_options import parse_key_value

#: the default --models, as ``egagrasp.engine.compare.PAPER_MODELS`` (kept out of the import:
#: that module loads numpy, and ``egagrasp --help`` loads every command module)
PAPER_MODELS_HELP = "eganet,unet,se-unet,eganet-nores,ggcnn2,grconvnet,se-resunet"


def _model_option(text: str) -> tuple[str, str, object]:
    """``NAME:key=value`` → (model name, option, value)."""
    name, sep, rest = text.partition(":")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected NAME:key=value (e.g. eganet:base_channels=16),"
                                         f" got {text!r}")
    key, value = parse_key_value(rest)
    return name.strip(), key, value


def _names(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare", help="train and score several models with identical settings (Tables I-III)",
        description="For every split type and fold, train every model from one set of options "
                    "(only the model differs), score each on its test fold and write "
                    "OUT/results.md and OUT/results.json. Rerun the same command to continue "
                    "an interrupted study. See docs/compare.md.")
    p.add_argument("--models", type=_names, default=None,
                   help=f"comma-separated model names (default: {PAPER_MODELS_HELP})")
    p.add_argument("--dataset", default="cornell", help="cornell, jacquard or folder")
    p.add_argument("--root", required=True, help="dataset folder")
    p.add_argument("--splits", type=_names, default=["iw", "ow"],
                   help="iw (image-wise) and/or ow (object-wise), comma-separated")
    p.add_argument("--folds", type=int, default=10,
                   help="k of the k-fold split; every fold is trained and tested (default 10: "
                        "the paper's 90%% / 10%%)")
    p.add_argument("--epochs", type=int, help="epochs per run (default 50)")
    p.add_argument("--input-size", type=int, help="network input side in px (default 224)")
    p.add_argument("--batch-size", type=int, help="batch size (default 8, the paper's)")
    p.add_argument("--lr", type=float, help="learning rate (default 1e-4, Adam)")
    p.add_argument("--crop", choices=("center", "gt"), help="crop protocol (default center)")
    p.add_argument("--seed", type=int, help="seed of splits, initialisation and augmentation")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), help="default auto")
    p.add_argument("--workers", type=int, dest="num_workers",
                   help="data-loader workers per run (default: cores, at most 4)")
    p.add_argument("--cache-dir", help="decoded-sample cache folder")
    p.add_argument("--model-option", action="append", type=_model_option, default=[],
                   metavar="NAME:KEY=VALUE",
                   help="constructor option of one model, e.g. eganet:base_channels=16 "
                        "(repeatable)")
    p.add_argument("--dataset-option", action="append", type=parse_key_value, default=[],
                   metavar="KEY=VALUE", help="option passed to open_dataset (repeatable)")
    p.add_argument("--config", help="YAML/TOML training options used as the template")
    p.add_argument("--set", action="append", type=parse_key_value, default=[], metavar="KEY=VALUE",
                   help="any other training option, e.g. --set val_fraction=0.2 (repeatable)")
    p.add_argument("--figures", action="store_true",
                   help="also draw side-by-side panels (Figures 10-11) of a few test images")
    p.add_argument("--figure-images", type=int, default=3,
                   help="test images per split drawn with --figures (default 3)")
    p.add_argument("--progress", action="store_true",
                   help="show the trainer's progress bars (its per-epoch lines go to stderr)")
    p.add_argument("--out", required=True, help="study folder (results.md, run folders)")
    p.set_defaults(func=run)


DIRECT = ("dataset", "root", "folds", "epochs", "input_size", "batch_size", "lr", "crop",
          "seed", "device", "num_workers", "cache_dir")


def template_from_args(args: argparse.Namespace):
    """The :class:`TrainConfig` template and the per-model options the options describe."""
    from egagrasp.engine.config import TrainConfig, read_config_file

    base = read_config_file(args.config) if args.config else {}
    overrides = {k: getattr(args, k) for k in DIRECT}
    overrides.update(dict(args.set))
    if args.dataset_option:
        overrides["dataset_options"] = dict(args.dataset_option)
    overrides.setdefault("tensorboard", False)  # a study makes dozens of runs
    if not args.progress:
        overrides["progress"] = False
    template = TrainConfig.from_dict(base, **overrides)
    model_options: dict[str, dict] = {}
    for name, key, value in args.model_option:
        model_options.setdefault(name, {})[key] = value
    return template, model_options


def run(args: argparse.Namespace) -> int:
    import sys

    from egagrasp.engine.compare import PAPER_MODELS, compare

    template, model_options = template_from_args(args)

    def log(line: str) -> None:
        print(line, flush=True)

    # the trainer's own per-epoch lines go to stderr; stdout gets one line per finished run
    result = compare(args.models or list(PAPER_MODELS), template, args.out, splits=args.splits,
                     model_options=model_options, figures=args.figures,
                     figure_images=args.figure_images, log=log)
    print()
    print(result.results_md.read_text(), end="")
    print(f"\nwrote {result.results_md} and {result.results_json}")
    for path in result.figures:
        print(f"figure: {path}")
    if result.interrupted:
        print(f"interrupted: rerun the same command to continue the study in {args.out}",
              file=sys.stderr)
        return 130
    return 0
