"""Rectangle-metric evaluation of a grasp network on a dataset (``egagrasp evaluate``).

Every reported accuracy of the project comes from :func:`evaluate`: training's validation and
final test, ``egagrasp compare`` and the CLI.  Network time and post-processing time are
measured separately, per image.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from egagrasp.data.guard import BadItem, SkipLog, SkipUnreadable, collate
from egagrasp.errors import DatasetError
from egagrasp.grasp.geometry import format_jacquard, transform
from egagrasp.grasp.metric import match_grasps
from egagrasp.grasp.postprocess import detect_grasps
from egagrasp.preprocessing import Preprocessing


@dataclass
class EvalResult:
    """Accuracy and timing of one evaluation; ``items`` has one row per image."""

    accuracy: float
    correct: int
    total: int
    ms_network: float
    ms_postprocess: float
    batch_size: int
    skipped: dict[str, int] = field(default_factory=dict)
    items: list[dict[str, Any]] = field(default_factory=list)
    #: images not scored because a file could not be used: index, id, reason, message
    skipped_items: list[dict[str, Any]] = field(default_factory=list)
    #: the thresholds of the sweep ("0.25", …) → correct images at that IoU (same angle limit)
    by_iou: dict[str, int] = field(default_factory=dict)
    #: camera-aware models: how many frames were seen from a camera tilted beyond the range
    #: the model was trained on (:func:`egagrasp.topdown.view_outside`), as one line; None
    #: when none was (or the range is unknown)
    view_warning: str | None = None
    #: the number of frames that ``view_warning`` counts
    views_outside: int = 0

    def to_dict(self, with_items: bool = False) -> dict[str, Any]:
        d = asdict(self)
        if not with_items:
            d.pop("items")
        return d


def _predict_batch(model: nn.Module, x: torch.Tensor, device: torch.device) -> list[np.ndarray]:
    out = model(x.to(device, non_blocking=True))
    return [t.float().cpu().numpy() for t in out]


def evaluate(
    model: nn.Module,
    dataset,
    indices: np.ndarray | list[int] | None = None,
    *,
    preprocessing: Preprocessing | None = None,
    top_k: int = 1,
    batch_size: int = 8,
    device: str | torch.device = "cpu",
    progress: bool = False,
    optimize: bool = True,
    postprocess: dict[str, Any] | None = None,
    iou_threshold: float = 0.25,
    angle_threshold_deg: float = 30.0,
    jacquard_output: str | Path | None = None,
    protocol: str = "auto",
    iou_sweep: Sequence[float] = (),
    workspace: Any = None,
) -> EvalResult:
    """Score ``model`` on ``dataset[indices]`` with the rectangle metric (top-``top_k`` peaks).

    ``preprocessing`` gives the width scale (default: the model's, else the dataset's).  The
    model is evaluated through :func:`egagrasp.models.optimize_for_inference` unless
    ``optimize=False`` (e.g. inside training, where copying each epoch is not worth it).
    ``jacquard_output`` writes the top prediction of each image, mapped back to source-image
    pixels, in the format of Jacquard's simulated-grasp-trial server (see ``_jacquard_line``).

    ``protocol``: ``crop`` scores the network on the dataset's crops (training's validation);
    ``frame`` runs the camera path a user runs — :class:`~egagrasp.engine.predict.Predictor`
    on each whole source frame with the dataset's camera intrinsics — and scores the grasps
    in source pixels against the labels as the files give them; ``auto`` = ``frame`` for
    camera-aware (``topdown``) models when ``optimize`` (outside training), else ``crop``.

    Both protocols skip a frame whose files cannot be used — unreadable, no valid depth pixel,
    implausible depth or intrinsics (:mod:`egagrasp.data.checks`) — warning once naming the
    file, and count it by reason in ``skipped`` / ``skipped_items``; an error only when no
    frame can be scored.

    ``iou_sweep``: more IoU thresholds to score the same predictions at (the angle limit
    kept), counted in ``EvalResult.by_iou``; each item records ``iou``, the best IoU of its
    grasps with a label within the angle limit (0 when none is), from which any threshold's
    count follows: correct at ``t`` ⇔ ``iou > t``.

    ``workspace``: a :class:`~egagrasp.topdown.Workspace` every frame is searched in (the
    ``frame`` protocol of a camera-aware model only), e.g. ``Workspace(reach_m=0.4)``.
    """
    from torch.utils.data import DataLoader, Subset

    device = torch.device(device)
    prep = preprocessing or getattr(model, "preprocessing", None) or getattr(dataset, "prep", None)
    if prep is None:
        raise ValueError("evaluate needs a Preprocessing (none on the model or the dataset)")
    idx = np.arange(len(dataset)) if indices is None else np.asarray(indices, dtype=int)
    if len(idx) == 0:
        raise ValueError("evaluate: no images to evaluate (empty split)")
    if protocol not in ("auto", "crop", "frame"):
        raise ValueError(f"protocol must be 'auto', 'crop' or 'frame', got {protocol!r}")
    check_thresholds((iou_threshold, *iou_sweep), angle_threshold_deg)
    frames = protocol == "frame" or (protocol == "auto" and prep.view == "topdown" and optimize)
    if workspace is not None and not (frames and prep.view == "topdown"):
        raise ValueError("a workspace restricts the whole-frame search of a camera-aware "
                         "(topdown) model: use protocol 'frame' with such a model")
    if frames:
        return _with_sweep(_evaluate_frames(
            model, dataset, idx, prep, top_k, device, progress, optimize, postprocess,
            iou_threshold, angle_threshold_deg, jacquard_output, workspace),
            iou_threshold, iou_sweep)
    net = model
    if optimize:
        from egagrasp.models import optimize_for_inference

        net = optimize_for_inference(model.eval())
    net = net.to(device).eval()
    pp = {"width_scale": prep.width_scale, "top_k": top_k, **(postprocess or {})}

    # an image whose files cannot be used is skipped, warned about (naming the file) and
    # counted by reason, never scored (see egagrasp.data.guard)
    loader = DataLoader(Subset(SkipUnreadable(dataset), idx.tolist()), batch_size=batch_size,
                        shuffle=False, num_workers=0, collate_fn=collate)
    skips = SkipLog(getattr(dataset, "item_ids", None))
    no_labels: Counter = Counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(idx), desc="evaluate", unit="img")
    t_net = t_post = 0.0
    correct = 0
    items: list[dict[str, Any]] = []
    jac_lines: list[str] = []
    warm = True
    with torch.inference_mode():
        for batch in loader:
            skips.add(batch.pop("skipped"))
            if "x" not in batch:  # every image of this batch was skipped
                if bar is not None:
                    bar.update(batch_size)
                continue
            if warm:  # one untimed forward: the first call pays allocation / kernel selection
                _predict_batch(net, batch["x"][:1], device)
                warm = False
            t0 = time.perf_counter()
            q, c, s, w = _predict_batch(net, batch["x"], device)
            if device.type == "cuda":
                torch.cuda.synchronize()
            t1 = time.perf_counter()
            t_net += t1 - t0
            for j, i in enumerate(batch["index"].tolist()):
                t2 = time.perf_counter()
                det = detect_grasps(q[j, 0], c[j, 0], s[j, 0], w[j, 0], **pp)
                t_post += time.perf_counter() - t2
                gts = dataset.ground_truth(i)
                if len(gts) == 0:  # nothing to score against: skipped, not counted as wrong
                    no_labels["image_without_grasps"] += 1
                    continue
                ok, iou = score_grasps(det.grasps, gts, iou_threshold, angle_threshold_deg)
                correct += ok
                items.append({"index": int(i), "id": dataset.item_ids[i], "correct": ok,
                              "iou": iou, "grasps": det.grasps.tolist(),
                              "scores": det.scores.tolist()})
                if jacquard_output is not None and len(det.grasps):
                    jac_lines.append(_jacquard_line(dataset, i, det.grasps))
            if bar is not None:
                bar.update(len(batch["index"]))
                bar.set_postfix(acc=f"{correct / max(len(items), 1):.3f}")
    if bar is not None:
        bar.close()
    n = len(items)
    if n == 0:
        why = "; ".join(r["message"] for r in skips.rows()[:3]) or "no image has a label"
        raise DatasetError(f"evaluate: none of the {len(idx)} images could be scored ({why})")
    if jacquard_output is not None:
        path = Path(jacquard_output)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(jac_lines))
    return _with_sweep(EvalResult(
        accuracy=correct / n, correct=int(correct), total=n,
        ms_network=1000 * t_net / n, ms_postprocess=1000 * t_post / n, batch_size=batch_size,
        skipped=dict(Counter(getattr(dataset, "skipped", {}) or {}) + skips.counts()
                     + no_labels),
        items=items, skipped_items=skips.rows(),
    ), iou_threshold, iou_sweep)


def _evaluate_frames(model, dataset, idx, prep, top_k, device, progress, optimize, postprocess,
                     iou_threshold, angle_threshold_deg, jacquard_output, workspace=None
                     ) -> EvalResult:
    """The ``frame`` protocol of :func:`evaluate` (one whole frame at a time)."""
    from egagrasp.engine.predict import Predictor

    predictor = Predictor(model, device=device, postprocess=postprocess,
                          preprocessing=prep, optimize=optimize)
    predictor.warmup()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(idx), desc="evaluate", unit="img")
    from egagrasp.topdown import view_outside

    correct, items, jac_lines = 0, [], []
    t_net = t_post = t_pre = 0.0
    outside = 0
    # as in the crop protocol: a frame whose files cannot be used (unreadable, no valid depth
    # pixel, implausible depth or intrinsics: egagrasp.data.checks) is skipped, warned about
    # once naming the file and counted by reason, never scored
    skips = SkipLog(getattr(dataset, "item_ids", None))
    no_labels: Counter = Counter()
    for i in idx.tolist():
        try:
            raw = dataset.load_raw(i)
            camera = _camera(dataset, i, raw) if prep.view == "topdown" else None
        except (DatasetError, OSError) as exc:
            skips.add([BadItem(int(i), getattr(exc, "reason", "unreadable_file"), str(exc))])
            if bar is not None:
                bar.update(1)
            continue
        if len(raw.grasps) == 0:  # nothing to score against: skipped, not counted as wrong
            no_labels["image_without_grasps"] += 1
            if bar is not None:
                bar.update(1)
            continue
        p = predictor.predict(raw.rgb, raw.depth, top_k=top_k, camera=camera,
                              depth_is_range=bool(getattr(dataset, "depth_is_range", False)),
                              workspace=workspace)
        t_pre += p.ms_preprocess
        t_net += p.ms_network
        t_post += p.ms_postprocess
        ok, iou = score_grasps(p.grasps, raw.grasps, iou_threshold, angle_threshold_deg)
        correct += ok
        view = getattr(p, "view", None)
        if view is not None and view_outside(view.plane, predictor.trained_views):
            outside += 1
        items.append({"index": int(i), "id": dataset.item_ids[i], "correct": ok, "iou": iou,
                      "grasps": p.grasps.tolist(), "scores": p.scores.tolist(),
                      "ms_preprocess": p.ms_preprocess,
                      "tilt_deg": None if view is None else round(view.plane.tilt_deg, 2)})
        if jacquard_output is not None and len(p.grasps):
            name = Path(str(dataset.item_ids[i])).name
            jac_lines.append(f"{name}\n{format_jacquard(p.grasps[:1]).strip()}\n")
        if bar is not None:
            bar.update(1)
            bar.set_postfix(acc=f"{correct / len(items):.3f}")
    if bar is not None:
        bar.close()
    if jacquard_output is not None:
        path = Path(jacquard_output)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(jac_lines))
    n = len(items)
    if n == 0:
        why = "; ".join(r["message"] for r in skips.rows()[:3]) or "no image has a label"
        raise DatasetError(f"evaluate: none of the {len(idx)} images could be scored ({why})")
    warning = None
    if outside:
        lo, hi = predictor.trained_views["tilt_deg"]
        warning = (f"{outside} of {n} frame(s) are seen from a camera tilted beyond the "
                   f"{lo:g}–{hi:g}° this model was trained on: there a top-down grasp drawn in "
                   "the image moves far with a few cm of height, so their rectangle accuracy "
                   "says little about grasping (docs/model-card.md)")
    return EvalResult(
        accuracy=correct / n, correct=int(correct), total=n, ms_network=t_net / n,
        ms_postprocess=t_post / n, batch_size=1,
        skipped=dict(Counter(getattr(dataset, "skipped", {}) or {}) + skips.counts()
                     + no_labels),
        items=items, skipped_items=skips.rows(), view_warning=warning, views_outside=outside)


def _camera(dataset, i: int, raw) -> Any:
    """Item ``i``'s intrinsics, checked against its image (:mod:`egagrasp.data.checks`); a
    DatasetError naming the item when its camera file cannot be used."""
    from egagrasp.data.checks import check_intrinsics

    name = f"the camera of {dataset.item_ids[i]}"
    try:
        camera = dataset.camera(i)
    except DatasetError:
        raise
    except ValueError as exc:  # a camera file that is not JSON, or lacks the intrinsics
        raise DatasetError(f"{name}: {exc}") from None
    image = raw.depth if raw.depth is not None else raw.rgb
    h, w = image.shape[:2]
    if (camera.width, camera.height) != (w, h):  # the top-down view rescales them so
        camera = camera.resized(w, h)
    return check_intrinsics(camera, w, h, owner=name, key=f"{name}: {{}}")


def check_thresholds(iou_thresholds: Sequence[float], angle_threshold_deg: float) -> None:
    """Refuse thresholds the rectangle metric cannot use (IoU in [0, 1), angle in (0, 90])."""
    for t in iou_thresholds:
        if not (isinstance(t, (int, float)) and 0.0 <= t < 1.0):
            raise ValueError(f"IoU threshold must be in [0, 1) (correct = IoU > threshold), "
                             f"got {t!r}")
    if not (isinstance(angle_threshold_deg, (int, float)) and 0.0 < angle_threshold_deg <= 90.0):
        raise ValueError(f"angle threshold must be in (0, 90] degrees, got {angle_threshold_deg!r}")


def score_grasps(grasps: np.ndarray, gts: np.ndarray, iou_threshold: float,
                 angle_threshold_deg: float) -> tuple[bool, float]:
    """(correct, iou) of an image's ranked grasps against its labels: ``iou`` is the best
    IoU of a (grasp, label) pair within the angle limit, 0 when no pair is (or no grasp)."""
    if len(grasps) == 0 or len(gts) == 0:
        return False, 0.0
    m = match_grasps(grasps, gts, iou_threshold, angle_threshold_deg)
    iou = m.iou if m.angle_difference_deg < angle_threshold_deg else 0.0
    return bool(m.success), float(iou)


def _with_sweep(result: EvalResult, iou_threshold: float, sweep: Sequence[float]) -> EvalResult:
    """Fill ``by_iou`` (the headline threshold first, then the sweep's, sorted)."""
    thresholds = [iou_threshold, *sorted(set(sweep) - {iou_threshold})]
    ious = np.array([it["iou"] for it in result.items], dtype=float)
    result.by_iou = {f"{t:g}": int((ious > t).sum()) for t in thresholds}
    return result


def _jacquard_line(dataset, i: int, grasps: np.ndarray) -> str:
    """Two lines per image, as the Jacquard SGT server reads them (and the reference tools
    write them): the image name ``<scene>_<object>``, then ``x;y;θ;w;h`` in the source
    image's pixels (1024²)."""
    window = dataset.window(i)
    src = transform(grasps[:1], window.inverse)
    name = Path(str(dataset.item_ids[i])).name
    for suffix in ("_grasps.txt", "_RGB.png"):
        name = name.removesuffix(suffix)
    return f"{name}\n{format_jacquard(src).strip()}\n"


def save_result(result: EvalResult, path: str | Path) -> Path:
    path = Path(path)
    path.write_text(json.dumps(result.to_dict(with_items=True), indent=1))
    return path
