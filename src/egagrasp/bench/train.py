"""Training throughput per model: images/s and the share of each step spent waiting for data.

The loop is the training step of :mod:`egagrasp.engine.train` (same loss, optimizer, autocast,
channels_last and DataLoader settings) on augmented Cornell items, after the sample cache is
warm (the steady state from the second epoch on).  ``data wait`` = time blocked in
``next(loader)`` / total step time: near 0 the network is the bottleneck, near 1 the data.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader, RandomSampler

from egagrasp.data.base import TARGET_KEYS
from egagrasp.engine.losses import grasp_loss
from egagrasp.engine.train import default_workers


def _devices(device: str) -> list[str]:
    if device == "auto":
        return ["cpu", "cuda"] if torch.cuda.is_available() else ["cpu"]
    return [device]


#: the CPU settings timed (``precision`` column): the float32 default, float32 in the
#: channels-last memory format, and bf16 autocast + channels-last where the CPU has native
#: bfloat16 (:func:`egagrasp.engine.optim.cpu_bf16_native`); as ``train --amp
#: none|bf16 --set channels_last=false|true``
CPU_VARIANTS = (("fp32", "none", False), ("fp32 channels-last", "none", True),
                ("bf16 channels-last", "bf16", True))


def bench_one(model_name: str, dataset, *, steps: int, batch_size: int, device: str,
              workers: int, warmup: int = 2, model_options: dict | None = None,
              amp: str = "auto", channels_last: bool | None = None) -> dict[str, Any]:
    """Train ``model_name`` for ``warmup + steps`` steps; figures of the last ``steps``.
    ``amp`` (train's option: auto | none | bf16) and ``channels_last``: default as training's
    (bf16 and channels-last on CUDA, float32 contiguous on CPU)."""
    from egagrasp import models
    from egagrasp.engine.optim import resolve_amp

    dev = torch.device(device)
    cuda = dev.type == "cuda"
    torch.manual_seed(0)
    net = models.build(model_name, in_channels=dataset.prep.in_channels, **(model_options or {}))
    fmt = torch.channels_last if (cuda if channels_last is None else channels_last) \
        else torch.contiguous_format
    net.to(dev, memory_format=fmt).train()
    amp = resolve_amp(amp, cuda)[1]
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    total_steps = warmup + steps
    sampler = RandomSampler(dataset, replacement=True, num_samples=total_steps * batch_size,
                            generator=torch.Generator().manual_seed(0))
    loader = DataLoader(dataset, batch_size=batch_size, sampler=sampler, num_workers=workers,
                        pin_memory=cuda, persistent_workers=workers > 0,
                        prefetch_factor=4 if workers else None)
    it = iter(loader)
    wait = 0.0
    t_start = 0.0
    for step in range(total_steps):
        if step == warmup:
            if cuda:
                torch.cuda.synchronize()
            t_start, wait = time.perf_counter(), 0.0
        tw = time.perf_counter()
        batch = next(it)
        wait += time.perf_counter() - tw
        x = batch["x"].to(dev, non_blocking=True, memory_format=fmt)
        target = {k: batch[k].to(dev, non_blocking=True) for k in TARGET_KEYS}
        with torch.autocast(dev.type, dtype=amp, enabled=amp is not None):
            out = net(x)
        loss = grasp_loss(out, target)
        opt.zero_grad(set_to_none=True)
        loss.total.backward()
        opt.step()
    if cuda:
        torch.cuda.synchronize()
    total = time.perf_counter() - t_start
    del it, loader
    return {
        "model": model_name, "device": str(dev) if not cuda else torch.cuda.get_device_name(dev),
        "batch_size": batch_size, "input_size": dataset.prep.input_size, "steps": steps,
        "workers": workers, "amp": "bf16" if amp is not None else "fp32",
        "channels_last": fmt is torch.channels_last,
        "parameters": sum(p.numel() for p in net.parameters()),
        "images_per_s": steps * batch_size / total, "ms_per_step": 1000 * total / steps,
        "data_wait": wait / total,
    }


def bench_train(model_names: list[str], dataset_root: str | Path, steps: int = 10,
                batch_size: int = 8, input_size: int = 224, device: str = "auto",
                workers: int | None = None, cache_dir: str | Path | None = None
                ) -> tuple[list[dict[str, Any]], str]:
    """Training images/s and data-wait share of each model (on CPU, and on CUDA if present).

    ``dataset_root``: a Cornell folder (the samples will do: items are drawn with replacement).
    ``workers``: data-loader workers (default as in training); ``cache_dir``: the sample cache
    (default the datasets' own). Returns (rows, markdown section for docs/benchmarks.md).
    """
    from egagrasp.bench.report import describe_machine
    from egagrasp.data import open_dataset
    from egagrasp.preprocessing import Preprocessing

    prep = Preprocessing(input_size=input_size)
    ds = open_dataset("cornell", dataset_root, prep=prep, augment=True, cache_dir=cache_dir)
    ds.warm_cache()
    n_workers = default_workers() if workers is None else workers
    from egagrasp.engine.optim import cpu_bf16_native

    bf16 = cpu_bf16_native()
    rows = []
    for dev in _devices(device):
        for name in model_names:
            if dev != "cpu":
                rows.append(bench_one(name, ds, steps=steps, batch_size=batch_size, device=dev,
                                      workers=n_workers))
                continue
            base = None
            for label, amp, cl in CPU_VARIANTS:
                if amp == "bf16" and not bf16:
                    continue  # emulated bfloat16: no speed-up to measure
                row = bench_one(name, ds, steps=steps, batch_size=batch_size, device=dev,
                                workers=n_workers, amp=amp, channels_last=cl)
                base = base or row  # the first variant is plain float32
                row.update(precision=label, vs_fp32=row["images_per_s"] / base["images_per_s"])
                rows.append(row)
    lines = [
        "## Training throughput (`egagrasp bench train`)",
        "",
        f"Machine: {describe_machine()}",
        "",
        f"Augmented Cornell items ({len(ds)} images at {dataset_root}, drawn with replacement), "
        f"sample cache warm, {input_size}² input, batch {batch_size}, Adam, {steps} timed steps "
        f"after 2 warm-up steps, {n_workers} data-loader worker(s); CUDA runs use bf16 autocast "
        "and channels_last as training does; on the CPU each model is timed in float32 (the "
        "CPU default), float32 channels-last and, where the CPU has native bfloat16 "
        f"({'yes' if bf16 else 'not'} here), bf16 autocast + channels-last (`train --amp bf16 "
        "--set channels_last=true`). *data wait* = time blocked waiting for the next "
        "batch / total; *vs fp32* = images/s against the same model's float32 row.",
        "",
        "| model | device | precision | parameters | images/s | ms/step | data wait | vs fp32 |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        ratio = f"{r['vs_fp32']:.2f}×" if "vs_fp32" in r else "–"
        lines.append(f"| {r['model']} | {r['device']} | {r.get('precision', r['amp'])} | "
                     f"{r['parameters']:,} | {r['images_per_s']:.1f} | {r['ms_per_step']:.0f} | "
                     f"{100 * r['data_wait']:.0f}% | {ratio} |")
    return rows, "\n".join(lines)
