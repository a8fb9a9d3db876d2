"""``egagrasp data cornell-depth|from-runs|info``: dataset tools (thin wrappers over egagrasp.data)."""

from __future__ import annotations

import argparse
import json


def add_parser(sub) -> None:
    p = sub.add_parser("data", help="dataset tools: Cornell depth generation, dataset summary")
    dsub = p.add_subparsers(dest="data_command", metavar="WHAT", required=True)

    d = dsub.add_parser(
        "cornell-depth",
        help="write pcdNNNNd.tiff depth images (metres) from Cornell's pcdNNNN.txt point clouds")
    d.add_argument("root", help="Cornell folder (with 01/, 02/, … or the files directly)")
    d.add_argument("--out", default=None,
                   help="output folder (mirrors ROOT's sub-folders); default: next to each "
                        "point cloud, if writable. Load with CornellDataset(root, depth_dir=OUT)")
    d.add_argument("--overwrite", action="store_true", help="replace existing tiffs")
    d.add_argument("--progress", action="store_true", help="show a progress bar")
    d.set_defaults(func=_cornell_depth)

    r = dsub.add_parser(
        "from-runs", help="turn the logged attempts of egagrasp run folders into training "
        "data (successes: labels; failures: negative evidence)")
    r.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders (egagrasp run)")
    r.add_argument("--out", required=True, help="frame folder to write (train --dataset "
                   "folder --root OUT)")
    r.add_argument("--json", action="store_true", help="print JSON")
    r.set_defaults(func=_from_runs)

    i = dsub.add_parser("info", help="scan a dataset and print items, objects and skipped labels")
    i.add_argument("kind", choices=["cornell", "jacquard", "folder"])
    i.add_argument("root")
    i.add_argument("--depth", default=None, help="Jacquard/folder depth: perfect | stereo")
    i.add_argument("--depth-dir", default=None, help="Cornell: folder of generated tiffs")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=_info)


def _cornell_depth(args: argparse.Namespace) -> int:
    from egagrasp.data.cornell import generate_cornell_depth

    written = generate_cornell_depth(args.root, out=args.out, overwrite=args.overwrite,
                                     progress=args.progress)
    print(f"wrote {len(written)} depth images" + (f" to {args.out}" if args.out else ""))
    return 0


def _from_runs(args: argparse.Namespace) -> int:
    import sys
    import warnings

    from egagrasp.data.runs import RunDataWarning, from_runs

    # every attempt that cannot be converted is skipped and counted; its reason is one line
    # here (naming the file or the row), not a Python warning with a source line
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RunDataWarning)
        res = from_runs(args.runs, args.out)
    for w in caught:
        if issubclass(w.category, RunDataWarning):
            print(f"skipped: {w.message}", file=sys.stderr)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        skipped = ", ".join(f"{k} {v}" for k, v in sorted(res["skipped"].items()))
        print(f"wrote {res['frames']} frame(s) to {res['out']}: {res['positives']} "
              f"successful grasp(s) as labels, {res['negatives']} failed as negative evidence"
              + (f"; skipped {skipped}" if skipped else ""))
        if res["frames"]:
            print(f"fine-tune with: egagrasp train --dataset folder --root {res['out']} "
                  "--init WEIGHTS --out RUN")
    return 0 if res["frames"] else 1


def _info(args: argparse.Namespace) -> int:
    from egagrasp.data import open_dataset

    options = {"cache": False}
    if args.depth:
        options["depth"] = args.depth
    if args.depth_dir:
        options["depth_dir"] = args.depth_dir
    ds = open_dataset(args.kind, args.root, **options)
    info = {
        "kind": args.kind, "root": str(args.root), "items": len(ds),
        "objects": len(set(ds.object_ids)),
        "grasps": int(sum(len(it.grasps) for it in ds.items)),
        "crop_size": ds.prep.crop_size, "skipped": dict(ds.skipped),
    }
    if args.json:
        print(json.dumps(info, indent=1))
    else:
        for k, v in info.items():
            print(f"{k}: {v}")
    return 0
