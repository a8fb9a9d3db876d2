"""The one inference path: camera image (RGB and/or depth) → ranked grasps in its own pixels.

>>> predictor = Predictor(models.load("best.pt"))
>>> rgb, depth, K = read_frame("color.png", "depth.png", "camera.json")
>>> p = predictor.predict(rgb, depth, top_k=5)
>>> p.grasps[0]        # x, y (source px), angle (rad), opening, jaw (source px)

Steps: :func:`egagrasp.data.preprocess.make_input` (crop window or top-down view, holes,
normalisation, the model's own :class:`~egagrasp.preprocessing.Preprocessing`: the datasets'
path too) → the network → the four maps → :func:`egagrasp.grasp.postprocess.detect_grasps` →
grasps mapped back to the source image (``NetworkInput.to_source``: the crop window's exact
inverse, or the top-down view's projection into the camera).

The network is any *backend*: a ``torch.nn.Module`` (wrapped by :class:`TorchBackend`) or any
object with ``__call__(x) -> (quality, cos, sin, width)`` taking a float32 NumPy array
1×C×S×S and returning four maps of shape S×S, 1×S×S or 1×1×S×S (NumPy or torch), so an ONNX
or TensorRT runtime plugs in without touching the rest.  Such a backend must carry a
``preprocessing`` attribute or be given ``preprocessing=``.
"""

from __future__ import annotations

import inspect
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from egagrasp.data.frames import read_frame  # the frame files' reader, for callers
from egagrasp.data.preprocess import CropWindow, NetworkInput, crop_window, make_input
from egagrasp.grasp import geometry
from egagrasp.grasp.gripper import widen_until_clear
from egagrasp.grasp.postprocess import detect_grasps
from egagrasp.preprocessing import Preprocessing

__all__ = ["Prediction", "Predictor", "TorchBackend", "load_model", "read_frame"]

#: options of :func:`detect_grasps` a ``postprocess`` dict may set
POSTPROCESS_OPTIONS = tuple(
    name for name in inspect.signature(detect_grasps).parameters
    if name not in ("quality", "cos", "sin", "width", "width_scale", "top_k"))


@dataclass
class Prediction:
    """Grasps of one frame, best first, and everything needed to draw or check them.

    Attributes:
        grasps: (K, 5) ``x, y, angle, opening, jaw`` in *source-image* pixels (angle in rad).
        grasps_net: (K, 5) the same grasps in network-input pixels.
        scores: (K,) blurred quality at each grasp (the ranking score, ≈ [0, 1]).
        quality, cos, sin, width: the raw network maps, float32 S×S (S = input size); width is
            the opening divided by ``width_scale`` (network pixels).
        window: the crop window; ``window.matrix`` maps source → network pixels.
        width_scale: network pixels of a width value of 1.0.
        ms_preprocess, ms_network, ms_postprocess: wall-clock times of the three steps (ms);
            post-processing includes the mapping back to the source image.
        view: the :class:`~egagrasp.topdown.TopDownView` of camera-aware (``topdown``) models
            (the maps are then in its pixels and ``window`` is the identity on it), else None.
    """

    grasps: np.ndarray
    grasps_net: np.ndarray
    scores: np.ndarray
    quality: np.ndarray
    cos: np.ndarray
    sin: np.ndarray
    width: np.ndarray
    window: CropWindow
    width_scale: float
    ms_preprocess: float
    ms_network: float
    ms_postprocess: float
    view: Any = None

    @property
    def angle(self) -> np.ndarray:
        """Grasp angle map (rad, [-π/2, π/2)), ½·atan2(sin 2θ, cos 2θ), S×S."""
        return geometry.wrap_angle(0.5 * np.arctan2(self.sin, self.cos)).astype(np.float32)

    @property
    def opening(self) -> np.ndarray:
        """Gripper opening map in network pixels (width · width_scale, clipped at 0), S×S."""
        return np.maximum(self.width, 0.0) * np.float32(self.width_scale)

    @property
    def best(self) -> np.ndarray | None:
        """The best grasp (5,) in source pixels, or None when nothing passed the threshold."""
        return self.grasps[0] if len(self.grasps) else None

    @property
    def ms_total(self) -> float:
        return self.ms_preprocess + self.ms_network + self.ms_postprocess


class TorchBackend:
    """A torch grasp network as a backend: float32 1×C×S×S NumPy in, four S×S maps out.

    A :class:`~egagrasp.models.base.GraspNet` is replaced once by its
    ``egagrasp.models.optimize_for_inference`` copy (same maps, faster; the model passed in is
    not modified); any other module is put in eval mode in place.
    """

    name = "torch"

    def __init__(self, model: Any, device: str | Any = "cpu", optimize: bool = True) -> None:
        import torch

        from egagrasp.models.base import GraspNet

        self.device = torch.device(device)
        optimise = _optimizer()
        if optimize and optimise is not None and isinstance(model, GraspNet):
            net = optimise(model)  # an eval-only copy; ``model`` is left as it is
        else:
            net = model.eval()
        self.model = net.to(self.device).eval()

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        import torch

        with torch.inference_mode():
            t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).to(self.device)
            out = self.model(t)
            return tuple(o.float().cpu().numpy() for o in out)  # .cpu() synchronises


def _optimizer() -> Callable[[Any], Any] | None:
    """``egagrasp.models.optimize_for_inference`` when this installation has it."""
    try:
        from egagrasp.models import optimize_for_inference
    except ImportError:
        try:
            from egagrasp.models.optimize import optimize_for_inference
        except ImportError:
            return None
    return optimize_for_inference


def _map(m: Any, name: str, size: int | tuple[int, int]) -> np.ndarray:
    if type(m).__module__.startswith("torch"):
        m = m.detach().to("cpu").float().numpy()
    a = np.asarray(m, dtype=np.float32)
    while a.ndim > 2 and a.shape[0] == 1:
        a = a[0]
    hw = (size, size) if isinstance(size, int) else tuple(size)
    if a.shape != hw:
        raise ValueError(f"the backend's {name} map has shape {np.shape(m)}; expected "
                         f"{hw[0]}×{hw[1]} (or 1×1×{hw[0]}×{hw[1]}) for that input")
    return a


def _check_image(value: Any, name: str, kind: str) -> np.ndarray | None:
    """Shape/dtype checks with the argument's name (make_input converts the rest)."""
    if value is None:
        return None
    if not isinstance(value, np.ndarray):
        raise ValueError(f"{name} must be a NumPy array, got {type(value).__name__}")
    if kind == "rgb":
        if value.ndim != 3 or value.shape[2] != 3:
            raise ValueError(f"{name} must be an H×W×3 RGB image, got shape {value.shape}")
        if value.dtype != np.uint8:
            raise ValueError(f"{name} must be uint8 (0–255), got {value.dtype}")
    else:
        if not (value.ndim == 2 or (value.ndim == 3 and value.shape[2] == 1)):
            raise ValueError(f"{name} must be an H×W depth image (metres), got shape "
                             f"{value.shape}")
        if value.dtype.kind != "f":
            raise ValueError(f"{name} must be float metres, got {value.dtype} (integer depth "
                             "is usually millimetres: pass depth / 1000, or use read_frame)")
    if min(value.shape[:2]) < 1:
        raise ValueError(f"{name} is empty (shape {value.shape})")
    return value


class Predictor:
    """Ranked grasps from camera images with one model (see the module doc).

    Args:
        model: a ``torch.nn.Module`` grasp network (built/loaded by :mod:`egagrasp.models`) or
            any backend callable (module doc).
        device: torch device of the network (torch modules only).
        postprocess: options of :func:`~egagrasp.grasp.postprocess.detect_grasps`
            (``min_distance``, ``threshold``, ``quality_sigma``, ``jaw_ratio``, ``jaw``, …).
        preprocessing: overrides ``model.preprocessing`` (required when the model has none).
        optimize: use ``egagrasp.models.optimize_for_inference`` when available.
        collision_check: camera-aware models only: refuse grasps whose fingers would land on
            something (:func:`egagrasp.grasp.gripper.finger_clear`) — opened wider first
            (:func:`egagrasp.grasp.gripper.widen_until_clear`) — and rank the next peaks
            instead.
            Off by default for detection (it lowers the rectangle metric: a grasp that is right
            by the labels may leave no room for the fingers); the grasp planners of the
            simulator and the robot turn it on per call (model card).

    A checkpoint trained with ``crop='gt'`` (crop centred on the labels, the reference
    protocol) is run with a centre crop of the same size: there are no labels at inference.
    """

    def __init__(self, model: Any, device: str | Any = "cpu",
                 postprocess: dict[str, Any] | None = None,
                 preprocessing: Preprocessing | None = None, optimize: bool = True,
                 collision_check: bool = False) -> None:
        prep = preprocessing or getattr(model, "preprocessing", None)
        if prep is None:
            raise ValueError("the model has no .preprocessing: pass preprocessing= (how its "
                             "input was normalised during training)")
        if not isinstance(prep, Preprocessing):
            raise ValueError(f"preprocessing must be a Preprocessing, got {type(prep).__name__}")
        self.trained_preprocessing = prep
        self.preprocessing = prep.replace(crop="center") if prep.crop == "gt" else prep
        pp = dict(postprocess or {})
        bad = [k for k in pp if k not in POSTPROCESS_OPTIONS]
        if bad:
            raise ValueError(f"unknown postprocess option(s) {bad}; allowed: "
                             f"{', '.join(POSTPROCESS_OPTIONS)}")
        self.postprocess = pp
        self.collision_check = bool(collision_check)
        from egagrasp.models.hub import trained_views

        #: the view ranges the model was trained on (None = unknown): planners warn outside
        self.trained_views = trained_views(model)
        if _is_torch_module(model):
            self.backend: Callable[[np.ndarray], Any] = TorchBackend(model, device, optimize)
        elif callable(model):
            self.backend = model
        else:
            raise ValueError(f"model must be a torch module or a callable backend, got "
                             f"{type(model).__name__}")
        self.model = model

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, model: str | None = None,
                        device: str = "cpu", **kwargs: Any) -> Predictor:
        """A predictor for a checkpoint file (see :func:`load_model`)."""
        return cls(load_model(path, model), device=device, **kwargs)

    def warmup(self, repeats: int = 1) -> None:
        """Run the network on a zero input so the first real frame is not timed with the
        one-off costs (memory allocation, kernel selection)."""
        prep = self.preprocessing
        x = np.zeros((1, prep.in_channels, prep.input_size, prep.input_size), np.float32)
        for _ in range(repeats):
            self.backend(x)

    def window(self, shape: tuple[int, ...]) -> CropWindow:
        """The crop window used for a source image of ``shape`` (H, W[, …])."""
        return crop_window(shape, self.preprocessing)

    def predict(self, rgb: np.ndarray | None, depth: np.ndarray | None, top_k: int = 5,
                window: CropWindow | None = None, camera: Any = None,
                workspace: Any = None, depth_is_range: bool = False,
                collision_check: bool | None = None, table: Any = None) -> Prediction:
        """Grasps of one frame.

        Args:
            rgb: H×W×3 uint8 RGB (None for depth-only models).
            depth: H×W float metres, holes as NaN or 0 (None for RGB-only models).
            top_k: at most this many grasps (peaks at least ``min_distance`` apart).
            window: crop window to use instead of the preprocessing's (e.g. a dataset item's
                ``dataset.window(i)``, which reproduces its evaluation exactly); its
                ``output`` must equal the input size.  Crop models only.
            camera: the camera intrinsics (:class:`~egagrasp.camera.CameraIntrinsics` or
                its dict, as camera.json holds it); required by camera-aware (``topdown``)
                models, which search the whole frame at their metric scale.
            workspace: a :class:`~egagrasp.topdown.Workspace` (pixel box, mask, or box on
                the table in metres) to search instead of the whole frame (topdown only).
            depth_is_range: the depth holds distances from the camera centre (Cornell's
                d.tiff), not z-depth (topdown only).
            collision_check: this call's override of the predictor's ``collision_check``
                (topdown only; the grasp planners of the simulator and the robot turn it on).
            table: a :class:`~egagrasp.topdown.PlaneCache` of a fixed camera: the support
                plane it keeps is reused while the frame passes its check (topdown only; the
                grasp planner of ``run`` and ``serve`` holds one).  None = fit every frame,
                as for unrelated frames (evaluation).

        Raises:
            ValueError: a wrong shape or dtype (the message names the argument), no valid
                depth pixel, or a wrong window.
        """
        if isinstance(top_k, bool) or not isinstance(top_k, (int, np.integer)) or top_k < 1:
            raise ValueError(f"top_k must be a positive integer, got {top_k!r}")
        prep = self.preprocessing
        t0 = time.perf_counter()
        rgb = _check_image(rgb, "rgb", "rgb")
        depth = _check_image(depth, "depth", "depth")
        if prep.view == "topdown":
            check = self.collision_check if collision_check is None else bool(collision_check)
            inp = make_input(rgb, depth, prep, camera, workspace, depth_is_range=depth_is_range,
                             table=table)
            return self._predict_topdown(inp, int(top_k), t0, check)
        if window is not None and (not isinstance(window, CropWindow)
                                   or window.output != prep.input_size):
            raise ValueError(f"window must be a CropWindow with output {prep.input_size}, got "
                             f"{window!r}")
        inp = make_input(rgb, depth, prep, window=window)
        x = inp.tensor()[None]
        t1 = time.perf_counter()
        q, c, s, w = self._run_backend(x)
        t2 = time.perf_counter()
        size = prep.input_size
        maps = [_map(m, n, size) for m, n in ((q, "quality"), (c, "cos"), (s, "sin"),
                                              (w, "width"))]
        det = detect_grasps(*maps, width_scale=prep.width_scale, top_k=int(top_k),
                            **self.postprocess)
        grasps = inp.to_source(det.grasps)
        t3 = time.perf_counter()
        return Prediction(
            grasps=grasps, grasps_net=det.grasps, scores=det.scores,
            quality=maps[0], cos=maps[1], sin=maps[2], width=maps[3], window=inp.window,
            width_scale=float(prep.width_scale), ms_preprocess=1000 * (t1 - t0),
            ms_network=1000 * (t2 - t1), ms_postprocess=1000 * (t3 - t2))

    __call__ = predict

    def _run_backend(self, x: np.ndarray) -> tuple[Any, Any, Any, Any]:
        out = self.backend(x)
        try:
            q, c, s, w = out
        except (TypeError, ValueError):
            raise ValueError("the backend must return four maps (quality, cos, sin, width), "
                             f"got {type(out).__name__}") from None
        return q, c, s, w

    def _predict_topdown(self, inp: NetworkInput, top_k: int, t0: float,
                         collision_check: bool = False) -> Prediction:
        prep, view = self.preprocessing, inp.view
        x, (h, w) = inp.tensor(), inp.shape
        t1 = time.perf_counter()
        q, c, s, wd = self._run_backend(x[None])
        t2 = time.perf_counter()
        hp, wp = x.shape[1:]
        maps = [_map(m, n, (hp, wp))[:h, :w] for m, n in ((q, "quality"), (c, "cos"),
                                                         (s, "sin"), (wd, "width"))]
        maps[0] = np.where(view.allowed, maps[0], 0.0).astype(np.float32)
        # training targets are opening / width_scale clipped to [0, 1]: a larger output is an
        # extrapolation, not a wider gripper (width 1.0 = 16 cm at the default scale)
        maps[3] = np.clip(maps[3], 0.0, 1.0).astype(np.float32)
        options = {"min_distance": 8, **self.postprocess}
        if collision_check:  # rank more peaks: some are refused by the finger check
            det = detect_grasps(*maps, width_scale=prep.width_scale, top_k=max(4 * top_k, 20),
                                **options)
            # a grasp whose fingers land on something opens wider first (up to the widest
            # opening the width map can say), then the next peaks are ranked
            widened, clear = widen_until_clear(view, det.grasps, float(prep.width_scale))
            keep = np.flatnonzero(clear)[:top_k]
            det = det._replace(grasps=widened[keep].astype(det.grasps.dtype),
                               scores=det.scores[keep])
        else:
            det = detect_grasps(*maps, width_scale=prep.width_scale, top_k=top_k, **options)
        grasps = inp.to_source(det.grasps)
        t3 = time.perf_counter()
        return Prediction(
            grasps=grasps, grasps_net=det.grasps, scores=det.scores,
            quality=maps[0], cos=maps[1], sin=maps[2], width=maps[3],
            window=inp.window, width_scale=float(prep.width_scale),
            ms_preprocess=1000 * (t1 - t0), ms_network=1000 * (t2 - t1),
            ms_postprocess=1000 * (t3 - t2), view=view)


def camera_kwargs(predictor: Any, intrinsics: Any, workspace: Any = None,
                  depth_is_range: bool = False, collision_check: bool | None = None,
                  table: Any = None) -> dict[str, Any]:
    """Keyword arguments that give ``predictor.predict`` the camera when its model is
    camera-aware (``topdown``); empty for crop models and for plain callables, so callers can
    pass them to any predictor.  ``collision_check=True``: the caller executes the grasp with
    a parallel-jaw gripper and wants grasps whose fingers have room (planners); ``table``: a
    :class:`~egagrasp.topdown.PlaneCache` (a fixed camera's kept support plane)."""
    prep = getattr(predictor, "preprocessing", None)
    if getattr(prep, "view", "crop") != "topdown":
        return {}
    out: dict[str, Any] = {"camera": intrinsics, "depth_is_range": depth_is_range}
    if collision_check is not None:
        out["collision_check"] = collision_check
    if workspace is not None:
        out["workspace"] = workspace
    if table is not None:
        out["table"] = table
    return out


def _is_torch_module(obj: Any) -> bool:
    try:
        from torch import nn
    except ImportError:  # pragma: no cover - torch is a dependency
        return False
    return isinstance(obj, nn.Module)


def load_model(path: str | os.PathLike, model: str | None = None, **options: Any) -> Any:
    """A model from a packaged name, an egagrasp checkpoint, or (with ``model=NAME``) a
    *published* plain state dict — :func:`egagrasp.models.open_model` with the torch backend.
    """
    from egagrasp.models import open_model

    return open_model(path, model=model, **options)
