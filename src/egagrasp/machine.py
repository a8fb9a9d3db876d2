"""A one-line description of the machine a measurement ran on (CPU, cores, memory, GPU,
torch), for every benchmark and study that records it (:mod:`egagrasp.bench`,
:mod:`egagrasp.engine.compare`).  A low module: torch is imported only when called."""

from __future__ import annotations

import os
import platform
from pathlib import Path

__all__ = ["describe_machine"]


def describe_machine() -> str:
    """One line naming the CPU (and GPU when present), cores, memory, torch version."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB RAM"
    except (OSError, ValueError, IndexError):
        pass
    gpu = ""
    if torch.cuda.is_available():
        gpu = f", GPU {torch.cuda.get_device_name(0)}"
    return (f"{cpu}, {os.cpu_count()} logical cores{mem}{gpu}; torch {torch.__version__}, "
            f"{torch.get_num_threads()} threads")
