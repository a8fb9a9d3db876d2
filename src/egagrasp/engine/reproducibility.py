"""Reproducible training: seeding, RNG capture for checkpoints, per-item seeded datasets.

Every random stream of a run is *derived* from (seed, purpose, epoch, ...) with
:func:`~egagrasp.engine.distributed.derive_seed` rather than drawn from a generator that
advances: the epoch's shuffle from (seed, epoch), each item's augmentation from (seed, epoch,
index) (:class:`SeededItems`) and the training step's dropout from (seed, epoch, step, rank).
What is left in the global generators is saved with each checkpoint (:func:`rng_state`) and
restored on resume (:func:`set_rng_state`), so a resumed run is bit-identical on CPU.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import sys
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, get_worker_info

from .distributed import derive_seed


def seed_all(seed: int) -> None:
    """Seed Python's, NumPy's and torch's CPU global generators from one 63-bit seed."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.default_generator.manual_seed(seed)


@contextlib.contextmanager
def preserved_global_rng() -> Iterator[None]:
    """Restore the global generators (Python, NumPy, torch CPU) on exit."""
    state = random.getstate(), np.random.get_state(), torch.get_rng_state()
    try:
        yield
    finally:
        random.setstate(state[0])
        np.random.set_state(state[1])
        torch.set_rng_state(state[2])


def rng_state() -> dict[str, Any]:
    """The global RNG states, as types ``torch.load(weights_only=True)`` accepts."""
    version, mt, gauss = random.getstate()
    npst = np.random.get_state(legacy=False)
    state = {
        "python": [version, list(mt), gauss],
        "numpy": {"key": torch.from_numpy(npst["state"]["key"].astype(np.int64)),
                  "pos": int(npst["state"]["pos"]), "has_gauss": int(npst["has_gauss"]),
                  "gauss": float(npst["gauss"])},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Put back what :func:`rng_state` captured."""
    version, mt, gauss = state["python"]
    random.setstate((version, tuple(mt), gauss))
    n = state["numpy"]
    np.random.set_state({"bit_generator": "MT19937",
                         "state": {"key": n["key"].numpy().astype(np.uint32), "pos": n["pos"]},
                         "has_gauss": n["has_gauss"], "gauss": n["gauss"]})
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        with contextlib.suppress(RuntimeError, IndexError):
            torch.cuda.set_rng_state_all(state["cuda"])


def seed_step(seed: int, epoch: int, step: int, rank: int, cuda: bool) -> None:
    """Seed the generators the training step draws from (dropout, ...) for this step alone:
    a run is resumable at any step."""
    s = derive_seed(seed, "step", epoch, step, rank)
    torch.default_generator.manual_seed(s)
    if cuda:
        torch.cuda.manual_seed(s)


def use_deterministic(enabled: bool, cuda: bool) -> None:
    """Deterministic kernels (warnings only where torch has none); cuDNN autotuning only
    when not deterministic."""
    if enabled:
        if cuda:
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
            torch.backends.cudnn.deterministic = True
        torch.use_deterministic_algorithms(True, warn_only=True)
    if cuda:
        torch.backends.cudnn.benchmark = not enabled


def use_threads_of(threads: int | None, announce: bool = True) -> None:
    """Resume with the interrupted run's CPU thread count (``training_state["num_threads"]``):
    float reductions are split across threads, and with another count (OMP_NUM_THREADS or
    the machine differ) they sum in another order and the result is no longer bit-identical."""
    if not threads or int(threads) == torch.get_num_threads():
        return
    if announce:
        print(f"resume: using {threads} CPU thread(s) as the interrupted run did "
              f"(this process had {torch.get_num_threads()}), so the result is "
              "bit-identical", file=sys.stderr)
    torch.set_num_threads(int(threads))


class SeededItems(Dataset):
    """Wraps a dataset so item ``(epoch, i)`` is augmented with randomness derived from
    (seed, epoch, i) alone: independent of worker count, worker assignment and history (what
    makes resuming exact).

    Datasets with ``sample(i, rng)`` (the project's image datasets) get a fresh
    ``numpy.random.Generator``; for any other dataset the global RNGs (Python, NumPy, torch) are
    seeded around ``dataset[i]``, and restored afterwards in the main process
    (``num_workers=0``) so data loading does not disturb the training step's randomness.
    """

    def __init__(self, dataset: Dataset, seed: int) -> None:
        self.dataset = dataset
        self.seed = seed
        self._sample = getattr(dataset, "sample", None)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]) -> Any:
        epoch, i = key
        s = derive_seed(self.seed, "item", epoch, i)
        if self._sample is not None:
            return self._sample(i, np.random.default_rng(s))
        if get_worker_info() is None:
            with preserved_global_rng():
                seed_all(s)
                return self.dataset[i]
        seed_all(s)
        return self.dataset[i]


def worker_init(worker_id: int) -> None:
    """``worker_init_fn`` of the training loaders."""
    # items are re-seeded one by one (SeededItems); this only keeps workers from sharing state
    # and from oversubscribing the cores
    torch.set_num_threads(1)
    seed_all(torch.initial_seed() % 2**63)
    # Ctrl-C (and torchrun's SIGTERM) can reach the whole process group: the main process
    # stops cleanly and shuts its workers down, so they ignore both (a worker killed by a signal
    # would make the main process raise mid-checkpoint); an orphaned worker exits by itself
    # (torch's parent watchdog)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
