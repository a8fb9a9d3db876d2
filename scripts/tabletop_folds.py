"""Fine-tuning measured on the one real tabletop frame, leaving objects out (issue 14).

The frame labelled with ``scripts/label_tabletop.py`` (one grasp per object, nine objects) is
split by object into two folds (left: x < 560 px, right: the rest).  For each fold the default
is fine-tuned (``train --init ggcnn2-dr``, few-shot defaults) on the frame with the *other*
fold's labels only, marked partial (the unlabelled objects are not taught "no grasp"); then
every held-out object is scored alone: the top-1 grasp the model finds within 1.2 openings of
the object's label centre (a workspace disk) passes when it matches that label (rectangle
metric).  The same for the packaged default, on the same objects.

    python scripts/tabletop_folds.py WORK/frames WORK/folds
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np


def score(weights: str, frame, labels: np.ndarray) -> list[bool]:
    from egagrasp.engine.predict import Predictor, camera_kwargs
    from egagrasp.grasp.metric import match_grasps
    from egagrasp.models import open_model
    from egagrasp.topdown import Workspace

    pred = Predictor(open_model(weights))
    rgb, depth, intr = frame.read()
    h, w = depth.shape
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for g in labels:
        r = 1.2 * g[3]
        disk = (xx - g[0]) ** 2 + (yy - g[1]) ** 2 <= r * r
        p = pred.predict(rgb, depth, top_k=1, **camera_kwargs(
            pred, intr, workspace=Workspace(mask=disk)))
        out.append(bool(len(p.grasps)) and match_grasps(p.grasps[:1], g[None]).success)
    return out


def fine_tune(data: Path, run: Path):
    """``egagrasp train --init ggcnn2-dr --folds 1`` on the frames in ``data``, through the
    Python API: the options not given take the few-shot recipe (egagrasp.engine.recipe),
    as on the command line; an interrupted run is resumed."""
    from egagrasp.engine.config import TrainConfig
    from egagrasp.engine.train import resume_config, train

    if (run / "last.pt").is_file():
        return train(resume_config(run))
    return train(TrainConfig(dataset="folder", root=str(data), init="ggcnn2-dr", folds=1,
                             out=str(run), progress=False, tensorboard=False))


def main(frames: str, work: str) -> int:
    from egagrasp.data.frames import find_frames

    (frame,) = find_frames(frames)
    labels = frame.read_grasps()
    left = labels[:, 0] < 560
    work_p = Path(work)
    report = {"folds": []}
    for name, train_sel in (("train-left", left), ("train-right", ~left)):
        data = work_p / name / "frames"
        if data.exists():
            shutil.rmtree(data)
        data.mkdir(parents=True)
        for f in frame.folder.iterdir():
            if f.name.startswith(frame.prefix) and not f.name.endswith(("_grasps.txt",
                                                                        "_labels.json")):
                shutil.copy2(f, data / f.name)
        shutil.copy2(frame.folder / "camera.json", data / "camera.json")
        (copy,) = find_frames(data)
        copy.write_grasps(labels[train_sel])
        copy.write_sidecar({"labels": "partial", "source": "scripts/tabletop_folds.py"})
        run = work_p / name / "run"
        if not (run / "results.json").is_file() and fine_tune(data, run).interrupted:
            print(f"{name}: stopped; rerun the same command to continue")
            return 130
        test = labels[~train_sel]
        before = score("ggcnn2-dr", frame, test)
        after = score(str(run / "best.pt"), frame, test)
        report["folds"].append({"fold": name, "test_objects": int(len(test)),
                                "before": before, "after": after})
        print(f"{name}: held-out objects {len(test)}, before {sum(before)}, after {sum(after)}")
    b = sum(sum(f["before"]) for f in report["folds"])
    a = sum(sum(f["after"]) for f in report["folds"])
    n = sum(f["test_objects"] for f in report["folds"])
    report.update(before=b, after=a, objects=n)
    (work_p / "tabletop-folds.json").write_text(json.dumps(report, indent=1) + "\n")
    print(f"pooled over {n} held-out objects: before {b}/{n}, after {a}/{n}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
