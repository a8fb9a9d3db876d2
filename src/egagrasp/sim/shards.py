"""Several machines, one dataset: the shard records of ``sim generate --shard i/N`` and the
manifest that joins their folders (``egagrasp sim manifest``).

Each ``generate`` run with ``--shard i/N`` records its share in ``ROOT/shards/i-of-N.json``
(the settings, the run's scene count, the scene indices it owns: ``i, i+N, …``).  Shards may
write into one shared folder or each into its own.  :func:`write_manifest` reads the records
and the finished scenes of every folder, refuses folders generated with other settings, a
shard split that does not add up (two Ns, an index twice, a scene in two folders), and
writes ``manifest.json``: the folders (relative to the manifest), per-shard and total counts
and the settings.  ``--root manifest.json`` of ``train`` / ``evaluate`` then reads every
listed folder as one dataset (:func:`egagrasp.data.folder.read_manifest`).
"""

from __future__ import annotations

import json
import os
import re
from collections import defaultdict
from pathlib import Path

from egagrasp.data.folder import MANIFEST_FORMAT
from egagrasp.fileio import atomic_write_bytes, read_text_bounded

SHARD_DIR = "shards"
_RECORD = re.compile(r"^(\d+)-of-(\d+)\.json$")


def shard_record_path(root: str | os.PathLike, i: int, n: int) -> Path:
    return Path(root) / SHARD_DIR / f"{i}-of-{n}.json"


def write_shard_record(root: str | os.PathLike, settings: dict, scenes: int, i: int,
                       n: int) -> Path:
    """Record that ``root`` holds (or will hold) shard ``i`` of ``n`` of a ``scenes``-scene
    run generated with ``settings``."""
    doc = {"format": "egagrasp-sim-shard", "version": 1, "shard": [int(i), int(n)],
           "scenes": int(scenes), "settings": settings}
    path = shard_record_path(root, i, n)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_bytes(path, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())


def _read_json(path: Path) -> dict:
    try:
        doc = json.loads(read_text_bounded(path, what="shard file"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(doc).__name__}")
    return doc


def scan_scenes(root: str | os.PathLike) -> dict[int, dict]:
    """Finished scenes of a generated folder: scene index → {labelled (images with labels,
    every view of the scene), grasps (verified), path}."""
    out: dict[int, dict] = {}
    for p in Path(root).rglob("*_scene.json"):
        stats = _read_json(p).get("stats") or {}
        try:
            index, grasps = int(stats["index"]), int(stats["grasps"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{p}: no stats.index / stats.grasps (not written by "
                             "egagrasp sim generate?)") from None
        # scenes of several views (``--views``) label several images
        images = int(stats.get("labelled_images", int(grasps > 0)))
        out[index] = {"grasps": grasps, "labelled": images, "path": p}
    return out


def write_manifest(roots: list[str | os.PathLike], out: str | os.PathLike) -> dict:
    """Check that ``roots`` are the shards of one generation run and write the manifest
    ``out`` (a ``.json`` file); returns it.  ValueError naming the folder on any
    inconsistency."""
    from .generate import SETTINGS

    out = Path(out)
    if out.suffix != ".json":
        raise ValueError(f"--out must name a .json file, got {out}")
    roots = [Path(r).resolve() for r in roots]
    if len(set(roots)) != len(roots):
        raise ValueError("a folder is given twice")
    settings, scenes, n_shards = None, None, None
    owner: dict[int, Path] = {}  # shard index → folder
    per_shard: dict[int, dict] = {}
    seen: dict[int, Path] = {}  # scene index → folder
    for root in roots:
        if not (root / SETTINGS).is_file():
            raise ValueError(f"{root} holds no {SETTINGS}: not a folder written by "
                             "egagrasp sim generate")
        mine = _read_json(root / SETTINGS)
        if settings is None:
            settings = mine
        elif mine != settings:
            diff = sorted(k for k in set(mine) | set(settings) if mine.get(k) != settings.get(k))
            raise ValueError(f"{root} was generated with other settings than {roots[0]} "
                             f"(differs in {', '.join(diff)}): not shards of one run")
        records = sorted(p for p in (root / SHARD_DIR).glob("*.json") if _RECORD.match(p.name)) \
            if (root / SHARD_DIR).is_dir() else []
        if not records:  # a folder generated without --shard: the whole run, shard 0/1
            records = []
            shards_here = [(0, 1, None)]
        else:
            shards_here = []
            for p in records:
                doc = _read_json(p)
                i, n = (int(v) for v in doc["shard"])
                if doc.get("settings") != settings:
                    raise ValueError(f"{p}: its settings differ from {root / SETTINGS}")
                shards_here.append((i, n, int(doc["scenes"])))
        for i, n, sc in shards_here:
            if n_shards is None:
                n_shards = n
            elif n != n_shards:
                raise ValueError(f"{root} holds shard {i}/{n} but another folder a shard of "
                                 f"{n_shards}: one run is split one way")
            if sc is not None:
                if scenes is not None and sc != scenes:
                    raise ValueError(f"{root}: shard {i}/{n} is of a {sc}-scene run, another "
                                     f"of a {scenes}-scene run")
                scenes = sc
            if i in owner and owner[i] != root:
                raise ValueError(f"shard {i}/{n} is in two folders: {owner[i]} and {root}")
            owner[i] = root
        done = scan_scenes(root)
        for index, info in done.items():
            if index in seen:
                raise ValueError(f"scene {index} is in two folders: {seen[index]} and {root}")
            seen[index] = root
            k = index % n_shards
            if k not in owner or owner[k] != root:
                raise ValueError(f"{info['path']}: scene {index} belongs to shard "
                                 f"{k}/{n_shards}, which {root} does not record")
            s = per_shard.setdefault(k, {"done": 0, "labelled": 0, "grasps": 0})
            s["done"] += 1
            s["labelled"] += int(info["labelled"])
            s["grasps"] += info["grasps"]
    shards = []
    for k in range(n_shards or 0):
        assigned = len(range(k, scenes, n_shards)) if scenes is not None else None
        s = per_shard.get(k, {"done": 0, "labelled": 0, "grasps": 0})
        shards.append({"shard": f"{k}/{n_shards}",
                       "root": os.path.relpath(owner[k], out.parent.resolve())
                       if k in owner else None,
                       "assigned": assigned, **s})
    missing = [s["shard"] for s in shards if s["root"] is None]
    totals = defaultdict(int)
    for s in shards:
        for key in ("done", "labelled", "grasps"):
            totals[key] += s[key]
    if scenes is None:  # folders generated without --shard record no scene count
        scenes = totals["done"]
    doc = {"format": MANIFEST_FORMAT, "version": 1, "settings": settings, "scenes": scenes,
           "shards": shards, "missing_shards": missing, "totals": dict(totals),
           "complete": not missing and totals["done"] == scenes,
           "roots": [os.path.relpath(r, out.parent.resolve()) for r in roots]}
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, (json.dumps(doc, indent=1) + "\n").encode())
    return doc


__all__ = ["SHARD_DIR", "scan_scenes", "shard_record_path", "write_manifest",
           "write_shard_record"]
