"""The paper's comparison / ablation protocol (Tables I–III) as one resumable study.

For every split type (image-wise, object-wise) and every fold of a k-fold split, every model is
trained by :func:`egagrasp.engine.train.train` from **one** :class:`TrainConfig` template in
which only ``model`` / ``model_options`` differ: same data, same splits (derived from the
template's seed), same preprocessing and 4-channel RGB-D input, same optimiser, epochs, loss
weights, augmentation and seeds.  Each trained model (its selected ``best.pt``) is then scored
on that fold's test split with :func:`egagrasp.engine.evaluate.evaluate` at batch size 1 on the
study's device, which gives both the rectangle-metric accuracy and the per-image time
(network + post-processing).

Layout of the study folder ``out``::

    study.json                      the template and model options (a rerun must match them)
    <split>/<model>/fold<k>/        a training run folder (config.yaml, metrics.jsonl, best.pt,
                                    last.pt, results.json) + compare.json (its test row)
    results.md, results.json        the table (rows = models) and every per-run row
    figures/                        side-by-side panels (``figures=True``)

Resuming: a (split, model, fold) whose ``compare.json`` exists is not touched again; one with a
finished training (``results.json``) is only evaluated; an interrupted one continues through
the trainer's exact resume (``last.pt``).  Rerunning the same command therefore continues a
study, and adding models to it reuses the finished runs of the others.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from egagrasp.errors import EgaGraspError

from .config import ConfigError, TrainConfig
from .datasets import open_eval_dataset, preprocessing

__all__ = ["PAPER_MODELS", "SPLITS", "StudyResult", "compare", "load_study", "summarise",
           "write_tables"]

#: the seven networks of Tables I–III, in the paper's order of discussion
PAPER_MODELS = ("eganet", "unet", "se-unet", "eganet-nores", "ggcnn2", "grconvnet",
                "se-resunet")
SPLITS = ("iw", "ow")
SPLIT_NAMES = {"iw": "image-wise", "ow": "object-wise"}
RUN_RESULT = "compare.json"
STUDY_FILE = "study.json"
#: template options that may differ when a study is continued (they do not change results)
RUNTIME_OPTIONS = frozenset({"num_workers", "progress", "tensorboard", "cache_dir", "root",
                             "eval_batch_size", "out", "resume"})
#: options set per run by the study, not by the template
PER_RUN_OPTIONS = frozenset({"model", "model_options", "split", "fold"})


@dataclass
class StudyResult:
    """What :func:`compare` produced: the summary (as in results.json) and its files."""

    out: Path
    summary: dict[str, Any]
    results_md: Path
    results_json: Path
    interrupted: bool = False
    figures: list[Path] = field(default_factory=list)


def _atomic_write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def _study_settings(template: TrainConfig) -> dict[str, Any]:
    d = template.to_dict()
    return {k: v for k, v in d.items() if k not in PER_RUN_OPTIONS | {"out", "resume"}}


def _as_read(settings: dict[str, Any]) -> dict[str, Any]:
    """Stored study settings as a template read today would give them (options added
    since default, augmentation options moved out of ``preprocessing.extra``)."""
    try:
        cfg = TrainConfig.from_dict({k: v for k, v in settings.items()
                                     if k not in ("out", "resume")})
    except (ConfigError, TypeError):
        return settings
    return json.loads(json.dumps(_study_settings(cfg), default=str))


def _check_study(out: Path, settings: dict[str, Any], model_options: dict[str, dict]) -> None:
    """Create ``study.json``, or check that a continued study keeps its settings."""
    path = out / STUDY_FILE
    settings = json.loads(json.dumps(settings, default=str))  # compare as stored
    model_options = json.loads(json.dumps(model_options, default=str))
    if not path.is_file():
        _atomic_write(path, json.dumps({"settings": settings, "model_options": model_options},
                                       indent=1, default=str))
        return
    saved = json.loads(path.read_text())
    old = _as_read(saved.get("settings", {}))
    diffs = {k: (old.get(k), v) for k, v in settings.items()
             if k not in RUNTIME_OPTIONS and old.get(k) != v}
    old_opts = saved.get("model_options", {})
    for name, opts in model_options.items():
        if name in old_opts and old_opts[name] != opts:
            diffs[f"model_options[{name}]"] = (old_opts[name], opts)
    if diffs:
        listed = "; ".join(f"{k}: {a!r} → {b!r}" for k, (a, b) in diffs.items())
        raise ConfigError(f"{out} is a study made with other settings ({listed}); every run of "
                          "a study must share them: choose another --out, or rerun with the "
                          "original settings to continue it")
    merged = {**old_opts, **model_options}
    if merged != old_opts:
        saved["model_options"] = merged
        _atomic_write(path, json.dumps(saved, indent=1, default=str))


def run_dir(out: str | os.PathLike, split: str, model: str, fold: int) -> Path:
    """The training run folder of one (split, model, fold) of a study."""
    return Path(out) / split / model / f"fold{fold}"


class _EvalData:
    """The un-augmented evaluation dataset of the study, opened once."""

    def __init__(self, template: TrainConfig) -> None:
        self.template = template
        self._ds = None

    def get(self):
        if self._ds is None:
            self._ds = open_eval_dataset(self.template)
        return self._ds


def _train_run(cfg: TrainConfig, folder: Path) -> tuple[str, bool]:
    """Train (or resume) one run; returns (status, interrupted)."""
    from .train import train

    if (folder / "last.pt").is_file():
        result = train(cfg.replace(resume=str(folder)))
        status = "resumed"
    else:
        # a crash before the first checkpoint can leave a log line of an epoch never saved
        (folder / "metrics.jsonl").unlink(missing_ok=True)
        result = train(cfg)
        status = "trained"
    return status, bool(result.interrupted)


def _evaluate_run(folder: Path, data: _EvalData, device: str, top_k: int) -> dict[str, Any]:
    """Score ``folder/best.pt`` on the run's test split at batch 1 (accuracy + timing)."""
    from egagrasp import models
    from egagrasp.models.flops import count_parameters

    from .evaluate import evaluate
    from .predict import _optimizer

    results = json.loads((folder / "results.json").read_text())
    test = results.get("test") or {}
    indices = test.get("images")
    if not indices:
        raise EgaGraspError(f"{folder}/results.json has no test split (test images); the "
                            "study needs folds ≥ 2 and a non-empty test fold")
    model = models.load(folder / "best.pt")
    params = count_parameters(model)
    prep = model.preprocessing
    optimise = _optimizer()  # once, shared by the warm-up and the measured pass
    net = optimise(model) if optimise is not None else model
    ds = data.get()
    kw = {"preprocessing": prep, "top_k": top_k, "batch_size": 1, "device": device,
          "optimize": False}
    evaluate(net, ds, indices[:1], **kw)  # warm-up: one-off allocation / kernel choice
    res = evaluate(net, ds, indices, **kw)
    return {
        "accuracy": res.accuracy, "correct": res.correct, "total": res.total,
        "ms_network": res.ms_network, "ms_postprocess": res.ms_postprocess,
        "ms_total": res.ms_network + res.ms_postprocess, "params": int(params),
        "train_test_accuracy": test.get("accuracy"), "best_epoch": results.get("best_epoch"),
        "epochs": results.get("epochs"), "device": device,
        "items": [{"index": it["index"], "id": it["id"], "correct": it["correct"]}
                  for it in res.items],
    }


def _mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), (float(a.std(ddof=1)) if len(a) > 1 else None)


def summarise(rows: list[dict[str, Any]], models: Sequence[str], splits: Sequence[str],
              folds: int) -> dict[str, dict[str, Any]]:
    """Per model: accuracy mean/std over folds per split (fractions), parameters, mean ms."""
    out: dict[str, dict[str, Any]] = {}
    for name in models:
        mine = [r for r in rows if r["model"] == name]
        entry: dict[str, Any] = {"params": mine[0]["params"] if mine else None}
        for split in splits:
            accs = [r["accuracy"] for r in sorted(mine, key=lambda r: r["fold"])
                    if r["split"] == split]
            mean, std = _mean_std(accs)
            entry[split] = {"folds": accs, "n": len(accs), "of": folds, "mean": mean,
                            "std": std}
        for key in ("ms_network", "ms_postprocess", "ms_total"):
            entry[key] = _mean_std([r[key] for r in mine])[0]
        out[name] = entry
    return out


def _pct(mean: float | None, std: float | None, n: int, of: int) -> str:
    if mean is None:
        return "–"
    text = f"{100 * mean:.1f}"
    text += f" ± {100 * std:.1f}" if std is not None else " ± –"
    if n < of:
        text += f" ({n}/{of} folds)"
    return text


def write_tables(out: Path, summary: dict[str, Any]) -> tuple[Path, Path]:
    """Write ``results.json`` and ``results.md`` (the Tables I–III layout) of a summary."""
    s = summary["settings"]
    splits = summary["splits"]
    folds = s["folds"]
    lines = [
        f"# Comparison on {s['dataset']} ({', '.join(SPLIT_NAMES[x] for x in splits)})",
        "",
        f"Machine: {summary['machine']}; device `{summary['device']}`.",
        "",
        "Accuracy: rectangle metric (IoU > 25 % and angle difference < 30°, top-1 grasp) on "
        f"the test fold, mean ± sample std over {folds} folds (test share 1/{folds}); time: "
        "mean ms per image at batch 1 on the device above, network + post-processing.",
        "",
        "| Model | " + " | ".join(f"Accuracy {x.upper()} (%)" for x in splits)
        + " | Parameters | ms / image (network + post) |",
        "|---|" + "---:|" * len(splits) + "---:|---:|",
    ]
    for name, e in summary["models"].items():
        cells = [_pct(e[x]["mean"], e[x]["std"], e[x]["n"], e[x]["of"]) for x in splits]
        params = "–" if e["params"] is None else f"{e['params']:,}"
        ms = "–" if e["ms_total"] is None else (
            f"{e['ms_total']:.1f} ({e['ms_network']:.1f} + {e['ms_postprocess']:.1f})")
        opts = summary["model_options"].get(name)
        label = name + (" (" + ", ".join(f"{k}={v}" for k, v in opts.items()) + ")"
                        if opts else "")
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {params} | {ms} |")
    lines += ["", "## Settings (identical for every model)", ""]
    shown = ("dataset", "root", "folds", "epochs", "batch_size", "optimizer", "lr",
             "weight_decay", "scheduler", "loss_quality", "loss_angle", "loss_width",
             "input_size", "crop", "preprocessing", "augment", "val_fraction", "seed", "device",
             "amp", "top_k", "dataset_options")
    for key in shown:
        value = s.get(key)
        if key == "augment" and value is None:
            value = f"auto ({'on' if s['dataset'] == 'cornell' else 'off'} for {s['dataset']})"
        lines.append(f"- `{key}`: {value}")
    lines += [
        f"- input: {summary['input']}",
        f"- splits: {', '.join(splits)}; the folds of a split are the same for every model "
        "(derived from the seed); validation (model selection) is carved from the training "
        "part only",
        f"- runs finished: {summary['runs_done']} of {summary['runs_planned']}",
        "",
        "Per-run rows (accuracy, timing, selected epoch) are in `results.json`; each run's "
        "folder is `<split>/<model>/fold<k>/`.",
    ]
    md = _atomic_write(out / "results.md", "\n".join(lines) + "\n")
    js = _atomic_write(out / "results.json", json.dumps(summary, indent=1, default=str))
    return md, js


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "item"


def _figures(out: Path, split: str, models: Sequence[str], data: _EvalData,
             rows: list[dict[str, Any]], n_images: int) -> list[Path]:
    """Side-by-side panels (Figures 10–11) of fold 0's first test images, one column per
    model (all models of a fold share the test images)."""
    from egagrasp import models as registry
    from egagrasp.viz import plot_comparison

    from .predict import Predictor

    fold_rows = {r["model"]: r for r in rows if r["split"] == split and r["fold"] == 0}
    names = [m for m in models if m in fold_rows]
    if not names:
        return []
    ds = data.get()
    predictors = {m: Predictor(registry.load(run_dir(out, split, m, 0) / "best.pt"))
                  for m in names}
    written = []
    for item in fold_rows[names[0]]["items"][:n_images]:
        i = int(item["index"])
        raw = ds.load_raw(i)
        panels = []
        for m in names:
            p = predictors[m].predict(raw.rgb, raw.depth, top_k=1, window=ds.window(i))
            ok = next((it["correct"] for it in fold_rows[m]["items"] if it["index"] == i), None)
            mark = "" if ok is None else (" ✓" if ok else " ✗")
            panels.append((m + mark, raw.rgb, p, raw.grasps))
        path = out / "figures" / f"{split}_fold0_{_safe(str(item['id']))}.png"
        plot_comparison(panels, path, depth=raw.depth,
                        title=f"{item['id']} ({SPLIT_NAMES[split]} test, fold 0)")
        written.append(path)
    return written


def compare(models: Sequence[str], template: TrainConfig, out: str | os.PathLike, *,
            splits: Sequence[str] = SPLITS, model_options: dict[str, dict] | None = None,
            figures: bool = False, figure_images: int = 3,
            log: Callable[[str], None] | None = print) -> StudyResult:
    """Run (or continue) the comparison study of ``models`` (see the module doc).

    Args:
        models: registry names, one table row each.
        template: the training options shared by every run (its ``model``, ``model_options``,
            ``split``, ``fold``, ``out`` and ``resume`` are set per run).
        out: the study folder.
        splits: ``iw`` and/or ``ow``.
        model_options: per-model constructor options, e.g. ``{"eganet": {"base_channels": 16}}``.
        figures: also draw Figures 10–11-style panels of fold 0's first ``figure_images``
            test images (one figure per split and image).
        log: called with one line per finished (split, model, fold) (None: silent).

    Returns:
        :class:`StudyResult`; ``interrupted`` when a training run was stopped by a signal
        (rerun to continue).
    """
    from egagrasp import models as registry
    from egagrasp.machine import describe_machine

    from .distributed import resolve_device

    models = list(dict.fromkeys(models))
    known = registry.available()
    unknown = [m for m in models if m not in known]
    if not models or unknown:
        raise ConfigError(f"unknown model(s) {unknown or '(none given)'}; available: "
                          f"{', '.join(known)}")
    splits = list(dict.fromkeys(splits))
    if not splits or any(x not in SPLITS for x in splits):
        raise ConfigError(f"splits must be among {SPLITS}; got {splits}")
    model_options = {k: dict(v) for k, v in (model_options or {}).items()}
    stray = [k for k in model_options if k not in models]
    if stray:
        raise ConfigError(f"model options given for {stray}, which are not compared "
                          f"({', '.join(models)})")
    prep = preprocessing(template)
    for name in models:  # fail now, not after hours of training the models before it
        try:
            net = registry.build(name, in_channels=prep.in_channels, **model_options.get(name, {}))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"cannot build {name} with options "
                              f"{model_options.get(name, {})}: {exc}") from exc
        m, low = getattr(net, "size_multiple", 1), getattr(net, "min_size", 1)
        if template.input_size % m or template.input_size < low:
            raise ConfigError(f"{name} needs an input size that is a multiple of {m} and at "
                              f"least {low}; got {template.input_size}")
        del net
    if template.root is None:
        raise ConfigError("the study needs a dataset root (--root DIR)")
    if template.resume:
        raise ConfigError("the template must not set resume: a study resumes its runs itself")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    device = resolve_device(template.device)
    template = template.replace(out=str(out), resume=None)
    settings = _study_settings(template)
    _check_study(out, settings, {m: model_options.get(m, {}) for m in models})
    data = _EvalData(template)
    base = {
        "settings": settings, "splits": splits, "models_compared": models,
        "model_options": {m: model_options.get(m, {}) for m in models},
        "machine": describe_machine(), "device": device,
        "input": f"{prep.in_channels}-channel '{prep.channels}' for every model "
                 "(same input for all: a fair comparison; GG-CNN's reference takes depth only)",
        "runs_planned": len(splits) * template.folds * len(models),
    }
    rows: list[dict[str, Any]] = []
    interrupted = False

    def flush() -> tuple[Path, Path]:
        summary = {**base, "runs_done": len(rows),
                   "models": summarise(rows, models, splits, template.folds),
                   "runs": [{k: v for k, v in r.items() if k != "items"} for r in rows]}
        return write_tables(out, summary)

    for split in splits:
        for fold in range(template.folds):
            for name in models:
                folder = run_dir(out, split, name, fold)
                result_file = folder / RUN_RESULT
                t0 = time.perf_counter()
                status = "done"
                if result_file.is_file():
                    row = json.loads(result_file.read_text())
                else:
                    cfg = template.replace(model=name, model_options=model_options.get(name, {}),
                                           split=split, fold=fold, out=str(folder))
                    if not (folder / "results.json").is_file():
                        status, interrupted = _train_run(cfg, folder)
                        if interrupted:
                            break
                    else:
                        status = "evaluated"
                    row = {"split": split, "model": name, "fold": fold,
                           **_evaluate_run(folder, data, device, template.top_k),
                           "run_dir": str(folder)}
                    tta = row["train_test_accuracy"]
                    if tta is not None and not math.isclose(tta, row["accuracy"], abs_tol=1e-9):
                        row["note"] = (f"the trainer's batched test gave {100 * tta:.1f}%; "
                                       "batch-1 evaluation of best.pt is reported")
                    _atomic_write(result_file, json.dumps(row, indent=1))
                rows.append(row)
                flush()
                if log is not None:
                    secs = time.perf_counter() - t0
                    log(f"[{split} fold {fold + 1}/{template.folds}] {name}: accuracy "
                        f"{100 * row['accuracy']:.1f}% ({row['correct']}/{row['total']}), "
                        f"{row['ms_total']:.1f} ms/image ({status}"
                        + (f", {secs:.0f} s)" if status != "done" else ")"))
            if interrupted:
                break
        if interrupted:
            break
    md, js = flush()
    written: list[Path] = []
    if figures and not interrupted:
        for split in splits:
            written += _figures(out, split, models, data, rows, figure_images)
    summary = json.loads(js.read_text())
    return StudyResult(out, summary, md, js, interrupted, written)


def load_study(out: str | os.PathLike) -> dict[str, Any]:
    """The ``results.json`` summary of a study folder."""
    path = Path(out) / "results.json"
    if not path.is_file():
        raise EgaGraspError(f"no study results at {path}: run egagrasp compare --out {out}")
    return json.loads(path.read_text())
