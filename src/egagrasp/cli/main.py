"""``egagrasp`` console script: a dispatcher over subcommand modules.

Each module in ``COMMANDS`` exposes ``add_parser(subparsers)`` which registers its subcommand
and sets ``func`` (``func(args) -> int | None``) as the parser default.  Modules are imported
only when the CLI starts, so ``import egagrasp`` stays light.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from egagrasp import __version__
from egagrasp.errors import EgaGraspError

COMMANDS = [
    "egagrasp.cli.models_cmd",
    "egagrasp.cli.bench_cmd",
    "egagrasp.cli.evaluate_cmd",
    "egagrasp.cli.data_cmd",
    "egagrasp.cli.train_cmd",
    "egagrasp.cli.compare_cmd",
    "egagrasp.cli.visualize_cmd",
    "egagrasp.cli.run_cmd",
    "egagrasp.cli.capture_cmd",
    "egagrasp.cli.calibrate_cmd",
    "egagrasp.cli.serve_cmd",
    "egagrasp.cli.label_cmd",
    "egagrasp.cli.export_cmd",
    "egagrasp.cli.convert_cmd",
    "egagrasp.cli.sim_cmd",
    "egagrasp.cli.predict_cmd",
    "egagrasp.cli.demo_cmd",
]


def iter_commands(parser: argparse.ArgumentParser, prefix: str = ""):
    """Every (sub)command below ``parser`` as ``("sim benchmark", its parser)``, depth first."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from iter_commands(sub, f"{prefix} {name}".strip())
    if prefix:
        yield prefix, parser

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="egagrasp",
        description="Pixel-wise robotic grasp detection with EGA-Net and its baselines.",
    )
    parser.add_argument("--version", action="version", version=f"egagrasp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in COMMANDS:
        importlib.import_module(mod).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except (EgaGraspError, ValueError, FileNotFoundError) as exc:
        # user errors: one clear line (EGAGRASP_DEBUG=1 shows the traceback)
        if os.environ.get("EGAGRASP_DEBUG"):
            raise
        print(f"egagrasp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
