"""``egagrasp serve``: the HTTP grasp service (FastAPI + uvicorn), localhost by default."""

from __future__ import annotations

import argparse
import ipaddress
import sys
from typing import Any


def add_parser(sub: argparse._SubParsersAction) -> None:
    from egagrasp.cli.weights_options import add_weights_arguments

    p = sub.add_parser(
        "serve", help="HTTP service: RGB-D frame + intrinsics in, ranked grasps (JSON) out",
        description="Serve POST /grasps (see docs/robot.md for the request format). Binds "
        "to 127.0.0.1 unless --host says otherwise; there is no authentication.")
    add_weights_arguments(p)
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--calibration", default=None,
                   help="eye-to-hand calibration JSON: answers include p_base")
    p.add_argument("--top-k", type=int, default=5, help="default grasps per request")
    p.add_argument("--threshold", type=float, default=None, help="minimum peak quality")
    p.add_argument("--approach", default="auto", choices=["auto", "vertical", "camera"])
    p.add_argument("--max-body-mb", type=float, default=64.0, help="request size limit (MiB)")
    p.add_argument("--max-pending", type=int, default=4,
                   help="requests read, decoded and planned at once: bounds the memory "
                   "(default 4)")
    p.add_argument("--max-queued", type=int, default=32,
                   help="requests waiting for a slot, body not yet read; beyond them the "
                   "service answers 503 with Retry-After (default 32)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--refit-table", action="store_true",
                   help="fit the table plane on every request (default: keep it for the next "
                        "requests of the same camera while each frame passes a cheap check; "
                        "docs/camera-aware.md)")
    p.add_argument("--log-level", default="info",
                   choices=["critical", "error", "warning", "info", "debug"])
    p.set_defaults(func=run)


def check_bind(host: str, port: int, exposes: str) -> None:
    """``--port`` in range; a warning on stderr when ``--host`` is not a loopback address
    (``exposes``: what becomes reachable, e.g. "the service")."""
    if not 0 < port < 65536:
        raise ValueError(f"--port must be in 1..65535, got {port}")
    if not is_loopback(host):
        print(f"warning: binding to {host} exposes {exposes} beyond this machine and it "
              "has no authentication", file=sys.stderr)


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def build_app(args: Any) -> Any:
    from egagrasp.cli.run_cmd import load_predictor
    from egagrasp.cli.weights_options import chosen_backend
    from egagrasp.hardware.calibration import load_calibration
    from egagrasp.pipeline.service import ServiceLimits, create_app

    if args.max_pending < 1 or args.max_queued < 0:
        raise ValueError(f"need --max-pending ≥ 1 and --max-queued ≥ 0, got "
                         f"{args.max_pending}, {args.max_queued}")
    if not 0 < args.max_body_mb <= 1024:
        raise ValueError(f"--max-body-mb must be in (0, 1024], got {args.max_body_mb}")
    T = None
    if args.calibration:
        cal = load_calibration(args.calibration)
        if cal.mode != "eye_to_hand":
            raise ValueError("the service needs an eye-to-hand calibration (a fixed camera): "
                             "with a camera on the wrist the pose changes with every frame")
        T = cal.T_base_camera()
    predictor = load_predictor(args.weights, args.model, args.device, args.threshold,
                               args.backend, model_options=dict(args.model_option))
    limits = ServiceLimits(max_body_bytes=int(args.max_body_mb * (1 << 20)),
                           max_pending=args.max_pending, max_queued=args.max_queued)
    return create_app(predictor, T, top_k=args.top_k, limits=limits, approach=args.approach,
                      info={"weights": str(args.weights),
                            "backend": chosen_backend(args.backend, predictor)},
                      reuse_plane=not args.refit_table)


def run(args: Any) -> int:
    from egagrasp.errors import require

    uvicorn = require("uvicorn", "serve")
    require("fastapi", "serve")
    check_bind(args.host, args.port, "the service")
    app = build_app(args)
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, workers=1)
    return 0
