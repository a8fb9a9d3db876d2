"""``egagrasp train``: options → :class:`~egagrasp.engine.config.TrainConfig` → ``train()``.

Precedence: built-in defaults < ``--config FILE`` (or, with ``--resume RUN`` alone, the run's
own config.yaml) < the options given here.  Works unchanged under
``torchrun --nproc-per-node N -m egagrasp train ...``.
"""

from __future__ import annotations

import argparse
import os

from egagrasp.cli.weights_options import parse_key_value


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train", help="train a grasp network (resumable; torchrun for several GPUs/nodes)",
        description="Train a grasp network with k-fold test split, validation-based model "
                    "selection and a final test. See docs/training.md.")
    g = p.add_argument_group("data")
    g.add_argument("--dataset", help="dataset kind: cornell, jacquard or folder")
    g.add_argument("--root", help="dataset folder")
    g.add_argument("--split", choices=("iw", "ow"), help="image-wise or object-wise split")
    g.add_argument("--folds", type=int, help="k of the k-fold split (default 10: 90/10)")
    g.add_argument("--fold", type=int, help="fold used as the test split (0..k-1)")
    g.add_argument("--val-fraction", type=float,
                   help="share of the training part held out for model selection (default 0.1)")
    g.add_argument("--input-size", type=int, help="network input side in px (default 224)")
    g.add_argument("--crop", choices=("center", "gt"), help="crop protocol (default center)")
    aug = g.add_mutually_exclusive_group()
    aug.add_argument("--augment", dest="augment", action="store_true", default=None,
                     help="augment (default: on for cornell only)")
    aug.add_argument("--no-augment", dest="augment", action="store_false")
    g.add_argument("--cache-dir", help="decoded-sample cache folder")
    g.add_argument("--dataset-option", action="append", type=parse_key_value, default=[],
                   metavar="KEY=VALUE", help="option passed to open_dataset (repeatable)")
    g = p.add_argument_group("model and optimisation")
    g.add_argument("--model", help="model name (egagrasp models lists them)")
    g.add_argument("--model-option", action="append", type=parse_key_value, default=[],
                   metavar="KEY=VALUE", help="model constructor option, e.g. base_channels=16")
    g.add_argument("--epochs", type=int)
    g.add_argument("--batch-size", type=int, help="global batch size (default 8)")
    g.add_argument("--lr", type=float,
                   help="learning rate (default 1e-4, Adam; with --init 1e-3, or 1e-4 on "
                        "fewer than 20 training frames)")
    g.add_argument("--scheduler", choices=("none", "cosine", "step"))
    g = p.add_argument_group("fine-tuning (docs/training.md: 10–50 frames of your own camera)")
    g.add_argument("--init", metavar="WEIGHTS",
                   help="start from these weights (a checkpoint or a packaged name such as "
                        "ggcnn2-dr) with their model, preprocessing and loss weights; "
                        "options not given take the few-shot defaults (lr 1e-3, or 1e-4 "
                        "on fewer than 20 training frames; 30 epochs, cosine, augment, "
                        "half the crops anywhere in the view, image-wise split, no "
                        "validation split)")
    g.add_argument("--freeze-encoder-epochs", type=int, metavar="N",
                   help="keep the encoder (the layers before the first upsampling) fixed for "
                        "the first N epochs")
    g.add_argument("--cross-validate", type=int, metavar="K", default=None,
                   help="k-fold cross-validation over frames: one fine-tune per fold, every "
                        "held-out frame scored before and after (pooled, with 95 %% "
                        "intervals; OUT/cv.json); needs --init")
    g.add_argument("--final", action="store_true",
                   help="with --cross-validate: then train on every frame (OUT/final/best.pt)")
    g.add_argument("--train-frames", type=int, metavar="N",
                   help="with --cross-validate: train each fold on N frames of its training "
                        "part only (the same held-out frames; for learning curves)")
    g.add_argument("--score-train", action="store_true",
                   help="with --cross-validate: also score each fold's own training frames "
                        "before and after (does the fine-tune learn what it was tuned on?)")
    g.add_argument("--crop-anywhere", type=float, metavar="P",
                   help="share of the training crops of a camera-aware model centred anywhere "
                        "in the view instead of on a label (few-shot default "
                        "0.5: the rest of a real frame, where the search also runs)")
    g.add_argument("--replay", metavar="DIR",
                   help="a folder of simulated frames (e.g. egagrasp sim generate --objects "
                        "train) replayed with the real ones, against forgetting: "
                        "recommended below 20 frames (docs/training.md)")
    g.add_argument("--replay-frames", type=int, metavar="N",
                   help="how many of its frames train with the real ones every epoch "
                        "(default 4 per training frame)")
    g = p.add_argument_group("run")
    g.add_argument("--out", help="run folder to create (checkpoints, logs)")
    g.add_argument("--config", help="YAML or TOML file of options (see docs/training.md)")
    g.add_argument("--resume", metavar="RUN_DIR",
                   help="continue the run in RUN_DIR exactly where it stopped")
    g.add_argument("--device", choices=("auto", "cpu", "cuda"))
    g.add_argument("--amp", choices=("auto", "none", "bf16", "fp16"),
                   help="mixed precision on CUDA (default auto: bf16 where supported)")
    g.add_argument("--seed", type=int)
    g.add_argument("--workers", type=int, dest="num_workers",
                   help="data-loader workers per process (default: cores, at most 4)")
    g.add_argument("--no-progress", dest="progress", action="store_false", default=None,
                   help="no progress bar")
    g.add_argument("--no-tensorboard", dest="tensorboard", action="store_false", default=None)
    g.add_argument("--set", action="append", type=parse_key_value, default=[], metavar="KEY=VALUE",
                   help="any other config option, e.g. --set loss_angle=5 (repeatable)")
    p.set_defaults(func=run)


DIRECT = ("dataset", "root", "split", "folds", "fold", "val_fraction", "input_size", "crop",
          "augment", "cache_dir", "model", "epochs", "batch_size", "lr", "scheduler", "out",
          "device", "amp", "seed", "num_workers", "progress", "tensorboard", "init",
          "freeze_encoder_epochs", "replay", "replay_frames")


def config_from_args(args: argparse.Namespace):
    """The :class:`TrainConfig` the parsed options describe."""
    from egagrasp.engine.config import ConfigError, TrainConfig, read_config_file

    if args.config:
        base = read_config_file(args.config)
    elif args.resume:
        base = read_config_file(os.path.join(args.resume, "config.yaml"))
    else:
        base = {}
    overrides = {k: getattr(args, k) for k in DIRECT}
    overrides.update(dict(args.set))
    if args.model_option:
        overrides["model_options"] = dict(args.model_option)
    if args.dataset_option:
        overrides["dataset_options"] = dict(args.dataset_option)
    if getattr(args, "crop_anywhere", None) is not None:
        if not 0.0 <= args.crop_anywhere <= 1.0:
            raise ConfigError(f"--crop-anywhere must be in [0, 1], got {args.crop_anywhere}")
        overrides["augment_options"] = {**(overrides.get("augment_options") or {}),
                                        "crop_anywhere": args.crop_anywhere}
    if args.resume:
        overrides["resume"] = args.resume
    elif "out" not in base and args.out is None:
        raise ConfigError("--out RUN_DIR is required (the folder for checkpoints and logs)")
    cfg = TrainConfig.from_dict(base, **overrides)
    if cfg.replay is not None and cfg.init is None:
        raise ConfigError("--replay goes with --init (replayed frames keep a fine-tune from "
                          "forgetting what its starting model learnt)")
    if cfg.replay is not None and not os.path.isdir(cfg.replay):
        raise ConfigError(f"--replay {cfg.replay}: not a folder (a frame folder of simulated "
                          "frames, e.g. from egagrasp sim generate)")
    if cfg.init is not None and not args.resume:
        # the options not given take the few-shot recipe (engine.recipe: the same for
        # train(TrainConfig(init=...)) from Python)
        from egagrasp.engine.recipe import init_config, with_few_shot_lr

        wanted = cfg.model if "model" in base or overrides.get("model") is not None else None
        cfg = init_config(cfg)
        if wanted is not None and wanted != cfg.model:
            raise ConfigError(f"--init {cfg.init} is a {cfg.model}; it cannot fine-tune into "
                              f"a {wanted} (leave --model out)")
        # the learning rate follows the number of frames the fine-tune trains on (each fold
        # of a cross-validation its own: cross_validate does it for an unset lr)
        if getattr(args, "cross_validate", None) is None:
            cfg = with_few_shot_lr(cfg)
    return cfg


def run(args: argparse.Namespace) -> int:
    from egagrasp.engine.train import train

    if args.cross_validate is not None or args.final or args.train_frames is not None:
        return _cross_validate(args)
    result = train(config_from_args(args))
    if result.rank != 0:  # under torchrun only rank 0 reports
        return 130 if result.interrupted else 0
    if result.interrupted:
        print(f"stopped; continue with: egagrasp train --resume {result.run_dir}")
        return 130
    from egagrasp.grasp.metric import FEW_IMAGES, accuracy_text

    val, few = "", []
    best = next((r for r in result.history if r.get("epoch") == result.best_epoch
                 and r.get("val_total")), None)
    if best is not None:
        val = f", val accuracy {accuracy_text(best['val_correct'], best['val_total'])}"
        few += [f"val {best['val_total']}"] if best["val_total"] < FEW_IMAGES else []
    elif result.best_val_accuracy is not None:  # a resumed run whose history is elsewhere
        val = f", val accuracy {100 * result.best_val_accuracy:.1f} %"
    print(f"best: {result.best_checkpoint} (epoch {result.best_epoch}{val})")
    if result.test is not None:
        t = result.test
        print(f"test accuracy {accuracy_text(t['correct'], t['total'])}")
        few += [f"test {t['total']}"] if t["total"] < FEW_IMAGES else []
    if few:
        print(f"warning: few images ({', '.join(few)}; fewer than {FEW_IMAGES}): these "
              "accuracies say little beyond their 95 % intervals")
    return 0


def _cross_validate(args: argparse.Namespace) -> int:
    from egagrasp.engine.config import ConfigError
    from egagrasp.engine.finetune import cross_validate, summary_lines

    if args.cross_validate is None:
        raise ConfigError("--final and --train-frames go with --cross-validate K")
    if args.resume:
        raise ConfigError("rerun the same --cross-validate command to resume it (finished "
                          "folds are kept, an interrupted one continues)")
    cfg = config_from_args(args)
    if cfg.init is None:
        raise ConfigError("--cross-validate evaluates a fine-tune: give --init WEIGHTS")
    report = cross_validate(cfg, args.cross_validate, final=args.final,
                            train_frames=args.train_frames, score_train=args.score_train)
    if report.get("interrupted"):
        print(f"stopped after {report['folds_done']} fold(s); rerun the same command to "
              "continue")
        return 130
    print("\n".join(summary_lines(report)))
    print(f"report: {cfg.out}/cv.json")
    return 0
