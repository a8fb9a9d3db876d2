"""The machinery every image grasp dataset shares: raw loading, crop windows, the sample cache,
augmentation and training targets.  Subclasses only scan their folders into :class:`ItemSpec`.

Per item:

1. ``load_raw(i)``: decode RGB (uint8), depth (float32 metres, holes NaN), mask, and the
   grasps in *source* pixels.
2. ``window(i)``: the :class:`~egagrasp.data.preprocess.CropWindow` source → network input.
3. The cached arrays: the window grown by a margin (√2 for arbitrary rotations, else none) at
   the resolution the strongest zoom needs (``input_size / zoom_min`` for the crop), holes
   filled — without augmentation exactly the network-size crop.
4. ``sample(i, rng)``: one affine (augmentation ∘ window) warps the cached arrays and moves the
   grasps, then normalisation, channel stacking and :func:`~egagrasp.grasp.targets.draw_targets`.
"""

from __future__ import annotations

import math
import os
import warnings
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from egagrasp.data import checks, io
from egagrasp.data.augment import Augmentation, random_affine, warp, worker_rng
from egagrasp.data.base import GraspDataset
from egagrasp.data.cache import SampleCache
from egagrasp.data.preprocess import (
    CropWindow,
    affine_compose,
    crop_window,
    gt_centre,
    make_input,
    needs_depth,
    needs_rgb,
    to_network_input,
)
from egagrasp.errors import DatasetError
from egagrasp.grasp import geometry
from egagrasp.grasp.targets import draw_targets
from egagrasp.preprocessing import Preprocessing

#: reasons a whole image is dropped (keys of ``dataset.skipped``, with io.LABEL_REASONS
#: for single labels and ``empty_file``)
IMAGE_REASONS = ("image_without_grasps", "image_missing_rgb", "image_missing_depth")


@dataclass
class ItemSpec:
    """Where one item's files are and its labels (grasps (N, 5) in source pixels)."""

    item_id: str
    object_id: str
    label: Path
    grasps: np.ndarray
    rgb: Path | None = None
    depth: Path | None = None
    pcd: Path | None = None  # Cornell point cloud, used when the depth TIFF is missing
    mask: Path | None = None
    shape: tuple[int, int] | None = None
    #: metres per unit of an integer depth file (16-bit PNG / .npy of a frame folder)
    depth_scale: float | None = None
    #: grasps tried and failed (N, 5) in source pixels: negative evidence (``_failed.txt``)
    negatives: np.ndarray | None = None
    failed: Path | None = None  # the file the negatives came from
    #: the labels describe only the neighbourhood of each grasp (a robot's attempts): the
    #: loss is taken there alone (the ``known`` target map)
    partial: bool = False

    @property
    def sources(self) -> list[Path]:
        return [p for p in (self.label, self.rgb, self.depth, self.pcd, self.mask,
                            self.failed) if p is not None]


@dataclass
class RawSample:
    """Decoded source files of one item (for visualisation and for building inputs)."""

    item_id: str
    rgb: np.ndarray | None  # H×W×3 uint8 RGB
    depth: np.ndarray | None  # H×W float32 metres, holes NaN
    mask: np.ndarray | None  # H×W bool
    grasps: np.ndarray  # (N, 5) source pixels


def known_region(grasps: np.ndarray, shape: tuple[int, int], min_radius: float = 8.0
                 ) -> np.ndarray:
    """0/1 float32 map of the pixels within max(opening/2, ``min_radius``) of a grasp centre:
    where a partial label (one tried grasp) says something."""
    h, w = int(shape[0]), int(shape[1])
    out = np.zeros((h, w), np.float32)
    g = geometry.as_grasps(grasps)
    if not len(g):
        return out
    yy, xx = np.mgrid[0:h, 0:w]
    for x, y, _, opening, _ in g:
        r = max(float(opening) / 2, min_radius)
        x0, x1 = max(int(x - r), 0), min(int(x + r) + 2, w)
        y0, y1 = max(int(y - r), 0), min(int(y + r) + 2, h)
        if x0 >= x1 or y0 >= y1:
            continue
        d2 = (xx[y0:y1, x0:x1] - x) ** 2 + (yy[y0:y1, x0:x1] - y) ** 2
        out[y0:y1, x0:x1][d2 <= r * r] = 1.0
    return out


def add_labels(report: io.LabelReport, kept: int, skipped: Counter) -> bool:
    """Count a label file's dropped labels into ``skipped``, warn once for the file; False
    (and ``image_without_grasps`` counted) when no label was kept."""
    skipped.update(report.skipped)
    report.warn(kept)
    if kept == 0:
        skipped["image_without_grasps"] += 1
    return kept > 0


def skip_file(exc: DatasetError, skipped: Counter, stacklevel: int = 3) -> str:
    """Count an image dropped for an unusable file (``exc.reason``, default
    ``unreadable_file``) into ``skipped`` and warn once naming the file; returns the reason."""
    reason = getattr(exc, "reason", "unreadable_file")
    skipped[reason] += 1
    warnings.warn(f"{exc}; image skipped", io.SkippedImageWarning, stacklevel=stacklevel)
    return reason


def header_shape(paths: list[Path | None], skipped: Counter,
                 default: tuple[int, int] | None = None) -> tuple[int, int] | None:
    """(H, W) from the header of the first existing file of ``paths`` (``default`` if none
    exists); None — counted and warned, see :func:`skip_file` — when that file is unusable
    (zero bytes, not an image, a TIFF cut before its directory)."""
    for p in paths:
        if p is not None and p.is_file():
            try:
                return io.image_shape(p)
            except DatasetError as exc:
                skip_file(exc, skipped, stacklevel=4)
                return None
    return default


class ImageGraspDataset(GraspDataset):
    """Base of the Cornell/Jacquard/folder datasets (see the module doc).

    Args:
        items: the scanned items.
        prep: preprocessing with ``crop_size`` resolved (None = each image's short side).
        augment: False, True (= :class:`Augmentation` defaults) or an :class:`Augmentation`.
        cache_dir: cache root (default ``$EGAGRASP_CACHE`` or ``~/.cache/egagrasp``).
        cache: False computes every item from the files (no disk writes).
        seed: augmentation seed (combined with the DataLoader worker's seed).
        roots: dataset folders (the cache may not be inside them).
        skipped: reason → count of what the scan dropped.
        options: dataset options that change the cached arrays (part of the cache key).
    """

    namespace = "images"
    #: (min, max) metres the median of a depth image may have (io.check_depth); datasets
    #: of one camera set narrower ranges
    plausible_depth: tuple[float, float] = (0.05, 10.0)

    def __init__(self, items: list[ItemSpec], prep: Preprocessing,
                 augment: bool | Augmentation = False, cache_dir: str | os.PathLike | None = None,
                 cache: bool = True, seed: int = 0, roots: tuple[Path, ...] = (),
                 skipped: Counter | None = None, options: dict | None = None):
        self.items = items
        self.item_ids = [it.item_id for it in items]
        self.object_ids = [it.object_id for it in items]
        self.prep = prep
        if augment is True:
            augment = Augmentation()
        self.augmentation: Augmentation | None = augment or None
        self.seed = int(seed)
        self.skipped: Counter = skipped if skipped is not None else Counter()
        #: items carry failed grasps or partial labels: samples get ``neg`` and ``known`` maps
        self.extra_targets = any(it.negatives is not None or it.partial for it in items)
        self._windows: dict[int, CropWindow] = {}
        self._no_view_labels: set[int] = set()  # top-down items whose labels all left the view
        self._rng_key: tuple | None = None
        self._gen: np.random.Generator | None = None
        aug = self.augmentation
        self.zoom_min = aug.zoom[0] if aug else 1.0
        self.margin = aug.margin if aug else 1.0
        config = {
            "dataset": self.namespace,
            "input_size": prep.input_size, "crop": prep.crop, "crop_size": prep.crop_size,
            "channels": prep.channels, "fill_holes": prep.fill_holes,
            "zoom_min": self.zoom_min, "margin": self.margin, **(options or {}),
        }
        if prep.view == "topdown":  # camera-aware datasets cache the whole metric view
            config.update(view="topdown", resolution=prep.resolution, ground=prep.ground,
                          zoom_min=1.0,
                          margin=1.0, topdown_version=1, camera=self.default_camera,
                          depth_is_range=self.depth_is_range)
        self.cache = (SampleCache(self.namespace, config, cache_dir, forbid_inside=roots)
                      if cache else None)

    # ------------------------------------------------------------------------ raw access

    def load_raw(self, i: int, parts: tuple[str, ...] = ("rgb", "depth", "mask")) -> RawSample:
        """Decoded files of item ``i``: rgb uint8, depth float32 metres (holes NaN), mask,
        grasps (N, 5) in source pixels (the labels as parsed, valid ones only).

        Only ``parts`` are read (the others are None), so a damaged file the caller does not
        need is never opened.  Raises :class:`~egagrasp.data.io.FileError` naming the file
        when one cannot be used: unreadable, implausible depth (:attr:`plausible_depth`), or
        not the size of the item's image (``size_mismatch``)."""
        it = self.items[i]
        rgb = io.read_rgb(it.rgb) if it.rgb is not None and "rgb" in parts else None
        depth = None
        if "depth" in parts:
            if it.depth is not None:
                depth = io.read_depth(it.depth, depth_scale=it.depth_scale)
            elif it.pcd is not None:
                depth = io.read_pcd_depth(it.pcd)
            if depth is not None:
                io.check_depth(depth, it.depth or it.pcd, self.plausible_depth)
        mask = io.read_mask(it.mask) if it.mask is not None and "mask" in parts else None
        shape = self.source_shape(i)
        for path, arr in ((it.rgb, rgb), (it.depth or it.pcd, depth), (it.mask, mask)):
            if arr is not None and arr.shape[:2] != shape:
                raise io.FileError(f"{path} is {arr.shape[0]}×{arr.shape[1]} but the item's "
                                   f"image is {shape[0]}×{shape[1]} (H×W)", path,
                                   "size_mismatch")
        return RawSample(it.item_id, rgb, depth, mask, it.grasps.copy())

    def source_shape(self, i: int) -> tuple[int, int]:
        """(H, W) of item ``i``'s source image (from the file header, not decoded)."""
        it = self.items[i]
        if it.shape is None:
            if it.rgb is not None:
                it.shape = io.image_shape(it.rgb)
            elif it.depth is not None:
                it.shape = io.image_shape(it.depth)
            else:
                it.shape = io.CORNELL_SHAPE
        return it.shape

    # ---------------------------------------------------------------------- geometry

    def window(self, i: int) -> CropWindow:
        """Crop window of item ``i`` (source pixels → network pixels, un-augmented)."""
        w = self._windows.get(i)
        if w is None and self.prep.view == "topdown":
            # the training crop of a top-down item: input_size² of the view around its labels
            s = self.prep.input_size
            g = self.topdown_grasps(i)
            if not len(g):  # a frame of failed grasps only: centred on those
                g = np.asarray(self.arrays(i).get("negatives", np.zeros((0, 5))))
            if len(g):
                cx, cy = gt_centre(g.reshape(-1, 5))
            else:  # no label survived into the view (their coordinates not finite there)
                hh, ww = np.asarray(self.arrays(i)["depth"]).shape[:2]
                cx, cy = (ww - 1) / 2, (hh - 1) / 2
                self._warn_no_view_labels(i)
            w = CropWindow(int(round(cx - (s - 1) / 2)), int(round(cy - (s - 1) / 2)), s, s)
            self._windows[i] = w
        if w is None:
            it = self.items[i]
            g = it.grasps if len(it.grasps) or it.negatives is None else it.negatives
            centre = gt_centre(g) if self.prep.crop == "gt" else None
            w = crop_window(self.source_shape(i), self.prep, centre)
            self._windows[i] = w
        return w

    def _warn_no_view_labels(self, i: int) -> None:
        """Count (and say once per item) a top-down item none of whose labels survives into
        its view: it trains as a crop of its view's centre with no positive label."""
        if i in self._no_view_labels:
            return
        self._no_view_labels.add(i)
        self.skipped["labels_not_in_view"] += 1
        warnings.warn(f"item {self.items[i].item_id}: none of its labels maps into its "
                      "top-down view; it trains as a "
                      "crop of the view's centre without positives", io.LabelWarning,
                      stacklevel=3)

    def context_window(self, i: int) -> CropWindow:
        """The window the cache stores: ``window(i)`` with the augmentation margin, at the
        resolution the strongest zoom needs (= ``window(i)`` without augmentation)."""
        w = self.window(i)
        if self.augmentation is None:
            return w
        pad = math.ceil(w.size * (self.margin - 1) / 2 - 1e-9)
        side = w.size + 2 * pad
        out = round(side * w.scale / self.zoom_min)
        return w.expanded(pad, out)

    def ground_truth(self, i: int) -> np.ndarray:
        """Un-augmented ground-truth grasps (N, 5) of item ``i`` in network-input pixels."""
        if self.prep.view == "topdown":
            return geometry.transform(self.topdown_grasps(i), self.window(i).matrix)
        return geometry.transform(self.items[i].grasps, self.window(i).matrix)

    # --------------------------------------------------------------------------- cache

    def _build(self, i: int) -> dict[str, np.ndarray]:
        if self.prep.view == "topdown":
            return self._build_topdown(i)
        it = self.items[i]
        # only what the model's input needs: an unused damaged file (a mask) is never read
        raw = self.load_raw(i, tuple(name for name, need in (("rgb", needs_rgb(self.prep)),
                                                            ("depth", needs_depth(self.prep)))
                                     if need))
        try:
            # the inference path's input at the context window, before normalisation
            inp = make_input(raw.rgb if needs_rgb(self.prep) else None,
                             raw.depth if needs_depth(self.prep) else None, self.prep,
                             window=self.context_window(i))
        except ValueError as exc:
            files = ", ".join(str(p) for p in (it.rgb, it.depth or it.pcd) if p is not None)
            raise DatasetError(f"item {it.item_id} ({files}): {exc}") from exc
        arrays = {}
        if inp.rgb is not None:
            arrays["rgb"] = inp.rgb
        if inp.depth is not None:
            arrays["depth"] = inp.depth
        return arrays

    def arrays(self, i: int) -> dict[str, np.ndarray]:
        """Cached (or freshly built) pre-augmentation arrays of item ``i`` at the context
        window: ``rgb`` uint8 R×R×3 and/or ``depth`` float32 R×R (holes filled)."""
        if self.cache is None:
            return self._build(i)
        it = self.items[i]
        key = f"{it.label.resolve()}|{it.item_id}"
        sources = it.sources
        if self.prep.view == "topdown":  # a changed camera file rebuilds the view
            cam = self._camera_file(i)
            sources = sources + ([cam] if cam is not None else [])
        return self.cache.get(key, sources, lambda: self._build(i))

    def warm_cache(self, indices=None, progress: bool = False) -> None:
        """Build the cache entries of ``indices`` (default all) ahead of training."""
        idx = range(len(self)) if indices is None else indices
        if progress:
            from tqdm import tqdm

            idx = tqdm(idx, desc=f"cache {self.namespace}", unit="img")
        for i in idx:
            self.arrays(int(i))

    # -------------------------------------------------------------------------- items

    def _rng(self) -> np.random.Generator:
        try:
            from torch.utils.data import get_worker_info

            info = get_worker_info()
        except ImportError:  # pragma: no cover
            info = None
        key = (os.getpid(), None if info is None else (info.id, info.seed))
        if self._gen is None or key != self._rng_key:
            self._gen, self._rng_key = worker_rng(self.seed), key
        return self._gen

    def view(self, i: int, rng: np.random.Generator | None = None
             ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray, np.ndarray]:
        """(rgb, depth, grasps, matrix) of item ``i`` at network size before normalisation;
        augmented when the dataset augments. ``matrix`` maps source px → these pixels."""
        if self.prep.view == "topdown":
            return self._view_topdown(i, rng)
        a = self.arrays(i)
        w = self.window(i)
        s = self.prep.input_size
        rgb, depth = a.get("rgb"), a.get("depth")
        if self.augmentation is None:
            return rgb, depth, self.ground_truth(i), w.matrix
        aug = random_affine(rng if rng is not None else self._rng(), s, self.augmentation)
        src_to_net = affine_compose(aug, w.matrix)
        cache_to_net = affine_compose(src_to_net, self.context_window(i).inverse)
        rgb = None if rgb is None else warp(rgb, cache_to_net, s)
        depth = None if depth is None else warp(depth, cache_to_net, s)
        return rgb, depth, geometry.transform(self.items[i].grasps, src_to_net), src_to_net

    # ------------------------------------------------------------ camera-aware view

    #: intrinsics of the dataset's camera where items carry no camera file (class default)
    default_camera: dict | None = None
    #: the depth files hold range (distance from the camera centre), not z-depth
    depth_is_range: bool = False

    def camera(self, i: int):
        """Intrinsics of item ``i``: ``<prefix>_camera.json`` beside its label file, else
        ``camera.json`` in its folder, else the dataset's :attr:`default_camera`."""
        from egagrasp.camera import CameraIntrinsics

        path = self._camera_file(i)
        if path is not None:
            try:
                k = CameraIntrinsics.from_json(path)
            except ValueError as exc:  # a FileError: training's skip wrapper counts it
                raise io.FileError(str(exc), path, "unreadable_file") from None
            # the shared frame check (an InputError naming the file: counted and skipped in
            # training; fx = 1e-6 would otherwise ask the view for petabytes)
            return checks.check_intrinsics(k, k.width, k.height, owner=f"camera file {path}",
                                           key=f"camera file {path}: {{}}", path=path)
        if self.default_camera is not None:
            return CameraIntrinsics.from_dict(self.default_camera)
        raise DatasetError(f"item {self.items[i].item_id}: a camera-aware (topdown) model needs "
                           f"the camera intrinsics: none found ({self._camera_candidates(i)[0]} "
                           "or a camera.json beside it)")

    def _camera_candidates(self, i: int) -> list[Path]:
        label = self.items[i].label
        name = label.name
        prefix = name[: -len("_grasps.txt")] if name.endswith("_grasps.txt") else None
        return ([label.with_name(f"{prefix}_camera.json")] if prefix else []) + \
            [label.with_name("camera.json")]

    def _camera_file(self, i: int) -> Path | None:
        return next((p for p in self._camera_candidates(i) if p.is_file()), None)

    def topdown_grasps(self, i: int) -> np.ndarray:
        """Item ``i``'s labels (N, 5) in the pixels of its cached top-down view."""
        return np.asarray(self.arrays(i)["grasps"], dtype=np.float64).reshape(-1, 5)

    def _build_topdown(self, i: int) -> dict[str, np.ndarray]:
        from egagrasp.topdown import range_to_z

        it = self.items[i]
        raw = self.load_raw(i)
        k = self.camera(i)
        if raw.depth is None:
            raise DatasetError(f"item {it.item_id}: the top-down view needs depth")
        try:  # the view exactly as the inference path builds it (the support fit's seed: 0)
            view = make_input(raw.rgb if needs_rgb(self.prep) else None, raw.depth, self.prep,
                              k, depth_is_range=self.depth_is_range).view
        except ValueError as exc:
            raise DatasetError(f"item {it.item_id} ({it.depth or it.pcd}): {exc}") from exc
        z = range_to_z(raw.depth, view.intrinsics) if self.depth_is_range else raw.depth
        heights = view.label_heights(raw.grasps, z)
        g = view.grasps_from_source(raw.grasps, heights)
        g = g[np.isfinite(g).all(axis=1)]
        arrays = {"depth": view.height.astype(np.float32), "grasps": g.astype(np.float32)}
        if it.negatives is not None and len(it.negatives):
            n = view.grasps_from_source(it.negatives, view.label_heights(it.negatives, z))
            arrays["negatives"] = n[np.isfinite(n).all(axis=1)].astype(np.float32)
        if view.rgb is not None:
            arrays["rgb"] = view.rgb
        return arrays

    def _view_topdown(self, i: int, rng: np.random.Generator | None = None
                      ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray, np.ndarray]:
        """Top-down crop: around the labels (evaluation) or, augmented, around one random
        label with any rotation, ±15 % scale and a shift of up to a quarter of the crop; with
        the augmentation's ``colour_dropout = p`` the colour is replaced by grey with
        probability p (so an RGB-D model also learns to grasp from depth alone); with
        ``colour_jitter = s`` every training crop's colour is changed
        (:func:`~egagrasp.data.augment.colour_jitter` of strength s); with
        ``crop_anywhere = p`` a crop is centred anywhere in the view with probability p
        instead of on a label (:class:`~egagrasp.data.augment.Augmentation`)."""
        from egagrasp.data.augment import view_affine

        a = self.arrays(i)
        s = self.prep.input_size
        g = self.topdown_grasps(i)
        w = self.window(i)
        m = w.matrix
        centres = g if len(g) else np.asarray(a.get("negatives", np.zeros((0, 5))))
        if self.augmentation is not None and len(centres):
            rng = rng if rng is not None else self._rng()
            cx, cy = centres[int(rng.integers(len(centres))), :2]
            anywhere = self.augmentation.crop_anywhere
            # (not for partial labels — a robot's attempts: far from the tried grasp nothing
            # is known, such a crop would carry no loss)
            if anywhere > 0 and not self.items[i].partial and rng.random() < anywhere:
                # a crop anywhere in the view: the network searches whole views at run time,
                # so it must also see walls, bins and the robot far from any label
                # (the crop inside the view where it fits, so its edges and corners — where
                # walls and robot parts stand — are seen as often as its middle)
                hh, ww = a["depth"].shape
                lo_x, lo_y = min((s - 1) / 2, (ww - 1) / 2), min((s - 1) / 2, (hh - 1) / 2)
                cx = float(rng.uniform(lo_x, ww - 1 - lo_x))
                cy = float(rng.uniform(lo_y, hh - 1 - lo_y))
            m = CropWindow(int(round(cx - (s - 1) / 2)), int(round(cy - (s - 1) / 2)), s,
                           s).matrix
            aug = view_affine(s, float(rng.uniform(-np.pi, np.pi)),
                              float(np.exp(rng.uniform(np.log(0.87), np.log(1.15)))),
                              tuple(float(v) for v in rng.uniform(-s / 4, s / 4, 2)))
            m = affine_compose(aug, m)
        rgb = None if a.get("rgb") is None else warp(a["rgb"], m, s)
        drop = self.augmentation.colour_dropout if self.augmentation is not None else 0.0
        if rgb is not None and self.augmentation is not None and drop > 0:
            rng = rng if rng is not None else self._rng()
            if rng.random() < drop:  # colour dropout: a flat grey image (0 after the mean)
                rgb = np.full_like(rgb, 128)
        jitter = self.augmentation.colour_jitter if self.augmentation is not None else 0.0
        if rgb is not None and self.augmentation is not None and jitter > 0:
            from egagrasp.data.augment import colour_jitter

            rng = rng if rng is not None else self._rng()
            rgb = colour_jitter(rgb, rng, jitter)
        depth = warp(a["depth"], m, s)
        return rgb, depth, geometry.transform(g, m), m

    def sample(self, i: int, rng: np.random.Generator | None = None) -> dict:
        """Item ``i`` as the training contract's dict (augmented with ``rng`` — default the
        dataset's per-worker generator — when the dataset augments)."""
        i = int(i)
        rgb, depth, grasps, m = self.view(i, rng)
        x = to_network_input(rgb, depth, self.prep)
        s = self.prep.input_size
        q, cos, sin, width = draw_targets(grasps, (s, s), width_scale=self.prep.width_scale)
        out = {
            "x": torch.from_numpy(x),
            "quality": torch.from_numpy(q[None]),
            "cos": torch.from_numpy(cos[None]),
            "sin": torch.from_numpy(sin[None]),
            "width": torch.from_numpy(width[None]),
            "index": i,
        }
        if self.extra_targets:
            neg = self.negatives_view(i, m)
            neg_map = draw_targets(neg, (s, s))[0]
            known = (known_region(np.concatenate([grasps, neg]), (s, s))
                     if self.items[i].partial else np.ones((s, s), np.float32))
            out["neg"] = torch.from_numpy(neg_map[None])
            out["known"] = torch.from_numpy(known[None])
        return out

    def negatives_view(self, i: int, matrix: np.ndarray) -> np.ndarray:
        """Item ``i``'s failed grasps (N, 5) in the pixels ``matrix`` maps to (the matrix
        :meth:`view` returned)."""
        it = self.items[i]
        if it.negatives is None or not len(it.negatives):
            return np.zeros((0, 5))
        if self.prep.view == "topdown":
            n = np.asarray(self.arrays(i).get("negatives", np.zeros((0, 5))), np.float64)
            return geometry.transform(n.reshape(-1, 5), matrix)
        return geometry.transform(it.negatives, matrix)

    def subset(self, indices) -> ImageGraspDataset:
        """The same dataset (preprocessing, augmentation, cache) restricted to the items
        ``indices``, renumbered 0…n−1 in that order: e.g. a fold's training part cut down to
        a few frames (``train --cross-validate K --train-frames N``)."""
        import copy

        out = copy.copy(self)
        out.items = [self.items[int(i)] for i in indices]
        out.item_ids = [it.item_id for it in out.items]
        out.object_ids = [it.object_id for it in out.items]
        out.extra_targets = any(it.negatives is not None or it.partial for it in out.items)
        out._windows, out._gen, out._rng_key = {}, None, None
        return out

    def __getitem__(self, i: int) -> dict:
        if not -len(self) <= int(i) < len(self):
            raise IndexError(f"index {i} out of range for {len(self)} items")
        return self.sample(int(i) % len(self))

    def __repr__(self) -> str:
        aug = self.augmentation.to_dict() if self.augmentation else None
        return (f"{type(self).__name__}({len(self)} items, {len(set(self.object_ids))} objects, "
                f"input {self.prep.input_size}, crop {self.prep.crop}/{self.prep.crop_size}, "
                f"augment={aug}, skipped={dict(self.skipped)})")
