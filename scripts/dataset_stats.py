"""What a generated dataset holds (for docs/model-card.md): per folder the scenes, labelled
images, labels and verified grasps, and over all folders the distinct object instances by
kind, the materials, the cameras and tilts of the labelled images, and the bytes on disk.

    python scripts/dataset_stats.py ROOT [ROOT ...] [--json OUT]

Reads only the ``_scene.json`` records ``egagrasp sim generate`` writes (and file sizes).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import Counter
from pathlib import Path


def stats(roots: list[Path]) -> dict:
    folders, names, kinds, materials, cameras, tilts = {}, set(), Counter(), Counter(), \
        Counter(), Counter()
    for root in roots:
        for gen in sorted(root.rglob("generate.json")):
            d = gen.parent
            row = Counter()
            for p in d.rglob("*_scene.json"):
                m = json.loads(p.read_text())
                st = m["stats"]
                row["scenes"] += 1
                row["labelled_images"] += st.get("labelled_images", int(st["grasps"] > 0))
                row["labels"] += st.get("labels", st["grasps"])
                row["grasps"] += st["grasps"]
                for o in m["objects"]:
                    names.add(o["name"])
                    materials[o.get("material", "opaque")] += 1
                doms = [m.get("domain")] + [v.get("domain") for v in m.get("views", [])]
                counts = [st["grasps"]] + [v["grasps"] for v in m.get("views", [])]
                for dom, n in zip(doms, counts, strict=True):
                    if dom and n:
                        cameras[dom.get("camera", "?")] += 1
                        tilts[f"{15 * int(dom.get('tilt_deg', 0) // 15)}–"
                              f"{15 * int(dom.get('tilt_deg', 0) // 15) + 15}°"] += 1
            row["bytes"] = sum(f.stat().st_size for f in d.rglob("*") if f.is_file())
            folders[str(d.relative_to(root)) if d != root else d.name] = dict(row)
    for n in names:
        kinds[re.sub(r"_\d+$", "", n)] += 1
    total = Counter()
    for row in folders.values():
        total.update(row)
    return {"folders": folders, "total": dict(total), "instances": len(names),
            "instances_by_kind": dict(sorted(kinds.items())), "materials": dict(materials),
            "cameras": dict(cameras), "tilts": dict(sorted(tilts.items())),
            "mb_per_labelled_image": round(total["bytes"] / max(total["labelled_images"], 1)
                                           / 1e6, 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", type=Path)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    for r in args.roots:
        if not r.is_dir():
            print(f"error: {r} is not a folder", file=sys.stderr)
            return 2
    out = stats(args.roots)
    text = json.dumps(out, indent=1)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
