"""Issue 22's comparison from ``scripts/eganet-scale.sh``'s eval files: one row per run (the
simulated figures that choose, the real samples reported beside them), the data-size curve
as a PNG, and the rows as JSON.

    python scripts/scale_report.py WORK/runs [--png docs/eganet-scale-curve.png]
                                              [--json docs/eganet-scale-results.json]
                                              [--previous docs/eganet-scale-results.json]

A run folder ``NAME-IMAGES[-TAG]`` of ``eval-…`` is one point: model NAME trained on IMAGES
images; ``packaged-NAME`` rows are the packaged models through the same evaluation.
``--previous`` adds the rows of an earlier report's JSON whose run this folder does not hold
(runs measured in an earlier session, on a machine that is gone); a run in both is this
folder's.  The choice score is the mean of the four simulated rates (val isolated and clutter: the
rectangle metric on held-out scenes of train objects; sim isolated and clutter: grasp success
on test objects, seed 4242).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

SIM = ("val-iso", "val-clutter", "sim-isolated", "sim-clutter")


def _rate(result: dict) -> tuple[int, int]:
    if "correct" in result:
        return int(result["correct"]), int(result["total"])
    return int(result["successes"]), int(result["trials"])


def load(runs: Path) -> list[dict]:
    rows = []
    for f in sorted(runs.glob("*.eval.jsonl")):
        name = f.name[: -len(".eval.jsonl")]
        row: dict = {"run": name}
        m = re.fullmatch(r"(.+?)-(\d+)(?:-([\w-]+))?", name)
        if name.startswith("packaged-"):
            row.update(model=name[len("packaged-"):], images=None)
        elif m:
            row.update(model=m.group(1), images=int(m.group(2)), tag=m.group(3))
        else:
            row.update(model=name, images=None)
        for line in f.read_text().splitlines():
            d = json.loads(line)
            row[d["what"]] = _rate(d["result"])
        cfg = runs / name / "results.json"  # how it trained (precision, crops)
        if cfg.is_file():
            c = json.loads(cfg.read_text()).get("config", {})
            row["amp"] = c.get("amp") if c.get("amp") not in (None, "auto") else "none"
            row["crop_anywhere"] = float((c.get("augment_options") or {})
                                         .get("crop_anywhere", 0.0))
        real = runs / f"{name}.real.json"
        if real.is_file():
            r = next(iter(json.loads(real.read_text()).values()))
            for k in ("cornell", "cornell-dev", "jacquard"):
                if k in r:
                    row[k] = (r[k]["correct"], r[k]["total"])
            t = r.get("tabletop")
            if t:
                row["tabletop"] = (int(t["top1_on_object"]), t["top5_on_object"], t["n_grasps"])
        if all(k in row for k in SIM):
            row["score"] = sum(row[k][0] / row[k][1] for k in SIM) / len(SIM)
        rows.append(row)
    return rows


def merge(rows: list[dict], previous: list[dict]) -> list[dict]:
    """``rows`` plus the ``previous`` rows whose run is not among them (JSON lists back to
    tuples, as :func:`load` makes them)."""
    have = {r["run"] for r in rows}
    out = list(rows)
    for r in previous:
        if r["run"] in have:
            continue
        out.append({k: tuple(v) if isinstance(v, list) else v for k, v in r.items()})
    return out


def table(rows: list[dict]) -> str:
    def frac(v):
        return f"{v[0]}/{v[1]}" if v else "–"

    head = ("| run | images | val isolated | val clutter | sim isolated | sim clutter | "
            "**score** | Cornell 10 | cornell-dev 40 | Jacquard 5 | tabletop top-1 / top-5 |")
    out = [head, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in sorted(rows, key=lambda r: (r["model"], r["images"] or 0)):
        t = r.get("tabletop")
        score = f"**{100 * r['score']:.1f} %**" if "score" in r else "–"
        real = " | ".join(frac(r.get(k)) for k in ("cornell", "cornell-dev", "jacquard"))
        top = f"{'yes' if t[0] else 'no'}, {t[1]}/{t[2]}" if t else "–"
        out.append(f"| {r['run']} | {r['images'] or '–'} | "
                   + " | ".join(frac(r.get(k)) for k in SIM) + f" | {score} | {real} | {top} |")
    return "\n".join(out)


def series(row: dict) -> str:
    """The curve a row belongs to: its model, or ``model (variant)`` for a run whose tag says
    more than the data pool ``a`` (``a-any``: anywhere crops, ``a-bf16``: bfloat16,
    ``a-long``: 10 epochs instead of the curve's equal budget)."""
    tag = row.get("tag") or ""
    variant = tag[2:] if tag.startswith("a-") else ("" if tag in ("", "a") else tag)
    return f"{row['model']} ({variant})" if variant else row["model"]


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    curves = sorted({series(r) for r in rows if r["images"] and "score" in r})
    for name in curves:
        pts = sorted(((r["images"], r) for r in rows if series(r) == name and r["images"]
                      and "score" in r), key=lambda p: p[0])
        xs = [p[0] for p in pts]
        style = "o-" if name == pts[0][1]["model"] else "s--"  # a variant: its own marker
        axes[0].plot(xs, [100 * p[1]["score"] for p in pts], style, label=name)
        axes[1].plot(xs, [100 * p[1]["val-iso"][0] / p[1]["val-iso"][1] for p in pts], style,
                     label=name)
    for r in rows:
        if r["images"] is None and "score" in r:
            axes[0].axhline(100 * r["score"], ls=":", lw=1, color="grey")
            axes[0].text(700, 100 * r["score"] + 0.5, r["run"], fontsize=7, color="grey")
    for ax, title in zip(axes, ("choice score: mean of 4 simulated rates (%)",
                                "val isolated, rectangle metric (%)"), strict=True):
        ax.set_xscale("log")
        ax.set_xlabel("training images (12,000 samples each; 'long': 10 epochs)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()  # beside the plots: none hidden
    fig.legend(handles, labels, loc="center right", fontsize=8)
    fig.tight_layout(rect=(0, 0, 0.83, 1))
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("--png", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--previous", type=Path, default=None,
                    help="an earlier report's JSON: its runs this folder lacks are added")
    args = ap.parse_args(argv)
    rows = load(args.runs)
    if args.previous is not None:
        rows = merge(rows, json.loads(args.previous.read_text()))
    if not rows:
        print(f"error: no *.eval.jsonl in {args.runs}", file=sys.stderr)
        return 2
    print(table(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    if args.png:
        plot(rows, args.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
