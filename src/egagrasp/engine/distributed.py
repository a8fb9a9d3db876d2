"""Distributed data-parallel plumbing for ``torchrun ... -m egagrasp train``, and the sampler.

torchrun sets ``RANK``, ``LOCAL_RANK``, ``WORLD_SIZE``, ``MASTER_ADDR`` and ``MASTER_PORT``;
:func:`init_from_env` reads them and starts the process group (NCCL on CUDA, gloo on CPU).
Without them everything here degrades to a single process, so the same training code runs
either way.

Division of labour in a distributed run (see docs/training.md):

* each process trains on its shard of every epoch's shuffled order (:class:`EpochSampler`, the
  equivalent of ``DistributedSampler`` + ``set_epoch``) with ``batch_size / world_size`` items
  per step; DDP averages the gradients;
* validation and the final test are *sharded*: each process scores its share of the images
  and the correct/total counts are summed with all-reduce, so every process knows the score
  and takes the same model-selection decision;
* only rank 0 writes logs and checkpoints; the others wait at a barrier where they need them.
"""

from __future__ import annotations

import datetime
import hashlib
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import Sampler

from egagrasp.errors import EgaGraspError

from .config import ConfigError


def derive_seed(*keys: object) -> int:
    """A 63-bit seed that depends only on ``keys`` (stable across processes and runs).

    Training derives every random stream from (seed, purpose, epoch, ...) with it instead of
    drawing from a global generator, so a resumed run sees exactly the randomness the
    uninterrupted run would have seen.
    """
    digest = hashlib.blake2b(repr(keys).encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") & (2**63 - 1)


def env_world_size() -> int:
    """``WORLD_SIZE`` as set by torchrun (1 when not launched by it)."""
    return int(os.environ.get("WORLD_SIZE", "1"))


@dataclass
class DistContext:
    """Where this process stands in a (possibly single-process) run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None
    device: torch.device = torch.device("cpu")

    @property
    def enabled(self) -> bool:
        return self.backend is not None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.enabled:
            if self.backend == "nccl":
                dist.barrier(device_ids=[self.device.index or 0])
            else:
                dist.barrier()

    def all_reduce_sum(self, values: Sequence[float]) -> list[float]:
        """Element-wise sum of ``values`` over processes (float64; identity if single)."""
        if not self.enabled:
            return [float(v) for v in values]
        t = torch.tensor(list(values), dtype=torch.float64, device=self.device)
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
        return t.cpu().tolist()

    def any(self, flag: bool) -> bool:
        """True on every process if ``flag`` is true on any (e.g. a stop request)."""
        if not self.enabled:
            return bool(flag)
        return self.all_reduce_sum([1.0 if flag else 0.0])[0] > 0

    def on_main(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` on rank 0 and give every rank its result (or its error)."""
        if not self.enabled:
            return fn()
        box: list[Any] = [None]
        if self.is_main:
            try:
                box[0] = ("ok", fn())
            except Exception as exc:
                dist.broadcast_object_list([("error", f"rank 0: {exc}")], src=0)
                raise
        dist.broadcast_object_list(box, src=0)
        status, value = box[0]
        if status == "error":
            raise EgaGraspError(value)
        return value

    def broadcast_buffers(self, module: torch.nn.Module) -> None:
        """Give every process rank 0's buffers (BatchNorm running statistics) before evaluating,
        so sharded evaluation scores exactly the model rank 0 saves."""
        if self.enabled:
            for buf in module.buffers():
                dist.broadcast(buf, src=0)


def resolve_device(name: str) -> str:
    """``auto`` → ``cuda`` when available, else ``cpu``; ``cuda`` without a GPU is an error."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' requested but torch sees no CUDA device; use "
                          "--device cpu (or auto)")
    return name


def init_from_env(device_type: str, timeout_s: float = 1800.0) -> DistContext:
    """Join the process group described by torchrun's environment variables.

    ``device_type`` is ``"cpu"`` (gloo) or ``"cuda"`` (NCCL, one GPU per process chosen by
    ``LOCAL_RANK``).  Returns a single-process context when ``WORLD_SIZE`` is unset or 1.
    """
    world = env_world_size()
    if world <= 1:
        if device_type == "cuda":
            return DistContext(device=torch.device("cuda", torch.cuda.current_device()))
        return DistContext()
    rank = int(os.environ["RANK"])
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if device_type == "cuda":
        if local_rank >= torch.cuda.device_count():
            raise RuntimeError(
                f"LOCAL_RANK {local_rank} but only {torch.cuda.device_count()} CUDA device(s) "
                "are visible: start at most that many processes per node (--nproc-per-node)"
            )
        torch.cuda.set_device(local_rank)
        device = torch.device("cuda", local_rank)
        backend = "nccl"
    else:
        device = torch.device("cpu")
        backend = "gloo"
    if not dist.is_initialized():
        kwargs = {"device_id": device} if backend == "nccl" else {}
        dist.init_process_group(backend=backend, rank=rank, world_size=world,
                                timeout=datetime.timedelta(seconds=timeout_s), **kwargs)
    return DistContext(rank=rank, world_size=world, local_rank=local_rank, backend=backend,
                       device=device)


def destroy(ctx: DistContext) -> None:
    """Barrier, then tear the process group down (no-op for a single process)."""
    if ctx.enabled and dist.is_initialized():
        ctx.barrier()
        dist.destroy_process_group()


class EpochSampler(Sampler):
    """Each epoch's order derived from (seed, epoch) alone, sharded over processes.

    Yields ``(epoch, index)`` pairs: the epoch travels with the index to the worker process so
    the item's augmentation can be seeded from (seed, epoch, index) too
    (:class:`egagrasp.engine.reproducibility.SeededItems`); persistent workers never need to be told the epoch.

    Like ``DistributedSampler`` (drop_last=False), the shuffled order is padded by wrapping
    around to a multiple of ``num_replicas`` and process ``rank`` takes every
    ``num_replicas``-th item from position ``rank``.  ``set_epoch(epoch, start)`` selects the
    epoch and skips the first ``start`` items of this process's shard (resuming mid-epoch).
    """

    def __init__(self, indices: Sequence[int] | np.ndarray, *, seed: int, shuffle: bool = True,
                 num_replicas: int = 1, rank: int = 0) -> None:
        self.indices = np.asarray(indices, dtype=np.int64)
        if self.indices.size == 0:
            raise ValueError("EpochSampler needs at least one index")
        self.seed = seed
        self.shuffle = shuffle
        self.num_replicas = num_replicas
        self.rank = rank
        self.epoch = 0
        self.start = 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch = int(epoch)
        self.start = int(start)

    def shard(self, epoch: int) -> np.ndarray:
        """This process's dataset indices for ``epoch``, in order."""
        order = self.indices
        if self.shuffle:
            g = torch.Generator().manual_seed(derive_seed(self.seed, "order", epoch))
            order = order[torch.randperm(len(order), generator=g).numpy()]
        n = -(-len(order) // self.num_replicas) * self.num_replicas
        if n > len(order):
            order = np.resize(order, n)  # wraps around, as DistributedSampler pads
        return order[self.rank::self.num_replicas]

    def __len__(self) -> int:
        return max(0, -(-len(self.indices) // self.num_replicas) - self.start)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        for i in self.shard(self.epoch)[self.start:]:
            yield self.epoch, int(i)
