"""Figures (viz) and the ``egagrasp visualize`` command, on real frames and a tiny model."""

from __future__ import annotations

import dataclasses
import json

import cv2
import matplotlib.image as mpimg
import numpy as np
import pytest
import torch

from egagrasp import models, viz
from egagrasp.cli import visualize_cmd
from egagrasp.engine.predict import Predictor, read_frame
from egagrasp.errors import EgaGraspError
from egagrasp.preprocessing import Preprocessing
from helpers import run_command, save_tiny_eganet

SIZE = 64


class KnownMaps:
    """Backend with one grasp of known pose (so the figures have something to draw)."""

    preprocessing = Preprocessing(input_size=SIZE, width_scale=100.0)

    def __call__(self, x):
        yy, xx = np.mgrid[:SIZE, :SIZE]
        q = np.exp(-((xx - 30) ** 2 + (yy - 34) ** 2) / 30.0)
        a = np.deg2rad(-20)
        full = np.ones((SIZE, SIZE))
        return q, full * np.cos(2 * a), full * np.sin(2 * a), full * 0.25


@pytest.fixture(scope="module")
def frame(tabletop_dir):
    rgb, depth, _ = read_frame(tabletop_dir / "color.png", tabletop_dir / "depth.png",
                               tabletop_dir / "camera.json")
    return rgb, depth


@pytest.fixture(scope="module")
def prediction(frame):
    return Predictor(KnownMaps()).predict(*frame, top_k=3)


def _png_size(path) -> tuple[int, int]:
    img = mpimg.imread(str(path))
    return img.shape[1], img.shape[0]


def test_plot_prediction_png_size(tmp_path, frame, prediction):
    path = tmp_path / "fig.png"
    gt = prediction.grasps[:1] + np.array([15.0, 0, 0.2, 0, 0])
    viz.plot_prediction(*frame, prediction, gt_grasps=gt, path=path, title="t",
                        figsize=(10.0, 2.5), dpi=80)
    assert _png_size(path) == (800, 200)
    path2 = tmp_path / "source.png"
    viz.plot_prediction(*frame, prediction, path=path2, crop=False, figsize=(12, 3), dpi=50)
    assert _png_size(path2) == (600, 150)


def test_plot_prediction_draws_the_grasp(frame, prediction):
    """The figure changes where the best grasp is drawn (not only a blank canvas)."""
    def render(pred):
        fig = viz.plot_prediction(*frame, pred, figsize=(10.0, 2.5), dpi=80)
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)

    empty = dataclasses.replace(prediction, grasps=prediction.grasps[:0],
                                grasps_net=prediction.grasps_net[:0],
                                scores=prediction.scores[:0])
    with_grasp, without = render(prediction), render(empty)
    diff = np.abs(with_grasp - without).sum(axis=2) > 60
    cols = np.flatnonzero(diff.any(axis=0))
    assert diff.sum() > 50
    assert cols.max() < with_grasp.shape[1] / 4  # the RGB panel is the first of five


def test_width_map_is_in_source_pixels_like_the_printed_grasps(frame, prediction):
    fig = viz.plot_prediction(*frame, prediction)
    labels = [a.get_ylabel() for a in fig.axes]
    assert "opening (image px)" in labels and not any("network" in lb for lb in labels)
    shown = np.asarray(fig.axes[4].images[0].get_array())
    # KnownMaps: width 0.25 × width_scale 100 = 25 network px everywhere
    assert prediction.grasps[0][3] == pytest.approx(25 / prediction.window.scale, rel=1e-4)
    np.testing.assert_allclose(shown, prediction.grasps[0][3], rtol=1e-4)


def test_width_map_in_mm_with_the_camera(frame, prediction):
    rgb, depth = frame
    fx = 900.0
    fig = viz.plot_prediction(rgb, depth, prediction, fx=fx)
    assert "opening (mm)" in [a.get_ylabel() for a in fig.axes]
    shown = np.ma.filled(fig.axes[4].images[0].get_array(), np.nan)
    _, depth_net = viz._network_views(None, depth, prediction)
    want = prediction.grasps[0][3] * depth_net / fx * 1e3
    ok = np.isfinite(want)
    assert ok.mean() > 0.5
    np.testing.assert_allclose(shown[ok], want[ok], rtol=1e-4)


def test_rgb_panel_is_the_source_frame_by_default(frame, prediction):
    h, w = frame[0].shape[:2]
    fig = viz.plot_prediction(*frame, prediction)
    assert fig.axes[0].get_xlim() == (-0.5, w - 0.5) and fig.axes[0].get_ylim() == (h - 0.5, -0.5)
    fig = viz.plot_prediction(*frame, prediction, crop=True)
    assert fig.axes[0].get_xlim() == (-0.5, SIZE - 0.5)


def test_plot_trials_contact_sheet(tmp_path, frame, prediction):
    rgb, depth = frame
    trials = [(rgb, prediction.grasps[0], "000000: success", True),
              (depth, None, "000001: no_grasp", False),
              (rgb, prediction.grasps[0], "000002: slipped", False)]
    path = tmp_path / "sheet.png"
    fig = viz.plot_trials(trials, path, title="t", tile=2.0, dpi=50)
    assert _png_size(path) == (200, 220)  # 2 × 2 tiles of 2 in + the title's 0.4 in
    titles = [a.get_title() for a in fig.axes]
    assert titles[:3] == [t[2] for t in trials] and not fig.axes[3].axison
    with pytest.raises(ValueError):
        viz.plot_trials([])


def test_plot_comparison(tmp_path, frame, prediction):
    rgb, _ = frame
    path = tmp_path / "cmp.png"
    rows = [("a", rgb, prediction, prediction.grasps[:1]), ("b", rgb, prediction, None),
            ("c", None, prediction, None)]
    viz.plot_comparison(rows, path, depth=frame[1], column_size=2.0, dpi=50)
    assert _png_size(path) == (round((2.0 * 3 + 1.2) * 50), round((2.0 * 4 + 0.4) * 50))
    with pytest.raises(ValueError):
        viz.plot_comparison([], tmp_path / "none.png")


def _synthetic_run(folder, epochs=6, torn=False):
    folder.mkdir(parents=True, exist_ok=True)
    lines = []
    for e in range(1, epochs + 1):
        lines.append(json.dumps({
            "epoch": e, "loss": 2.0 / e, "loss_quality": 0.1 / e, "loss_cos": 0.08 / e,
            "loss_sin": 0.07 / e, "loss_width": 0.05 / e, "val_loss": 2.2 / e,
            "val_accuracy": None if e % 3 == 0 else min(1.0, 0.2 * e), "lr": 1e-4}))
    text = "\n".join(lines) + "\n"
    if torn:
        text += '{"epoch": 7, "loss": 0.'
    (folder / "metrics.jsonl").write_text(text)
    (folder / "config.yaml").write_text("model: eganet\ndataset: cornell\nsplit: iw\nfold: 0\n"
                                        "folds: 10\n")
    return folder


def test_training_curves(tmp_path):
    run = _synthetic_run(tmp_path / "run", torn=True)
    assert len(viz.read_metrics(run)) == 6
    path = tmp_path / "curves.png"
    fig = viz.plot_training_curves(run, path, figsize=(8, 3), dpi=60)
    assert _png_size(path) == (480, 180)
    ax_loss, ax_acc = fig.axes[:2]
    assert len(ax_loss.get_lines()) == 6  # total, four heads, validation
    acc = ax_acc.get_lines()[0].get_ydata()
    np.testing.assert_allclose(acc, [20, 40, np.nan, 80, 100, np.nan])
    with pytest.raises(EgaGraspError, match="metrics.jsonl"):
        viz.plot_training_curves(tmp_path / "nothing")


# ---------------------------------------------------------------------- the CLI command


def _cli(argv: list[str]) -> int:
    return run_command(visualize_cmd, argv)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_tiny_eganet(tmp_path_factory.mktemp("ckpt") / "tiny.pt", SIZE)


def test_cli_visualize_frame(tmp_path, tabletop_dir, checkpoint, capsys):
    out = tmp_path / "v.png"
    rc = _cli(["visualize", "--weights", str(checkpoint), "--rgb",
               str(tabletop_dir / "color.png"), "--depth", str(tabletop_dir / "depth.png"),
               "--camera", str(tabletop_dir / "camera.json"), "--out", str(out),
               "--top-k", "2"])
    assert rc == 0 and out.is_file()
    text = capsys.readouterr().out
    assert f"wrote {out}" in text and "ms network" in text
    assert cv2.imread(str(out)) is not None


def test_cli_visualize_dataset_item_and_published_weights(tmp_path, cornell_root, capsys):
    torch.manual_seed(0)
    net = models.build("ggcnn2", in_channels=1)
    with torch.no_grad():  # constant quality 1: one plateau peak, a best grasp to print
        net.pos_output.weight.zero_()
        net.pos_output.bias.fill_(1.0)
    sd = tmp_path / "ggcnn2_published.pt"
    torch.save(net.state_dict(), sd)
    out = tmp_path / "item.png"
    rc = _cli(["visualize", "--weights", str(sd), "--model", "ggcnn2", "--dataset", "cornell",
               "--root", str(cornell_root), "--index", "1", "--out", str(out)])
    assert rc == 0 and out.is_file()
    text = capsys.readouterr().out
    assert f"wrote {out}" in text
    assert "best grasp: x=" in text and "angle" in text and "opening" in text


def test_cli_visualize_curves_and_usage_errors(tmp_path, checkpoint, capsys):
    run = _synthetic_run(tmp_path / "run")
    out = tmp_path / "curves.png"
    assert _cli(["visualize", "--run", str(run), "--out", str(out)]) == 0
    assert out.is_file()
    with pytest.raises(EgaGraspError, match="--index"):
        _cli(["visualize", "--weights", str(checkpoint), "--dataset", "cornell", "--root", "x",
              "--out", str(out)])
    with pytest.raises(EgaGraspError, match="weights not found: .*missing.pt"):
        _cli(["visualize", "--weights", str(tmp_path / "missing.pt"), "--rgb", "x.png",
              "--out", str(out)])
