"""Copy a training run's selected checkpoint into the package as a named default model.

    python scripts/package_weights.py RUN_DIR [--name eganet-s-sim]

Writes ``src/egagrasp/weights/<file of NAME in egagrasp.models.hub.PACKAGED>`` with the run's
weights, model config and preprocessing, and meta = the run's training record (config, selected
epoch, validation/test accuracy) plus ``packaged_name`` and ``model_card``; the local dataset
path in the config is replaced by a description, since it means nothing on another machine.
How the packaged model was trained and what it measures: docs/model-card.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from egagrasp import models
from egagrasp.models.hub import PACKAGED, weights_dir


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", help="training run folder (has best.pt and results.json)")
    p.add_argument("--name", default="eganet-s-sim", choices=sorted(PACKAGED))
    p.add_argument("--data", default="egagrasp sim generate, train objects (docs/model-card.md)",
                   help="description stored in place of the local dataset path")
    args = p.parse_args(argv)
    run = Path(args.run)
    best = run / "best.pt"
    if not best.is_file():
        print(f"error: {best} not found (is {run} a finished training run?)", file=sys.stderr)
        return 2
    net = models.load(best)
    meta = dict(net.meta)
    config = dict(meta.get("config", {}))
    for key in ("root", "cache_dir", "out", "resume"):
        config.pop(key, None)
    config["data"] = args.data
    meta["config"] = config
    results = run / "results.json"
    if results.is_file():
        # the summary figures only (per-image lists and local paths stay in the run folder)
        record = json.loads(results.read_text())
        meta["results"] = {
            part: ({k: v for k, v in value.items() if not isinstance(v, (list, dict))}
                   if isinstance(value, dict) else value)
            for part, value in record.items() if part != "config"}
    meta.update(packaged_name=args.name, model_card="docs/model-card.md")
    out = weights_dir() / PACKAGED[args.name]
    models.save(net, out, meta=meta)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB) from {best}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
