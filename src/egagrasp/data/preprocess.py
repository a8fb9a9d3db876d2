"""Camera frame → network input: crop window or top-down view, holes, normalisation, stacking.

:func:`make_input` is the one function every path takes from a frame to the network (the
:class:`~egagrasp.engine.predict.Predictor` — and through it evaluation, the simulator's
planners and the robot — and the datasets), driven by the model's
:class:`~egagrasp.preprocessing.Preprocessing`.  It returns a :class:`NetworkInput`: the
input before normalisation (what a dataset caches), ``tensor()`` (the network input) and
``to_source(grasps)`` (network pixels → the frame's).  Crop models (``view='crop'``) take a
:class:`CropWindow`, whose exact 2×3 affine maps source pixels to network pixels (``matrix``)
and back (``inverse``); camera-aware models (``view='topdown'``) take the whole metric view of
:func:`egagrasp.topdown.topdown_view`, built with the camera's intrinsics.

Pixel convention (OpenCV's): integer coordinates are pixel *centres*; pixel ``i`` covers
[i − ½, i + ½).  A square crop of ``size`` source pixels starting at integer column/row
``(x0, y0)`` resized to ``output`` pixels maps source u to network (u − x0 + ½)·s − ½ with
s = output / size, which is exactly what ``cv2.resize`` does — so the images and the matrix
agree to floating-point precision.

Order of operations: crop/resize (holes excluded from the averaging) → fill holes at the
output resolution → normalise (depth − mean clipped to ±1; rgb/255 − mean) → stack channels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from egagrasp.grasp import geometry
from egagrasp.preprocessing import Preprocessing

if TYPE_CHECKING:
    from egagrasp.topdown import TopDownView, Workspace

# ----------------------------------------------------------------------- affine helpers


def affine_compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """2×3 affine of ``a ∘ b`` (apply ``b`` first, then ``a``)."""
    a3 = np.vstack([np.asarray(a, np.float64), [0.0, 0.0, 1.0]])
    b3 = np.vstack([np.asarray(b, np.float64), [0.0, 0.0, 1.0]])
    return (a3 @ b3)[:2]


def affine_invert(m: np.ndarray) -> np.ndarray:
    """Inverse of a 2×3 affine."""
    m3 = np.vstack([np.asarray(m, np.float64), [0.0, 0.0, 1.0]])
    return np.linalg.inv(m3)[:2]


def apply_affine_points(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (…, 2) as (x, y) through a 2×3 affine."""
    m = np.asarray(m, np.float64)
    return np.asarray(pts, np.float64) @ m[:, :2].T + m[:, 2]


# -------------------------------------------------------------------------- crop window


@dataclass(frozen=True)
class CropWindow:
    """A square crop of the source image resized to the network input.

    Attributes:
        x0, y0: source column/row of the crop's top-left pixel (integers; may be negative or
            run past the image, the outside is padded by edge replication).
        size: crop side in source pixels.
        output: side of the resized result in network pixels.
    """

    x0: int
    y0: int
    size: int
    output: int

    @property
    def scale(self) -> float:
        """Network pixels per source pixel."""
        return self.output / self.size

    @property
    def centre(self) -> tuple[float, float]:
        """Crop centre (x, y) in source pixels."""
        h = (self.size - 1) / 2
        return self.x0 + h, self.y0 + h

    @property
    def matrix(self) -> np.ndarray:
        """2×3 affine, source pixels → network pixels."""
        s = self.scale
        return np.array([[s, 0.0, s * (0.5 - self.x0) - 0.5],
                         [0.0, s, s * (0.5 - self.y0) - 0.5]])

    @property
    def inverse(self) -> np.ndarray:
        """2×3 affine, network pixels → source pixels."""
        s = self.scale
        return np.array([[1 / s, 0.0, (0.5 / s) + self.x0 - 0.5],
                         [0.0, 1 / s, (0.5 / s) + self.y0 - 0.5]])

    def to_network(self, grasps: np.ndarray) -> np.ndarray:
        """Grasps (N, 5) in source pixels → network pixels."""
        return geometry.transform(grasps, self.matrix)

    def to_source(self, grasps: np.ndarray) -> np.ndarray:
        """Grasps (N, 5) in network pixels → source pixels."""
        return geometry.transform(grasps, self.inverse)

    def expanded(self, pad: int, output: int) -> CropWindow:
        """The window grown by ``pad`` source pixels on every side, resized to ``output``."""
        return CropWindow(self.x0 - pad, self.y0 - pad, self.size + 2 * pad, output)

    def apply(self, image: np.ndarray, interpolation: str = "area") -> np.ndarray:
        """Crop + resize an H×W(×C) image to ``output``² (``area`` | ``linear`` | ``nearest``).

        ``area`` averages when shrinking (no aliasing) and is linear when enlarging.
        """
        crop = _padded_crop(image, self.x0, self.y0, self.size)
        if crop.shape[0] == self.output:
            return np.ascontiguousarray(crop)
        if interpolation == "nearest":
            flag = cv2.INTER_NEAREST_EXACT
        elif interpolation == "area" and self.output < self.size:
            flag = cv2.INTER_AREA
        else:
            flag = cv2.INTER_LINEAR
        out = cv2.resize(crop, (self.output, self.output), interpolation=flag)
        if image.ndim == 3 and out.ndim == 2:
            out = out[:, :, None]
        return out


def _padded_crop(image: np.ndarray, x0: int, y0: int, size: int) -> np.ndarray:
    """image[y0:y0+size, x0:x0+size] with edge replication where the window leaves it."""
    h, w = image.shape[:2]
    top, left = max(0, -y0), max(0, -x0)
    bottom, right = max(0, y0 + size - h), max(0, x0 + size - w)
    ys, xs = max(0, y0), max(0, x0)
    crop = image[ys:min(h, y0 + size), xs:min(w, x0 + size)]
    if top or left or bottom or right:
        if crop.size == 0:
            raise ValueError(f"crop window ({x0}, {y0}, size {size}) lies outside the "
                             f"{w}×{h} image")
        crop = cv2.copyMakeBorder(np.ascontiguousarray(crop), top, bottom, left, right,
                                  cv2.BORDER_REPLICATE)
        if image.ndim == 3 and crop.ndim == 2:
            crop = crop[:, :, None]
    return crop


def gt_centre(grasps: np.ndarray) -> tuple[float, float]:
    """Mean of the grasp centres (x, y): the reference codebases' crop centre (label leakage)."""
    g = geometry.as_grasps(grasps)
    if len(g) == 0:
        raise ValueError("crop='gt' needs at least one ground-truth grasp")
    return float(g[:, geometry.X].mean()), float(g[:, geometry.Y].mean())


def crop_window(shape: tuple[int, ...], prep: Preprocessing,
                centre: tuple[float, float] | None = None) -> CropWindow:
    """The crop window of a source image of ``shape`` (H, W[, …]) under ``prep``.

    ``crop_size`` = ``prep.crop_size`` or, when ``None``, the image's short side.  The window
    is centred on ``centre`` (x, y) — the image centre by default; with ``prep.crop == 'gt'``
    a centre is required (pass :func:`gt_centre` of the labels).  The top-left corner is
    rounded to whole pixels and, when the crop fits, clamped inside the image (as the
    reference does), so nothing is padded unless the crop is larger than the image.
    """
    h, w = int(shape[0]), int(shape[1])
    size = int(prep.crop_size) if prep.crop_size is not None else min(h, w)
    if size <= 0:
        raise ValueError(f"crop_size must be positive, got {size}")
    if centre is None:
        if prep.crop == "gt":
            raise ValueError(
                "crop='gt' centres the crop on the ground-truth grasps: pass centre= "
                "(gt_centre(grasps)); at inference there is no ground truth, use "
                "prep.replace(crop='center')")
        centre = ((w - 1) / 2, (h - 1) / 2)
    cx, cy = float(centre[0]), float(centre[1])
    x0 = int(np.floor(cx - (size - 1) / 2 + 0.5))
    y0 = int(np.floor(cy - (size - 1) / 2 + 0.5))
    if size <= w:
        x0 = min(max(x0, 0), w - size)
    if size <= h:
        y0 = min(max(y0, 0), h - size)
    return CropWindow(x0, y0, size, int(prep.input_size))


# ------------------------------------------------------------------------ depth holes


def resize_depth(depth: np.ndarray, window: CropWindow) -> np.ndarray:
    """Crop/resize depth through ``window`` without letting holes (NaN) bleed into values.

    Valid pixels are averaged (area) or interpolated (linear) with hole pixels given zero
    weight; output pixels with no valid source are NaN.
    """
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d)
    if valid.all():
        return window.apply(d, "area")
    num = window.apply(np.where(valid, d, 0.0).astype(np.float32), "area")
    den = window.apply(valid.astype(np.float32), "area")
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    out[den < 1e-3] = np.nan
    return out


def fill_depth_holes(depth: np.ndarray, max_side: int = 256) -> np.ndarray:
    """Inpaint holes (NaN, 0, negative) of an H×W depth image (metres); returns float32.

    ``cv2.inpaint`` (Navier–Stokes, radius 1) runs on a copy shrunk to at most ``max_side``
    pixels (holes excluded from the shrinking); its result replaces only the hole pixels, so
    valid measurements are kept as they are.  Raises ValueError if no pixel is valid.
    """
    d = np.array(depth, dtype=np.float32, copy=True)
    with np.errstate(invalid="ignore"):
        holes = ~(d > 0)
    if not holes.any():
        return d
    if holes.all():
        raise ValueError("depth has no valid pixel (all NaN/0): nothing to fill holes from")
    h, w = d.shape
    small_side = max(h, w)
    if small_side > max_side:
        f = max_side / small_side
        sw, sh = max(1, round(w * f)), max(1, round(h * f))
        v = (~holes).astype(np.float32)
        num = cv2.resize(np.where(holes, 0.0, d).astype(np.float32), (sw, sh),
                         interpolation=cv2.INTER_AREA)
        den = cv2.resize(v, (sw, sh), interpolation=cv2.INTER_AREA)
        with np.errstate(invalid="ignore", divide="ignore"):
            small = num / den
        small_holes = den < 1e-3
        small[small_holes] = 0.0
    else:
        small, small_holes = np.where(holes, 0.0, d).astype(np.float32), holes
    if small_holes.any():
        # inpaint works on values of order 1: scale by the largest depth, then back
        scale = float(np.abs(small[~small_holes]).max()) or 1.0
        small = cv2.inpaint(small / scale, small_holes.astype(np.uint8), 1,
                            cv2.INPAINT_NS) * scale
    if small.shape != d.shape:
        small = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    d[holes] = small[holes]
    return d


# -------------------------------------------------------------------- normalisation


def normalise_depth(depth: np.ndarray, prep: Preprocessing) -> np.ndarray:
    """``mean_clip``: depth − mean(depth) clipped to [−1, 1]; ``none``: metres as they are.

    Remaining holes (NaN, only when ``fill_holes`` is off) become 0 = the mean depth.
    """
    d = np.asarray(depth, dtype=np.float32)
    if prep.depth_norm == "height":  # top-down views: height above the support plane (m)
        return np.nan_to_num(np.clip(d, -0.05, 0.35) * np.float32(10.0), nan=0.0)
    if prep.depth_norm == "mean_clip":
        valid = np.isfinite(d)
        mean = float(d[valid].mean()) if valid.any() else 0.0
        d = np.clip(d - np.float32(mean), -1.0, 1.0)
    return np.nan_to_num(d, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32, copy=False)


def normalise_rgb(rgb: np.ndarray, prep: Preprocessing) -> np.ndarray:
    """H×W×3 uint8 → float32 ``rgb/255 − mean(rgb/255)`` (``mean``) or ``rgb/255`` (``none``)."""
    x = np.asarray(rgb, dtype=np.float32) * np.float32(1 / 255)
    if prep.rgb_norm == "mean":
        x -= np.float32(x.mean())
    return x


def needs_depth(prep: Preprocessing) -> bool:
    return "d" in prep.channels


def needs_rgb(prep: Preprocessing) -> bool:
    return "rgb" in prep.channels


def stack_channels(depth: np.ndarray | None, rgb: np.ndarray | None,
                   prep: Preprocessing) -> np.ndarray:
    """Normalised depth (S×S) and rgb (S×S×3) → C×S×S float32 in ``prep.channels`` order.

    ``drgb`` = depth, R, G, B (the reference order); ``rgbd``; ``d``; ``rgb``.
    """
    planes: list[np.ndarray] = []
    for part in ("d", "rgb") if prep.channels.startswith("d") else ("rgb", "d"):
        if part not in prep.channels:
            continue
        if part == "d":
            if depth is None:
                raise ValueError(f"channels={prep.channels!r} needs depth")
            planes.append(np.asarray(depth, np.float32)[None])
        else:
            if rgb is None:
                raise ValueError(f"channels={prep.channels!r} needs rgb")
            planes.append(np.moveaxis(np.asarray(rgb, np.float32), -1, 0))
    return np.ascontiguousarray(np.concatenate(planes, axis=0), dtype=np.float32)


# -------------------------------------------------------------------------- one entry


def check_inputs(rgb: np.ndarray | None, depth: np.ndarray | None,
                 prep: Preprocessing, holes_to_nan: bool = True
                 ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Validate (and convert) raw inputs; returns (rgb uint8 H×W×3 | None, depth float32 | None).

    Depth holes (0, negative, non-finite) become NaN (``holes_to_nan``; a top-down view
    reads them as holes itself, so its path skips the full-frame rewrite).  Errors say what
    to pass instead.
    """
    if needs_depth(prep) and depth is None:
        raise ValueError(f"this model's input ({prep.channels!r}) needs depth, got depth=None")
    if needs_rgb(prep) and rgb is None:
        raise ValueError(f"this model's input ({prep.channels!r}) needs rgb, got rgb=None")
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be H×W×3, got shape {rgb.shape}")
        if rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be uint8 (0–255), got {rgb.dtype}")
    if depth is not None:
        depth = np.asarray(depth)
        if depth.ndim == 3 and depth.shape[2] == 1:
            depth = depth[:, :, 0]
        if depth.ndim != 2:
            raise ValueError(f"depth must be H×W, got shape {depth.shape}")
        if depth.dtype.kind in "ui":
            raise ValueError(f"depth must be float metres, got {depth.dtype} "
                             "(integer depth is usually millimetres: pass depth / 1000)")
        depth = np.asarray(depth, dtype=np.float32)
        if not holes_to_nan:
            # the largest reading, NaN ignored (one pass, no mask): > 0 = some valid pixel
            if depth.size == 0 or not np.fmax.reduce(depth, axis=None) > 0:
                raise ValueError(f"depth {depth.shape} has no valid pixel (all NaN/0)")
            return _checked_pair(rgb, depth)
        with np.errstate(invalid="ignore"):
            valid = depth > 0
        if not valid.any():
            raise ValueError(f"depth {depth.shape} has no valid pixel (all NaN/0)")
        if not valid.all():
            depth = np.where(valid, depth, np.float32(np.nan))
    return _checked_pair(rgb, depth)


def _checked_pair(rgb: np.ndarray | None, depth: np.ndarray | None
                  ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(rgb, depth) once their pixels are known to be the same."""
    if rgb is not None and depth is not None and rgb.shape[:2] != depth.shape:
        raise ValueError(f"rgb shape {rgb.shape[:2]} and depth shape {depth.shape} differ: "
                         "register/resize them to the same pixels first")
    return rgb, depth


def crop_inputs(rgb: np.ndarray | None, depth: np.ndarray | None, window: CropWindow,
                prep: Preprocessing) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Crop/resize checked inputs through ``window``; fills depth holes if ``prep.fill_holes``.

    Returns (rgb uint8 output²×3 | None, depth float32 output² | None), not yet normalised.
    """
    rgb_c = window.apply(rgb, "area") if rgb is not None and needs_rgb(prep) else None
    depth_c = None
    if depth is not None and needs_depth(prep):
        depth_c = resize_depth(depth, window)
        if prep.fill_holes:
            if not np.isfinite(depth_c).any():
                raise ValueError("depth has no valid pixel inside the crop window "
                                 f"(x0={window.x0}, y0={window.y0}, size={window.size})")
            depth_c = fill_depth_holes(depth_c)
    return rgb_c, depth_c


def to_network_input(rgb: np.ndarray | None, depth: np.ndarray | None,
                     prep: Preprocessing) -> np.ndarray:
    """Cropped rgb/depth at network size → normalised, stacked C×S×S float32."""
    d = normalise_depth(depth, prep) if depth is not None and needs_depth(prep) else None
    c = normalise_rgb(rgb, prep) if rgb is not None and needs_rgb(prep) else None
    return stack_channels(d, c, prep)


#: the networks' total stride: a top-down view is padded to a multiple of it
STRIDE = 32


@dataclass(frozen=True)
class NetworkInput:
    """One frame as the network sees it, before normalisation, and the way back to the frame.

    Attributes:
        rgb: H×W×3 uint8 at network pixels, or None (the model takes no colour).
        depth: H×W float32 at network pixels, or None (an RGB-only model): crop models,
            metres with holes filled (``fill_holes``); top-down models, the view's height above
            the support (m).
        window: crop models: the crop, source pixels → network pixels; top-down models: the
            identity on the view (side max(H, W)).
        prep: the preprocessing it was made with.
        view: the :class:`~egagrasp.topdown.TopDownView` of a top-down model, else None.
    """

    rgb: np.ndarray | None
    depth: np.ndarray | None
    window: CropWindow
    prep: Preprocessing
    view: TopDownView | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the input before padding."""
        if self.view is not None:
            return self.view.shape
        a = self.depth if self.depth is not None else self.rgb
        return int(a.shape[0]), int(a.shape[1])

    def tensor(self) -> np.ndarray:
        """The network input: normalised, stacked C×H×W float32 (:func:`to_network_input`);
        a top-down view padded at the bottom and right by edge replication to a multiple of
        :data:`STRIDE` (the whole view is searched)."""
        rgb, depth = self.rgb, self.depth
        if self.view is not None:
            h, w = self.shape
            pad = ((0, -(-h // STRIDE) * STRIDE - h), (0, -(-w // STRIDE) * STRIDE - w))
            if self.prep.channels == "d" and self.prep.depth_norm == "height":
                return _height_input(depth, pad)
            depth = np.pad(depth, pad, mode="edge")
            if needs_rgb(self.prep):
                if rgb is None:
                    raise ValueError(f"channels={self.prep.channels!r} needs rgb")
                rgb = np.pad(rgb, (*pad, (0, 0)), mode="edge")
        return to_network_input(rgb, depth, self.prep)

    def to_source(self, grasps: np.ndarray) -> np.ndarray:
        """Grasps (N, 5) in network pixels → source-image pixels: through the crop window's
        exact inverse, or lifted to the view's height and projected into the camera
        (:meth:`~egagrasp.topdown.TopDownView.grasps_to_source`)."""
        if self.view is not None:
            return self.view.grasps_to_source(grasps)
        return self.window.to_source(grasps)


def _height_input(height: np.ndarray, pad: tuple[tuple[int, int], tuple[int, int]]
                  ) -> np.ndarray:
    """A depth-only top-down input in one array: :func:`normalise_depth` (``height``) of
    the view written straight into the padded 1×H×W result, then the edge rows and columns
    replicated (element-wise, so the same values as padding first)."""
    h, w = height.shape
    out = np.empty((1, h + pad[0][1], w + pad[1][1]), np.float32)
    core = out[0, :h, :w]
    np.clip(height, -0.05, 0.35, out=core)
    core *= np.float32(10.0)
    np.nan_to_num(core, copy=False, nan=0.0)
    out[0, :h, w:] = core[:, w - 1:w]
    out[0, h:] = out[0, h - 1:h]
    return out


def make_input(rgb: np.ndarray | None, depth: np.ndarray | None, prep: Preprocessing,
               camera: Any = None, workspace: Workspace | None = None, *,
               window: CropWindow | None = None, depth_is_range: bool = False,
               table: Any = None) -> NetworkInput:
    """A camera frame → the network's input and the way back to the frame's pixels: the one
    path the :class:`~egagrasp.engine.predict.Predictor` and the datasets take.

    Args:
        rgb: H×W×3 uint8 RGB, or None for depth-only models.
        depth: H×W float metres (z-depth, or range with ``depth_is_range``); NaN/0/negative
            = hole.  None only for RGB-only crop models.
        prep: the model's :class:`~egagrasp.preprocessing.Preprocessing`.
        camera: top-down models: the intrinsics (:class:`~egagrasp.camera.CameraIntrinsics`
            or its dict, as camera.json holds it); required.  Crop models ignore it.
        workspace: top-down models: the :class:`~egagrasp.topdown.Workspace` to search.
        window: crop models: the crop to take instead of ``prep``'s centre crop (e.g. one
            centred on the labels, ``crop_window(shape, prep, gt_centre(grasps))``, or a
            dataset's crop grown by the augmentation margin).
        depth_is_range: top-down models: ``depth`` holds distances from the camera centre
            (Cornell's d.tiff), not z-depth.
        table: top-down models: a :class:`~egagrasp.topdown.PlaneCache` of a fixed camera
            (the planner's): its kept support plane is reused where the frame passes its
            check.  None (the datasets' frames are unrelated) = fit every frame.

    Returns:
        a :class:`NetworkInput`: ``.tensor()`` is the network input, ``.to_source(grasps)``
        maps network-pixel grasps back to the frame.  A dataset caches its ``rgb`` and
        ``depth`` (augmentation warps them before :func:`to_network_input` normalises).

    Raises:
        ValueError: what :func:`check_inputs` refuses, no intrinsics for a top-down model, or
            a frame :func:`~egagrasp.topdown.topdown_view` cannot build a view of.
    """
    rgb, depth = check_inputs(rgb, depth, prep, holes_to_nan=prep.view != "topdown")
    if prep.view == "topdown":
        return _view_input(rgb, depth, prep, camera, workspace, depth_is_range, table)
    if window is None:
        window = crop_window(rgb.shape if rgb is not None else depth.shape, prep)
    rgb_c, depth_c = crop_inputs(rgb, depth, window, prep)
    return NetworkInput(rgb_c, depth_c, window, prep)


def _view_input(rgb: np.ndarray | None, depth: np.ndarray | None, prep: Preprocessing,
                camera: Any, workspace: Workspace | None, depth_is_range: bool,
                table: Any = None) -> NetworkInput:
    """Checked inputs of a top-down model → its :class:`NetworkInput` (the whole view)."""
    # imported at each call (not at the top): ``egagrasp bench camera`` and the tests swap
    # the reference view builder in as ``egagrasp.topdown.topdown_view``
    from egagrasp.camera import CameraIntrinsics
    from egagrasp.topdown import topdown_view

    if depth is None:
        raise ValueError("a camera-aware (topdown) model needs depth")
    if camera is None:
        raise ValueError("this model is camera-aware (view='topdown'): pass the camera "
                         "intrinsics (camera=…, or --camera camera.json)")
    k = camera if isinstance(camera, CameraIntrinsics) else CameraIntrinsics.from_dict(
        dict(camera))
    # ``table`` only when given: the reference view builder swapped in has no such option
    view = topdown_view(depth, k, rgb if needs_rgb(prep) else None,
                        resolution=prep.resolution, depth_is_range=depth_is_range,
                        workspace=workspace, ground=prep.ground,
                        **({} if table is None else {"table": table}))
    side = max(view.shape)
    return NetworkInput(view.rgb, view.height, CropWindow(0, 0, side, side), prep, view)
