"""Measure grasp models on the real sample frames as a user would (for docs/model-card.md).

    python scripts/measure_real.py WEIGHTS [WEIGHTS ...] [--samples ../shared/data] [--json OUT]

For each model: the rectangle metric (top-1) on the shared Cornell (``cornell/`` and the 40 of
``cornell-dev/``) and Jacquard samples through
``egagrasp.engine.evaluate`` (camera-aware models: the whole frame with the dataset's camera
intrinsics), and on the shared tabletop frame how many of the top-1 and top-5 grasps have
their centre on an object (``tests/data/samples/tabletop_objects_mask.png``: objects above the
fitted table, the robot mount excluded, checked by eye).  These frames are for measuring and
understanding only: nothing here trains or selects a model.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
MASK = ROOT / "tests" / "data" / "samples" / "tabletop_objects_mask.png"


def tabletop(predictor, samples: Path) -> dict:
    from egagrasp.camera import CameraIntrinsics
    from egagrasp.engine.predict import camera_kwargs, read_frame

    d = samples / "scenes" / "tabletop_rgbd"
    rgb, depth, cam = read_frame(d / "color.png", d / "depth.png", d / "camera.json")
    k = CameraIntrinsics.from_dict(cam)
    mask = cv2.imread(str(MASK), cv2.IMREAD_GRAYSCALE) > 0
    p = predictor.predict(rgb, depth, top_k=5, **camera_kwargs(predictor, k))
    on = []
    for g in p.grasps:
        c, r = int(round(g[0])), int(round(g[1]))
        on.append(bool(0 <= r < mask.shape[0] and 0 <= c < mask.shape[1] and mask[r, c]))
    return {"top1_on_object": bool(on[:1] == [True]), "top5_on_object": int(sum(on)),
            "n_grasps": len(on), "grasps": p.grasps.round(2).tolist(),
            "ms_total": round(p.ms_total, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights", nargs="+")
    ap.add_argument("--samples", default=os.environ.get("EGAGRASP_SAMPLES",
                                                        str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)

    from egagrasp import models
    from egagrasp.data import open_dataset
    from egagrasp.engine.evaluate import evaluate
    from egagrasp.engine.predict import Predictor

    samples = Path(args.samples)
    out = {}
    for w in args.weights:
        net = models.open_model(w)
        prep = net.preprocessing
        row = {}
        # cornell-dev: 40 more frames of cornell's objects — reported for every model, never
        # used to train or choose a zero-shot one (shared/data/README.md)
        for name, kind in (("cornell", "cornell"), ("jacquard", "jacquard"),
                           ("cornell-dev", "cornell")):
            if not (samples / name).is_dir():
                continue
            ds = open_dataset(kind, samples / name, prep=prep, augment=False, cache=False)
            r = evaluate(net, ds)
            row[name] = {"correct": r.correct, "total": r.total,
                         "per_image": [bool(i["correct"]) for i in r.items]}
        row["tabletop"] = tabletop(Predictor(net), samples)
        out[w] = row
        t = row["tabletop"]
        dev = row.get("cornell-dev")
        print(f"{w}: cornell {row['cornell']['correct']}/{row['cornell']['total']}"
              + (f", cornell-dev {dev['correct']}/{dev['total']}" if dev else "") + ", jacquard "
              f"{row['jacquard']['correct']}/{row['jacquard']['total']}, tabletop top-1 on "
              f"object {t['top1_on_object']}, top-5 {t['top5_on_object']}/{t['n_grasps']}",
              flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
