"""``egagrasp label DIR``: label grasps of a frame folder in the browser (docs/labelling.md),
with the model's top-5 suggestions; localhost by default."""

from __future__ import annotations

import argparse
import sys
from typing import Any


def add_parser(sub: argparse._SubParsersAction) -> None:
    from egagrasp.cli.weights_options import add_weights_arguments

    p = sub.add_parser(
        "label", help="label grasps of a frame folder in the browser, with the model's "
        "suggestions",
        description="Serve a labelling page for the frames of DIR (the layout of `egagrasp "
        "capture`, see docs/labelling.md) and print its address. Every change is saved at "
        "once to <prefix>_grasps.txt and <prefix>_labels.json. Binds to 127.0.0.1 unless "
        "--host says otherwise; there is no authentication.")
    p.add_argument("dir", metavar="DIR", help="frame folder to label")
    add_weights_arguments(p)
    p.add_argument("--no-suggestions", action="store_true",
                   help="no model suggestions (same as --weights none)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="another name the page is opened by (a request's Host header must be "
                        "127.0.0.1, localhost, --host or one of these; repeatable)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765)")
    p.add_argument("--user", default=None,
                   help="who labels, recorded in each sidecar (default: the login name)")
    p.add_argument("--device", default="cpu", help="torch device of the model (default cpu)")
    p.add_argument("--log-level", default="warning",
                   choices=["critical", "error", "warning", "info", "debug"])
    p.set_defaults(func=run)


def suggestions_enabled(args: Any) -> bool:
    return not args.no_suggestions and str(args.weights).lower() not in ("none", "")


def build_app(args: Any) -> Any:
    """The labelling app of ``args`` (the model is loaded here, once)."""
    from egagrasp.cli.weights_options import model_options
    from egagrasp.label.app import create_app
    from egagrasp.label.store import LabelStore

    LabelStore(args.dir, "check")  # frames there and the folder writable, before the model
    predictor = None
    if suggestions_enabled(args):
        from egagrasp.cli.run_cmd import load_predictor

        predictor = load_predictor(args.weights, args.model, args.device, None, args.backend,
                                   model_options=model_options(args))
    return create_app(args.dir, predictor=predictor, user=args.user,
                      suggestions_from=str(args.weights) if predictor is not None else None,
                      hosts=[args.host, *args.allow_host])


def run(args: Any) -> int:
    from egagrasp.cli.serve_cmd import check_bind
    from egagrasp.errors import require

    uvicorn = require("uvicorn", "serve")
    require("fastapi", "serve")
    check_bind(args.host, args.port, f"the labelling page (and writing to {args.dir})")
    app = build_app(args)
    store = app.state.store
    host = f"[{args.host}]" if ":" in args.host else args.host
    refused = [row for row in store.summary() if row.get("refused")]
    for row in refused:
        print(f"warning: frame {row['name']} is not served: {row['refused']}", file=sys.stderr)
    print(f"labelling {len(store)} frames of {store.folder} ({store.labelled()} labelled) "
          f"as {store.user}: open http://{host}:{args.port}/  (Ctrl+C stops)", file=sys.stderr)
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, workers=1)
    return 0
