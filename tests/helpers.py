"""Helpers the tests of several folders share (``from helpers import …``: tests/ is on the
import path through its conftest.py)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from types import ModuleType

import torch

from egagrasp import models
from egagrasp.preprocessing import Preprocessing


def run_command(command: ModuleType, argv: list[str]) -> int:
    """``egagrasp ARGV`` with only ``command`` (a ``egagrasp.cli.*_cmd`` module) registered;
    unlike :func:`egagrasp.cli.main.main` its errors are raised, not turned into exit code 2."""
    parser = argparse.ArgumentParser(prog="egagrasp")
    command.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def save_tiny_eganet(path: Path, input_size: int) -> Path:
    """A 4-base-channel EGA-Net with seeded random weights, saved at ``path`` as a checkpoint
    of ``input_size`` px: the plumbing, not the grasp quality, is what it tests."""
    torch.manual_seed(0)
    net = models.build("eganet", base_channels=4)
    return models.save(net, path, Preprocessing(input_size=input_size))


def set_at(doc, path: str, value):
    """``doc`` (nested dicts and lists, as JSON reads them) with the value at ``path``
    (dot-separated keys and list indices: ``safety.workspace_min.0``) set to ``value``, or
    removed where ``value`` is ``...``; changed in place and returned."""
    *parents, last = path.split(".")
    d = doc
    for k in parents:
        d = d[int(k)] if isinstance(d, list) else d[k]
    key = int(last) if isinstance(d, list) else last
    if value is ...:
        del d[key]
    else:
        d[key] = value
    return doc


def write_mutated_json(path: Path, good: dict, make) -> str:
    """``make`` applied to a deep copy of the document ``good`` (it returns the changed
    document, or file text), written at ``path``; returns the path as text."""
    out = make(json.loads(json.dumps(good)))
    path.write_text(out if isinstance(out, str) else json.dumps(out))
    return str(path)
