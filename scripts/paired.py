"""Paired comparison of two measurements of the same items (issue 14's scripts).

    python scripts/paired.py BEFORE AFTER

Each argument is either an ``egagrasp evaluate --save`` JSON (items paired by image id) or an
``egagrasp run`` folder with ``attempts.jsonl`` (attempts paired by their frame source: with
``--sim-fresh-scenes`` and one seed, attempt i sees the same scene for both weights).  Prints
both counts, the items gained and lost, and the exact McNemar p.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from egagrasp.grasp.metric import accuracy_text, mcnemar_exact


def hits(path: str) -> dict[str, bool]:
    p = Path(path)
    if p.is_dir():
        rows = [json.loads(line) for line in (p / "attempts.jsonl").read_text().splitlines()
                if line.strip()]
        return {str(r["frame_source"]): r.get("outcome") == "success" for r in rows}
    items = json.loads(p.read_text())["items"]
    return {str(r["id"]): bool(r["correct"]) for r in items}


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    a, b = hits(argv[0]), hits(argv[1])
    common = sorted(set(a) & set(b))
    if not common:
        print(f"no item is in both {argv[0]} and {argv[1]}", file=sys.stderr)
        return 1
    gained = sum(1 for k in common if b[k] and not a[k])
    lost = sum(1 for k in common if a[k] and not b[k])
    n = len(common)
    print(f"before {accuracy_text(sum(a[k] for k in common), n)}; after "
          f"{accuracy_text(sum(b[k] for k in common), n)}; paired over {n}: {gained} gained, "
          f"{lost} lost, exact McNemar p = {mcnemar_exact(gained, lost):.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
