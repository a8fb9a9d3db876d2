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
    """The labelling app of ``args``: the frames screened first (:func:`screen_frames`),
    then the model loaded, once.  The frames not offered are in ``app.state.refused``."""
    from egagrasp.cli.weights_options import model_options
    from egagrasp.label.app import create_app, default_user
    from egagrasp.label.store import LabelStore

    # frames there and the folder writable, and every frame checked, before the model
    store = LabelStore(args.dir, args.user or default_user())
    refused = screen_frames(store)
    predictor = None
    if suggestions_enabled(args):
        from egagrasp.cli.run_cmd import load_predictor

        predictor = load_predictor(args.weights, args.model, args.device, None, args.backend,
                                   model_options=model_options(args))
    app = create_app(store, predictor=predictor,
                     suggestions_from=str(args.weights) if predictor is not None else None,
                     hosts=[args.host, *args.allow_host])
    app.state.refused = refused
    return app


def refusal_lines(refused: list[dict[str, Any]]) -> list[str]:
    """One line per frame not offered: its name, the file at fault, the reason, the message."""
    return [f"  {r['name']}: {r['file'] or '?'} ({r['reason']}): {r['detail']}"
            for r in refused]


def screen_frames(store: Any) -> list[dict[str, Any]]:
    """The frame check every entry point shares, on every frame of ``store`` at start-up
    (:meth:`egagrasp.label.store.LabelStore.screen`: camera files, image headers, depth
    decoded); the frames it refuses (not offered), or DatasetError when it refuses all."""
    from egagrasp.errors import DatasetError

    refused = store.screen_all()
    if len(refused) == len(store):
        raise DatasetError(
            f"no frame of {store.folder} can be labelled: the frame checks every entry point "
            f"shares refuse all {len(store)} (see docs/labelling.md, \"Frames the tool "
            "refuses\"):\n" + "\n".join(refusal_lines(refused)))
    return refused


def run(args: Any) -> int:
    from egagrasp.cli.serve_cmd import check_bind
    from egagrasp.errors import require

    uvicorn = require("uvicorn", "serve")
    require("fastapi", "serve")
    check_bind(args.host, args.port, f"the labelling page (and writing to {args.dir})")
    app = build_app(args)
    store = app.state.store
    host = f"[{args.host}]" if ":" in args.host else args.host
    refused = app.state.refused
    if refused:
        print(f"warning: {len(refused)} of {len(store)} frames are not offered (the frame "
              "checks every entry point shares refuse them; fix the file and reload the "
              "page):\n" + "\n".join(refusal_lines(refused)), file=sys.stderr)
    offered = len(store) - len(refused)
    print(f"labelling {offered if refused else len(store)}"
          f"{f' of {len(store)}' if refused else ''} frames of {store.folder} "
          f"({store.labelled()} labelled) as {store.user}: open http://{host}:{args.port}/  "
          "(Ctrl+C stops)", file=sys.stderr)
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, workers=1)
    return 0
