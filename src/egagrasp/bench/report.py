"""Machine description and the docs/benchmarks.md section writer shared by every benchmark."""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import torch

# the machine line lives in a low module (engine.compare records it too); named here as before
from egagrasp.machine import describe_machine  # noqa: F401


def matmul_gflops(n: int = 1024, repeats: int = 20, device: str = "cpu") -> float:
    """Measured float32 matmul GFLOP/s (median of ``repeats``): the machine's compute limit."""
    a = torch.randn(n, n, device=device)
    b = torch.randn(n, n, device=device)
    times = []
    with torch.inference_mode():
        for _ in range(3):
            a @ b
        for _ in range(repeats):
            t = time.perf_counter()
            a @ b
            if device != "cpu":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t)
    times.sort()
    return 2 * n**3 / times[len(times) // 2] / 1e9


def update_section(path: str | Path, name: str, markdown: str) -> Path:
    """Replace (or append) the block between ``<!-- bench:NAME -->`` markers in ``path``.

    Written atomically so an interrupted benchmark never truncates the document.
    """
    path = Path(path)
    begin, end = f"<!-- bench:{name} -->", f"<!-- /bench:{name} -->"
    block = f"{begin}\n{markdown.rstrip()}\n{end}"
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    text = pattern.sub(lambda _m: block, text) if pattern.search(text) else (
        text.rstrip() + "\n\n" + block + "\n")
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text if text.endswith("\n") else text + "\n")
    os.replace(tmp, path)
    return path
