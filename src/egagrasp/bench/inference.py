"""Inference backends side by side: PyTorch eager, PyTorch optimized, ONNX Runtime.

For each model, in one run: batch 1, float32, a square ``input_size`` input; median ms per
forward of

* **eager** — the model in eval mode under ``torch.inference_mode``;
* **optimized** — :func:`egagrasp.models.optimize_for_inference` (BN folded, fused
  convolutions, channels-last);
* **onnxruntime** — :func:`egagrasp.models.export.export_onnx` into a temporary folder, run by
  :class:`~egagrasp.models.export.OnnxGraspModel` (CPU provider, as many intra-op threads as
  torch uses);
* **int8** — that file statically quantised (:func:`egagrasp.engine.quantize.quantize_onnx`,
  QDQ, per-channel weights), calibrated here on 8 random inputs of the timed shape: the
  timing does not depend on the calibration; the accuracy of an INT8 model calibrated on
  frames is measured by ``egagrasp export --precision int8`` + ``evaluate``
  (docs/benchmarks.md, "INT8").

A packaged model name (``eganet-s-sim``) runs its trained weights at its own input size (the
``input`` column); registry names run untrained at ``input_size``.

The four are timed in turn within each repeat, so a load spike from another process hits all
of them alike.  ``max_abs_diff_ort`` / ``max_abs_diff_optimized``: the largest absolute
difference of the four maps from eager's on the same input.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from egagrasp import models
from egagrasp.bench.report import describe_machine
from egagrasp.models.optimize import optimize_for_inference

__all__ = ["DEFAULT_MODELS", "PAPER_MS", "bench_inference"]

#: EGA-Net and the baselines the paper compares with, and the packaged default model
DEFAULT_MODELS = ("eganet", "unet", "ggcnn", "ggcnn2", "grconvnet", "se-resunet",
                  "eganet-s-sim")
#: the paper's EGA-Net inference time per image (ms), on a GTX 1650 Ti
PAPER_MS = 24.0


def _max_diff(a: Sequence[Any], b: Sequence[Any]) -> float:
    return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
               for x, y in zip(a, b, strict=True))


def _ms(fn: Callable[[], Any]) -> float:
    t = time.perf_counter()
    fn()
    return 1000 * (time.perf_counter() - t)


def bench_inference(names: Sequence[str] | None = None, input_size: int = 224,
                    repeats: int = 20, warmup: int = 2,
                    progress: Callable[[str], None] | None = None,
                    ) -> tuple[list[dict[str, Any]], str]:
    """Benchmark the three backends for ``names`` (default :data:`DEFAULT_MODELS`); returns
    ``(rows, markdown)``.

    Each row: ``name, params, eager_ms, optimized_ms, onnxruntime_ms`` (medians of
    ``repeats``), ``*_min_ms``, ``max_abs_diff_ort``, ``max_abs_diff_optimized``.  Every model
    is built untrained (seed 0) with 4 input channels: the timings do not depend on the weights.
    """
    from egagrasp.engine.quantize import quantize_onnx
    from egagrasp.models.export import OnnxGraspModel, export_onnx
    from egagrasp.models.flops import count_parameters
    from egagrasp.models.hub import PACKAGED

    names = list(names) if names is not None else list(DEFAULT_MODELS)
    unknown = [n for n in names if n not in models.available() and n not in PACKAGED]
    if unknown:
        raise ValueError(f"unknown model(s) {unknown}; available: "
                         f"{', '.join([*models.available(), *PACKAGED])}")
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    threads = torch.get_num_threads()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="egagrasp-bench-") as tmp:
        for name in names:
            if progress:
                progress(name)
            torch.manual_seed(0)
            if name in PACKAGED:
                net = models.load(name).eval()
                size = int(net.preprocessing.input_size)
            else:
                net = models.build(name).eval()
                size = int(input_size)
            x = torch.randn(1, 4, size, size, generator=torch.Generator().manual_seed(0))
            x_np = x.numpy().copy()
            opt = optimize_for_inference(net, example_input=x)  # a copy; net untouched
            fp32 = export_onnx(net, Path(tmp) / f"{name}.onnx", input_size=size)
            ort = OnnxGraspModel(fp32, threads=threads)
            g = np.random.default_rng(0)
            cal = [g.standard_normal(x_np.shape).astype(np.float32) for _ in range(8)]
            int8 = OnnxGraspModel(quantize_onnx(fp32, Path(tmp) / f"{name}.int8.onnx", cal),
                                  threads=threads)
            with torch.inference_mode():
                ref = [m.numpy() for m in net(x)]
                got_opt = [m.numpy() for m in opt(x)]
            got_ort = [m.numpy() for m in ort(x_np)]
            times: dict[str, list[float]] = {"eager": [], "optimized": [], "onnxruntime": [],
                                             "int8": []}
            with torch.inference_mode():
                for _ in range(warmup):
                    net(x)
                    opt(x)
                    ort(x_np)
                    int8(x_np)
                for _ in range(repeats):
                    times["eager"].append(_ms(lambda net=net, x=x: net(x)))
                    times["optimized"].append(_ms(lambda opt=opt, x=x: opt(x)))
                    times["onnxruntime"].append(_ms(lambda ort=ort, x_np=x_np: ort(x_np)))
                    times["int8"].append(_ms(lambda m=int8, x_np=x_np: m(x_np)))
            row: dict[str, Any] = {"name": name, "params": count_parameters(net),
                                   "input_size": size, "trained": name in PACKAGED}
            for k, v in times.items():
                row[f"{k}_ms"] = statistics.median(v)
                row[f"{k}_min_ms"] = min(v)
            row["max_abs_diff_ort"] = _max_diff(got_ort, ref)
            row["max_abs_diff_optimized"] = _max_diff(got_opt, ref)
            rows.append(row)
    return rows, _markdown(rows, input_size, repeats, threads, load)


def _fastest(row: dict[str, Any]) -> tuple[str, float]:
    """(backend, median ms) of a row's fastest float32 backend."""
    return min(((k, row[f"{k}_ms"]) for k in ("eager", "optimized", "onnxruntime")),
               key=lambda t: t[1])


def _markdown(rows: list[dict[str, Any]], size: int, repeats: int, threads: int,
              load: float) -> str:
    from egagrasp.errors import require

    onnxruntime = require("onnxruntime", "onnx")
    cores = os.cpu_count()
    lines = [
        "## Inference backends (`egagrasp bench inference`)",
        "",
        f"Machine: {describe_machine()}; onnxruntime {onnxruntime.__version__} "
        f"(CPUExecutionProvider, {threads} intra-op threads); 1-min load average at start "
        f"{load:.2f}.",
        "",
        f"Batch 1, {size}×{size} unless the input column says otherwise, float32, untrained "
        "weights (timings do not depend on them) except the packaged `eganet-s-sim` "
        "(its trained weights at its own input size); "
        f"median ms per forward of {repeats} runs, the three backends timed in turn within "
        "each run (int8 after them). eager = eval mode under `torch.inference_mode`; optimized = "
        "`egagrasp.models.optimize_for_inference`; onnxruntime = `egagrasp.models.export."
        "export_onnx` (opset 17) run by `OnnxGraspModel`. max |Δ| = the largest absolute "
        "difference of the four maps from eager's on the same input. int8 = that ONNX file "
        "statically quantised (`egagrasp.engine.quantize`, QDQ, per-channel INT8 weights, "
        "calibrated on random inputs: the timing does not depend on it; accuracy: the INT8 "
        "section of docs/benchmarks.md).",
        "",
        f"**The paper's figure to beat: 24 ms per image for EGA-Net on a GTX 1650 Ti GPU.** "
        f"This table is from a {cores}-core CPU (no GPU), so it is not a like-for-like "
        "comparison.",
        "",
        "| model | params | input | eager ms | optimized ms | onnxruntime ms | int8 ms | "
        "best fp32 vs eager | int8 vs eager | max \\|Δ\\| onnxruntime | max \\|Δ\\| optimized |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        best = min(r["optimized_ms"], r["onnxruntime_ms"])
        lines.append(
            f"| {r['name']} | {r['params']:,} | {r['input_size']}² | {r['eager_ms']:.1f} | "
            f"{r['optimized_ms']:.1f} | "
            f"{r['onnxruntime_ms']:.1f} | {r['int8_ms']:.1f} | {r['eager_ms'] / best:.2f}× | "
            f"{r['eager_ms'] / r['int8_ms']:.2f}× | "
            f"{r['max_abs_diff_ort']:.1e} | {r['max_abs_diff_optimized']:.1e} |")
    ega = next((r for r in rows if r["name"] == "eganet"), None)
    if ega is not None:
        backend, ms = _fastest(ega)
        lines += ["", f"EGA-Net's fastest backend here: {backend}, {ms:.1f} ms per image = "
                      f"{ms / PAPER_MS:.1f}× the paper's {PAPER_MS:g} ms (GTX 1650 Ti); "
                      f"INT8 {ega['int8_ms']:.1f} ms."]
    for r in rows:
        if r.get("trained"):
            backend, ms = _fastest(r)
            lines += ["", f"The packaged default `{r['name']}` (what `egagrasp demo` runs) at "
                          f"{r['input_size']}²: {ms:.1f} ms per image with {backend}."]
    return "\n".join(lines) + "\n"
