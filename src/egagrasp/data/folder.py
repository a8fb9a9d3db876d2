"""A generic grasp dataset in Jacquard's file format (e.g. for simulated data).

Any folder tree of ``<prefix>_grasps.txt`` files (lines ``x;y;θ;w;h``, θ in degrees, see
:func:`egagrasp.data.io.parse_jacquard_grasps`) with siblings

* ``<prefix>_RGB.png`` (needed when the model uses RGB),
* ``<prefix>_<depth>_depth.tiff`` (``depth='perfect'`` or ``'stereo'``; float32 metres) or
  ``<prefix>_<depth>_depth.png`` (16-bit, ``depth_scale`` of ``<prefix>_camera.json``: what
  ``sim generate`` writes) or, failing that,
  ``<prefix>_depth.tiff`` — float32 metres — or the 16-bit ``<prefix>_depth.png`` / ``.npy``
  of a frame folder (:mod:`egagrasp.data.frames`, units of its camera.json's
  ``depth_scale``) (needed when the model uses depth),
* ``<prefix>_mask.png`` (optional),
* ``<prefix>_failed.txt`` (optional): grasps that were tried and failed, same format
  (negative evidence, ``loss_negative``).

The object id of an item is its parent folder's name (Jacquard keeps one folder per object);
the item id is ``<folder>/<prefix>`` relative to the root.  Default crop
(``crop_size=None``): each image's full short side (1024 for Jacquard), resized to the input.
"""

from __future__ import annotations

import os
import warnings
from collections import Counter
from pathlib import Path

from egagrasp.data import io
from egagrasp.data.augment import Augmentation
from egagrasp.data.common import ImageGraspDataset, ItemSpec, add_labels, header_shape
from egagrasp.data.preprocess import needs_depth, needs_rgb
from egagrasp.errors import DatasetError
from egagrasp.preprocessing import Preprocessing

SUFFIX = "_grasps.txt"


class FolderDataset(ImageGraspDataset):
    """Jacquard-format folder tree as a :class:`~egagrasp.data.base.GraspDataset`.

    Args:
        root: top folder (searched recursively for ``*_grasps.txt``), or a manifest file
            that joins several such folders (the shards of ``sim generate``, see
            :func:`read_manifest`).
        prep: preprocessing (``crop_size=None`` = full short side of each image).
        depth: which depth file: ``perfect`` | ``stereo`` (``_<depth>_depth.tiff``), falling
            back to ``_depth.tiff``.
        augment, cache_dir, seed, cache: as :class:`~egagrasp.data.cornell.CornellDataset`.
    """

    namespace = "folder"
    layout = "Jacquard layout: ROOT/<object>/<scene>_<object>_grasps.txt, _RGB.png, _perfect_depth.tiff"

    def __init__(self, root: str | os.PathLike, prep: Preprocessing = Preprocessing(),
                 depth: str = "perfect", augment: bool | Augmentation = False,
                 cache_dir: str | os.PathLike | None = None, seed: int = 0, *,
                 cache: bool = True):
        if depth not in ("perfect", "stereo"):
            raise ValueError(f"depth must be 'perfect' or 'stereo', got {depth!r}")
        root = Path(root).expanduser()
        roots = read_manifest(root) if root.is_file() else [root]
        if not root.is_file() and not root.is_dir():
            raise self._not_found(root)
        # sorted by the path inside its root, so the shards of a manifest list their frames
        # in the order one folder of the same scenes would
        labels = sorted(((r, label) for r in roots for label in io.find_files(r, SUFFIX)),
                        key=lambda rl: rl[1].relative_to(rl[0]).as_posix())
        if not labels:
            raise self._not_found(root)
        self.root = root
        self.roots = tuple(roots)
        self.depth_kind = depth
        skipped: Counter = Counter()
        items = []
        for base, label in labels:
            prefix = label.name[: -len(SUFFIX)]
            grasps, report = io.read_jacquard_grasps(label)
            failed = label.with_name(f"{prefix}_failed.txt")
            negatives = io.read_jacquard_grasps(failed)[0] if failed.is_file() else None
            if len(grasps) == 0 and negatives is not None and len(negatives):
                report.skipped.pop("empty_file", None)  # a frame of failures only
            elif len(grasps) == 0:
                add_labels(report, 0, skipped)
                continue
            rgb = label.with_name(f"{prefix}_RGB.png")
            depth_path = next((p for p in (label.with_name(f"{prefix}_{depth}_depth.tiff"),
                                           label.with_name(f"{prefix}_{depth}_depth.png"),
                                           label.with_name(f"{prefix}_depth.tiff"),
                                           label.with_name(f"{prefix}_depth.png"),
                                           label.with_name(f"{prefix}_depth.npy"))
                               if p.is_file()), None)
            depth_scale = None
            if depth_path is not None and depth_path.suffix in (".png", ".npy"):
                try:
                    depth_scale = _depth_scale(label, prefix)
                except DatasetError as exc:  # a damaged camera file: skip its frame, counted
                    skipped["unreadable_file"] += 1
                    warnings.warn(f"{exc}; image skipped", io.LabelWarning, stacklevel=2)
                    continue
            mask = label.with_name(f"{prefix}_mask.png")
            if needs_rgb(prep) and not rgb.is_file():
                skipped["image_missing_rgb"] += 1
                warnings.warn(f"{rgb}: missing RGB image, image skipped", io.LabelWarning,
                              stacklevel=2)
                continue
            if needs_depth(prep) and depth_path is None:
                skipped["image_missing_depth"] += 1
                warnings.warn(f"{label.with_name(f'{prefix}_{depth}_depth.tiff')}: missing "
                              "depth, image skipped", io.LabelWarning, stacklevel=2)
                continue
            # labels must fit the image: its size from the header of the file the model reads
            order = [rgb, depth_path] if needs_rgb(prep) or depth_path is None else \
                [depth_path, rgb]
            shape = header_shape(order, skipped, default=(0, 0))
            if shape is None:
                continue
            if shape != (0, 0):
                grasps = io.check_labels(grasps, shape, report)
                if negatives is not None:
                    negatives = io.check_labels(negatives, shape, io.LabelReport(failed))
            n_neg = 0 if negatives is None else len(negatives)
            if not add_labels(report, len(grasps) or n_neg, skipped):
                continue
            rel = label.parent.relative_to(base).as_posix()
            items.append(ItemSpec(
                item_id=prefix if rel == "." else f"{rel}/{prefix}",
                object_id=label.parent.name if rel != "." else base.name,
                label=label, grasps=grasps,
                rgb=rgb if rgb.is_file() else None, depth=depth_path,
                mask=mask if mask.is_file() else None, shape=None if shape == (0, 0) else shape,
                depth_scale=depth_scale, negatives=negatives if n_neg else None,
                failed=failed if failed.is_file() else None,
                partial=_partial(label, prefix)))
        super().__init__(items, prep, augment=augment, cache_dir=cache_dir, cache=cache,
                         seed=seed, roots=tuple(roots), skipped=skipped,
                         options={"depth": depth})

    @classmethod
    def _not_found(cls, root: Path) -> DatasetError:
        return DatasetError(f"dataset not found at {root}: expected *{SUFFIX} files "
                            f"({cls.layout})")


#: ``format`` of a manifest that joins several generated folders (``egagrasp sim manifest``)
MANIFEST_FORMAT = "egagrasp-sim-manifest"


def read_manifest(path: str | os.PathLike) -> list[Path]:
    """The dataset folders a manifest lists (``egagrasp.sim.shards.write_manifest``),
    resolved against the manifest's folder; each must exist."""
    from egagrasp.fileio import read_json

    path = Path(path)
    try:
        doc = read_json(path, what="dataset manifest")
    except (OSError, ValueError) as exc:
        raise DatasetError(f"cannot read dataset manifest {path}: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT:
        raise DatasetError(f"{path} is not a dataset manifest: expected \"format\": "
                           f"\"{MANIFEST_FORMAT}\" (a dataset root is a folder or a "
                           "manifest written by egagrasp sim manifest)")
    roots = doc.get("roots")
    if not isinstance(roots, list) or not roots or not all(isinstance(r, str) for r in roots):
        raise DatasetError(f"{path}: \"roots\" must be a non-empty list of folder paths")
    out = []
    for r in roots:
        folder = (path.parent / r).resolve()
        if not folder.is_dir():
            raise DatasetError(f"{path}: listed dataset folder {r!r} is not a folder "
                               f"({folder})")
        out.append(folder)
    if len(set(out)) != len(out):
        raise DatasetError(f"{path}: a dataset folder is listed twice")
    return out


def _depth_scale(label: Path, prefix: str) -> float:
    """Metres per unit of a frame folder's integer depth: ``<prefix>_camera.json`` or
    ``camera.json`` beside the label, ``depth_scale`` (default 0.001: millimetres)."""
    from egagrasp.data.frames import DEFAULT_DEPTH_SCALE, read_camera_json

    for cam in (label.with_name(f"{prefix}_camera.json"), label.with_name("camera.json")):
        if cam.is_file():
            scale = read_camera_json(cam)[1]
            return DEFAULT_DEPTH_SCALE if scale is None else scale
    return DEFAULT_DEPTH_SCALE


def _partial(label: Path, prefix: str) -> bool:
    """Whether a frame's sidecar says its labels are partial (``"labels": "partial"``: a
    robot's attempts, :func:`egagrasp.data.runs.from_runs`)."""
    from egagrasp.data.frames import FrameFiles

    return FrameFiles(label.parent, prefix).read_sidecar().get("labels") == "partial"
