"""Figures: a prediction's maps (the paper's Figure 8), model comparisons (Figures 10–11) and
training curves.

Drawn with matplotlib's object API on an Agg canvas (no pyplot, no GUI, no global state), so
it runs headless, in worker processes and in tests.  Every function returns the
``matplotlib.figure.Figure`` and, given ``path``, writes a PNG of exactly ``figsize · dpi``
pixels (no tight bounding box).

Grasp rectangles: the two *jaw* edges (where the fingers close, across the opening axis) are
thick solid lines, the two *opening* edges (along the opening axis) thin dashed lines, the
centre a dot.  Predictions are red (the best) and orange (the next ones), ground truth green.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from egagrasp.errors import EgaGraspError
from egagrasp.grasp import geometry

__all__ = ["draw_grasps", "plot_comparison", "plot_prediction", "plot_training_curves",
           "plot_trials", "read_metrics"]

PRED_COLOR = "#e6194b"
PRED_OTHER_COLOR = "#f58231"
GT_COLOR = "#3cb44b"
#: colour maps: quality and width sequential, angle cyclic (−90° and +90° are the same grasp)
QUALITY_CMAP, ANGLE_CMAP, WIDTH_CMAP, DEPTH_CMAP = "inferno", "twilight_shifted", "viridis", "gray"


def _figure(figsize: tuple[float, float], dpi: float) -> Figure:
    fig = Figure(figsize=figsize, dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike | None) -> None:
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=fig.dpi, format="png")


def draw_grasps(ax: Any, grasps: np.ndarray, color: Any = PRED_COLOR, linewidth: float = 2.0,
                alpha: float = 1.0, label: str | None = None, scale: float = 1.0) -> Any:
    """Draw grasps (N, 5) on ``ax`` in its data (pixel) coordinates (see the module doc).

    The one grasp drawing of the project: ``ax`` is a matplotlib axes (figures), or a BGR
    uint8 image (H×W×3, drawn in place with OpenCV and returned: the simulated benchmark's
    trial images, the robot loop's attempt images).  On an image the grasps are in source
    pixels and drawn ``scale``× (pixel centres stay centres), ``color`` is a matplotlib
    colour or a (B, G, R) tuple of ints, the jaws ``1.5·linewidth`` px, the opening edges
    ``0.6·linewidth`` px (solid), the centre a dot of radius ``1.5·linewidth``; ``label``
    is ignored there.
    """
    g = geometry.as_grasps(grasps)
    if isinstance(ax, np.ndarray):
        return _draw_grasps_image(ax, g, color, linewidth, alpha, scale)
    if len(g) == 0:
        return None
    p = geometry.to_polygons(g)  # p0→p1 along the opening axis, p1→p2 across (a jaw)
    jaws = np.concatenate([p[:, [1, 2]], p[:, [3, 0]]])
    opening = np.concatenate([p[:, [0, 1]], p[:, [2, 3]]])
    ax.add_collection(LineCollection(opening, colors=color, linewidths=0.6 * linewidth,
                                     linestyles="--", alpha=alpha))
    ax.add_collection(LineCollection(jaws, colors=color, linewidths=1.5 * linewidth,
                                     alpha=alpha, label=label, capstyle="round"))
    ax.plot(g[:, 0], g[:, 1], "o", color=color, markersize=2.5 * linewidth, alpha=alpha)
    return None


def _bgr(color: Any) -> tuple[int, int, int]:
    if isinstance(color, str):
        from matplotlib.colors import to_rgb

        r, g, b = (int(round(255 * c)) for c in to_rgb(color))
        return b, g, r
    b, g, r = (int(c) for c in color)
    return b, g, r


def _draw_grasps_image(img: np.ndarray, g: np.ndarray, color: Any, linewidth: float,
                       alpha: float, scale: float) -> np.ndarray:
    import cv2

    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"draw_grasps draws on a BGR uint8 H×W×3 image, got {img.dtype} "
                         f"{img.shape}")
    if len(g) == 0:
        return img
    colour = _bgr(color)
    canvas = img if alpha >= 1.0 else img.copy()
    g = g.astype(np.float64).copy()
    g[:, :2] = (g[:, :2] + 0.5) * scale - 0.5
    g[:, geometry.OPENING:] *= scale
    jaw = max(1, int(round(1.5 * linewidth)))
    edge = max(1, int(round(0.6 * linewidth)))
    dot = max(1, int(round(1.5 * linewidth)))
    for poly, centre in zip(np.rint(geometry.to_polygons(g)).astype(np.int32),
                            np.rint(g[:, :2]).astype(int), strict=True):
        for a, b, thick in ((0, 1, edge), (2, 3, edge), (1, 2, jaw), (3, 0, jaw)):
            cv2.line(canvas, tuple(int(v) for v in poly[a]), tuple(int(v) for v in poly[b]),
                     colour, thick, cv2.LINE_AA)
        cv2.circle(canvas, (int(centre[0]), int(centre[1])), dot, colour, -1, cv2.LINE_AA)
    if canvas is not img:
        cv2.addWeighted(canvas, alpha, img, 1.0 - alpha, 0.0, dst=img)
    return img


def _cmap(name: str) -> Any:
    """A copy of colour map ``name`` drawing invalid pixels (depth holes) dark grey."""
    import matplotlib

    return matplotlib.colormaps[name].with_extremes(bad="#3a3a3a")


def _image_axis(ax: Any, title: str | None = None) -> None:
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)


def _show(fig: Figure, ax: Any, image: np.ndarray, title: str, cmap: str, label: str,
          vmin: float | None = None, vmax: float | None = None, colorbar: bool = True) -> Any:
    im = ax.imshow(np.ma.masked_invalid(image), cmap=_cmap(cmap), vmin=vmin, vmax=vmax,
                   interpolation="nearest")
    _image_axis(ax, title)
    if colorbar:
        cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        cb.set_label(label, fontsize=8)
        cb.ax.tick_params(labelsize=7)
    return im


def _network_views(rgb: np.ndarray | None, depth: np.ndarray | None, prediction: Any
                   ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The source images cropped/resized to the network's pixel grid (the maps' grid)."""
    from egagrasp.data.preprocess import resize_depth

    view = getattr(prediction, "view", None)
    if view is not None:  # camera-aware models: the top-down view is the maps' grid
        return view.rgb, view.height
    w = prediction.window
    rgb_c = w.apply(np.asarray(rgb), "area") if rgb is not None else None
    depth_c = None
    if depth is not None:
        d = np.asarray(depth, dtype=np.float32)
        with np.errstate(invalid="ignore"):
            d = np.where(d > 0, d, np.float32(np.nan))
        depth_c = resize_depth(d, w)
    return rgb_c, depth_c


def _angle_deg(prediction: Any) -> np.ndarray:
    return np.rad2deg(geometry.wrap_angle(0.5 * np.arctan2(prediction.sin, prediction.cos)))


def _opening(prediction: Any, depth_net: np.ndarray | None = None,
             fx: float | None = None) -> tuple[np.ndarray, str]:
    """The gripper-opening map in the unit the grasps are printed in, and its label: source
    image pixels (network pixels ÷ the crop's scale), or mm given the camera's focal length
    ``fx`` (px) and the depth on the map grid (opening · z / fx, a camera facing the table)."""
    net = np.maximum(prediction.width, 0.0) * float(prediction.width_scale)
    view = getattr(prediction, "view", None)
    if view is not None:  # camera-aware top-down maps: metric by construction
        return net * float(view.resolution) * 1e3, "opening (mm)"
    img = net / float(prediction.window.scale)
    if fx and depth_net is not None and depth_net.shape == img.shape:
        return img * depth_net / float(fx) * 1e3, "opening (mm)"
    return img, "opening (image px)"


def plot_prediction(rgb: np.ndarray | None, depth: np.ndarray | None, prediction: Any,
                    gt_grasps: np.ndarray | None = None, path: str | os.PathLike | None = None,
                    title: str | None = None, n_grasps: int = 1, crop: bool = False,
                    fx: float | None = None, figsize: tuple[float, float] = (17.0, 3.6),
                    dpi: float = 100) -> Figure:
    """Figure 8-style panel: RGB + grasps, depth, quality, angle (°) and width maps.

    Args:
        rgb, depth: the *source* images given to the predictor (uint8 H×W×3; float metres).
        prediction: a :class:`~egagrasp.engine.predict.Prediction` of them.
        gt_grasps: ground-truth grasps (N, 5) in source pixels (drawn green), optional.
        path: PNG to write (figsize · dpi pixels), optional.
        n_grasps: draw this many of the best predicted grasps.
        crop: False (default) = the RGB panel shows the whole source image, the grasps in
            its pixels (``prediction.grasps``) and the crop window outlined; True = every
            panel on the network's crop (the maps' pixel grid).
        fx: the camera's focal length (px) in the source image: the width map in mm (with
            depth); without it in source-image px, the unit the grasps' openings are given in.
    """
    fig = _figure(figsize, dpi)
    source = rgb if rgb is not None else depth
    aspect = 1.0
    if not crop and source is not None:  # a wide source frame gets a wider first panel
        aspect = float(np.clip(source.shape[1] / source.shape[0], 1.0, 2.5))
    axes = fig.subplots(1, 5, gridspec_kw={"width_ratios": [aspect, 1.1, 1.1, 1.1, 1.1]})
    rgb_c, depth_c = _network_views(rgb, depth, prediction)
    n = max(0, int(n_grasps))
    ax = axes[0]
    if crop:
        base = rgb_c if rgb_c is not None else depth_c
        pred_g = prediction.grasps_net[:n]
        gts = None if gt_grasps is None else prediction.window.to_network(gt_grasps)
    else:
        base = rgb if rgb is not None else depth
        pred_g = prediction.grasps[:n]
        gts = None if gt_grasps is None else geometry.as_grasps(gt_grasps)
    if base is None:
        raise ValueError("plot_prediction needs rgb or depth to draw the grasps on")
    if base.ndim == 2:
        ax.imshow(np.ma.masked_invalid(base), cmap=_cmap(DEPTH_CMAP), interpolation="nearest")
    else:
        ax.imshow(base, interpolation="nearest")
    h, w = base.shape[:2]
    topdown = getattr(prediction, "view", None) is not None
    if crop and topdown:
        pred_g = prediction.grasps_net[:n]
        gts = None  # labels in the view's pixels need their heights: drawn on the source
    if not crop and not topdown:  # a crop model: outline the crop the network saw
        win = prediction.window
        x0, y0 = win.x0 - 0.5, win.y0 - 0.5
        ax.plot([x0, x0 + win.size, x0 + win.size, x0, x0],
                [y0, y0, y0 + win.size, y0 + win.size, y0], color="white", lw=1, ls=":")
    if gts is not None and len(gts):
        draw_grasps(ax, gts, GT_COLOR, linewidth=1.0, alpha=0.8, label="ground truth")
    if len(pred_g) > 1:
        draw_grasps(ax, pred_g[1:], PRED_OTHER_COLOR, linewidth=1.2, label="next grasps")
    if len(pred_g):
        draw_grasps(ax, pred_g[:1], PRED_COLOR, linewidth=2.0, label="best grasp")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    if len(pred_g):
        s = prediction.scores[0]
        sub = f"best q={s:.2f}"
    else:
        sub = "no grasp above threshold"
    _image_axis(ax, f"RGB + grasps ({sub})")
    if depth_c is not None and topdown:
        _show(fig, axes[1], depth_c, "height above the table (top-down view)", DEPTH_CMAP, "m",
              0.0, None)
    elif depth_c is not None:
        _show(fig, axes[1], depth_c, "depth", DEPTH_CMAP, "m")
    else:
        axes[1].text(0.5, 0.5, "no depth", ha="center", va="center", transform=axes[1].transAxes)
        _image_axis(axes[1], "depth")
    _show(fig, axes[2], prediction.quality, "grasp quality", QUALITY_CMAP, "quality", 0.0, 1.0)
    _show(fig, axes[3], _angle_deg(prediction), "grasp angle", ANGLE_CMAP, "degrees", -90, 90)
    opening, unit = _opening(prediction, depth_c, fx)
    _show(fig, axes[4], opening, "gripper width", WIDTH_CMAP, unit, 0.0, None)
    if title:
        fig.suptitle(title, fontsize=10)
    _save(fig, path)
    return fig


def plot_comparison(rows: Sequence[tuple[str, np.ndarray | None, Any, np.ndarray | None]],
                    path: str | os.PathLike | None = None, title: str | None = None,
                    depth: np.ndarray | None = None, column_size: float = 2.6,
                    dpi: float = 100) -> Figure:
    """Figures 10–11-style comparison: one column per entry of ``rows``, four rows of panels
    (RGB + best grasp, quality, angle, width), with one colour scale per row.

    Args:
        rows: ``(model_name, rgb, prediction, gt_grasps)`` per column; ``rgb`` is the source
            image given to the predictor (None: the ``depth`` argument is drawn instead);
            ``gt_grasps`` (N, 5) in source pixels or None.
        path: PNG to write, optional.
        depth: source depth image, drawn when an entry has no rgb.
        column_size: inches per panel side.
    """
    if not rows:
        raise ValueError("plot_comparison needs at least one (name, rgb, prediction, gts) row")
    n = len(rows)
    fig = _figure((column_size * n + 1.2, column_size * 4 + 0.4), dpi)
    axes = np.asarray(fig.subplots(4, n, squeeze=False))
    wmax = max(float(np.nanmax(_opening(r[2])[0])) for r in rows) or 1.0
    ims = [None] * 4
    for j, (name, rgb, pred, gts) in enumerate(rows):
        rgb_c, depth_c = _network_views(rgb, depth if rgb is None else None, pred)
        ax = axes[0, j]
        if rgb_c is not None:
            ax.imshow(rgb_c, interpolation="nearest")
        elif depth_c is not None:
            ax.imshow(np.ma.masked_invalid(depth_c), cmap=_cmap(DEPTH_CMAP),
                      interpolation="nearest")
        if gts is not None and len(gts):
            draw_grasps(ax, pred.window.to_network(gts), GT_COLOR, linewidth=0.8, alpha=0.7)
        if len(pred.grasps_net):
            draw_grasps(ax, pred.grasps_net[:1], PRED_COLOR, linewidth=1.6)
        s = pred.quality.shape[0]
        ax.set_xlim(-0.5, s - 0.5)
        ax.set_ylim(s - 0.5, -0.5)
        _image_axis(ax, name)
        ims[1] = _show(fig, axes[1, j], pred.quality, "", QUALITY_CMAP, "", 0.0, 1.0, False)
        ims[2] = _show(fig, axes[2, j], _angle_deg(pred), "", ANGLE_CMAP, "", -90, 90, False)
        opening, unit = _opening(pred)
        ims[3] = _show(fig, axes[3, j], opening, "", WIDTH_CMAP, "", 0.0, wmax, False)
    for r, label in ((1, "quality"), (2, "angle (°)"), (3, unit)):
        cb = fig.colorbar(ims[r], ax=list(axes[r, :]), fraction=0.05, pad=0.02)
        cb.set_label(label, fontsize=8)
        cb.ax.tick_params(labelsize=7)
    for r, label in enumerate(("RGB + grasp", "quality", "angle", "width")):
        axes[r, 0].set_ylabel(label, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    _save(fig, path)
    return fig


def plot_trials(trials: Sequence[tuple[np.ndarray, np.ndarray | None, str, bool]],
                path: str | os.PathLike | None = None, title: str | None = None,
                columns: int | None = None, tile: float = 2.2, dpi: float = 100) -> Figure:
    """Contact sheet of grasp trials: one tile per trial, its frame and the grasp tried.

    Args:
        trials: ``(image, grasp, label, success)`` per trial: the source frame (H×W×3 RGB or
            H×W depth), the executed grasp (5,) in its pixels or None, a short label, and
            the outcome (the label is green for a success, red otherwise).
        path: PNG to write, optional.
        columns: tiles per row (default ≈ √N, at most 10).
        tile: inches per tile side.
    """
    if not trials:
        raise ValueError("plot_trials needs at least one trial")
    n = len(trials)
    cols = columns or min(10, int(np.ceil(np.sqrt(n))))
    rows = int(np.ceil(n / cols))
    fig = _figure((tile * cols, tile * rows + (0.4 if title else 0.0)), dpi)
    axes = np.asarray(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax, (image, grasp, label, success) in zip(axes, trials, strict=False):
        image = np.asarray(image)
        if image.ndim == 2:
            ax.imshow(np.ma.masked_invalid(image), cmap=_cmap(DEPTH_CMAP),
                      interpolation="nearest")
        else:
            ax.imshow(image, interpolation="nearest")
        if grasp is not None:
            draw_grasps(ax, np.asarray(grasp, dtype=float)[None, :5],
                        PRED_COLOR if not success else GT_COLOR, linewidth=1.4)
        h, w = image.shape[:2]
        ax.set_xlim(-0.5, w - 0.5)
        ax.set_ylim(h - 0.5, -0.5)
        _image_axis(ax)
        ax.set_title(label, fontsize=7, color=GT_COLOR if success else PRED_COLOR)
    for ax in axes[n:]:
        ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=10)
    _save(fig, path)
    return fig


# ----------------------------------------------------------------------- training curves

METRICS_FILE = "metrics.jsonl"
HEAD_LOSSES = ("loss_quality", "loss_cos", "loss_sin", "loss_width")


def read_metrics(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The per-epoch records of a run folder's ``metrics.jsonl`` (written by
    :mod:`egagrasp.engine.train`); a torn last line (a crash mid-write) is ignored."""
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        raise EgaGraspError(f"no training log {path}: is {run_dir} a run folder written by "
                            "egagrasp train (it holds config.yaml, metrics.jsonl, last.pt)?")
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    records = []
    for k, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if k == len(lines) - 1:
                break
            raise EgaGraspError(f"{path}: line {k + 1} is not JSON") from None
    if not records:
        raise EgaGraspError(f"{path} holds no epoch yet")
    return records


def plot_training_curves(run_dir: str | os.PathLike, path: str | os.PathLike | None = None,
                         title: str | None = None, figsize: tuple[float, float] = (11.0, 4.0),
                         dpi: float = 100) -> Figure:
    """Training loss per head (and validation loss) and validation accuracy per epoch."""
    records = read_metrics(run_dir)
    epochs = np.array([r.get("epoch", i + 1) for i, r in enumerate(records)], dtype=float)

    def series(key: str) -> np.ndarray:
        return np.array([np.nan if r.get(key) is None else float(r[key]) for r in records])

    fig = _figure(figsize, dpi)
    ax_loss, ax_acc = fig.subplots(1, 2)
    marker = "o" if len(records) < 30 else None
    total = series("loss")
    ax_loss.plot(epochs, total, color="black", lw=2, marker=marker, label="train total")
    for key in HEAD_LOSSES:
        v = series(key)
        if np.isfinite(v).any():
            ax_loss.plot(epochs, v, lw=1.2, marker=marker, label=key.removeprefix("loss_"))
    val_loss = series("val_loss")
    if np.isfinite(val_loss).any():
        ax_loss.plot(epochs, val_loss, color="black", ls="--", marker=marker, label="val total")
    finite = np.concatenate([total, val_loss] + [series(k) for k in HEAD_LOSSES])
    finite = finite[np.isfinite(finite)]
    if len(finite) and (finite > 0).all():
        ax_loss.set_yscale("log")
    ax_loss.set_xlabel("epoch")
    ax_loss.set_ylabel("loss (smooth L1, weighted total)")
    ax_loss.set_title("loss per head", fontsize=10)
    ax_loss.legend(fontsize=8)
    ax_loss.grid(alpha=0.3)
    acc = 100 * series("val_accuracy")
    if np.isfinite(acc).any():
        ax_acc.plot(epochs, acc, color="#4363d8", lw=2, marker=marker, label="val accuracy")
        best = int(np.nanargmax(acc))
        ax_acc.plot(epochs[best], acc[best], "*", color=PRED_COLOR, markersize=12,
                    label=f"best {acc[best]:.1f}% @ epoch {int(epochs[best])}")
        ax_acc.legend(fontsize=8, loc="lower right")
    else:
        ax_acc.text(0.5, 0.5, "no validation split", ha="center", va="center",
                    transform=ax_acc.transAxes)
    ax_acc.set_ylim(0, 100)
    ax_acc.set_xlabel("epoch")
    ax_acc.set_ylabel("rectangle-metric accuracy (%)")
    ax_acc.set_title("validation accuracy", fontsize=10)
    ax_acc.grid(alpha=0.3)
    if title is None:
        title = str(run_dir)
        cfg = Path(run_dir) / "config.yaml"
        if cfg.is_file():
            import yaml

            try:
                c = yaml.safe_load(cfg.read_text()) or {}
                title = (f"{c.get('model')} on {c.get('dataset')} ({c.get('split')}, fold "
                         f"{c.get('fold')}/{c.get('folds')}) — {run_dir}")
            except yaml.YAMLError:
                pass
    fig.suptitle(title, fontsize=10)
    _save(fig, path)
    return fig
