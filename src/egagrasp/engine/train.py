"""Training: ``train(TrainConfig) -> RunResult`` (also what ``egagrasp train`` and torchrun run).

Protocol (REFERENCE.md §1): the dataset is split k-fold (image-wise or object-wise); fold
``fold`` is the test split, a validation share is carved out of the *training* part, the model
is selected on validation accuracy (rectangle metric, :func:`egagrasp.engine.evaluate.evaluate`)
and the test split is evaluated once, at the end, with the selected weights.  The test split
never influences training or selection.

A run folder holds::

    config.yaml     the resolved options (file + command line)
    log.txt         human-readable log, one line per epoch
    metrics.jsonl   one JSON object per epoch (losses per head, val accuracy, lr, time, img/s)
    last.pt         an egagrasp checkpoint + "training_state" (optimizer, scheduler, epoch,
                    step, RNG states, best score, sampler position): what --resume reads
    best.pt         the selected model, a plain egagrasp checkpoint (models.load reads it)
    results.json    the final test result (written once the last epoch is done)
    tb/             TensorBoard events (when tensorboard is installed)

Exact resumption: every random stream is *derived* from (seed, purpose, epoch, ...) rather than
drawn from a generator that advances: the epoch's shuffle from (seed, epoch), each item's
augmentation from (seed, epoch, index), and the training step's dropout from (seed, epoch,
step, rank).  A run stopped anywhere (after an epoch, or mid-epoch by Ctrl-C/SIGTERM) and
resumed reaches bit-identical weights on CPU, whatever the number of data-loader workers.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import signal
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Subset, get_worker_info

from egagrasp.data.base import EXTRA_TARGETS, TARGET_KEYS
from egagrasp.data.guard import SkipLog, SkipUnreadable, collate
from egagrasp.errors import DatasetError, EgaGraspError
from egagrasp.fileio import atomic_write
from egagrasp.grasp.metric import FEW_IMAGES, accuracy_text
from egagrasp.preprocessing import Preprocessing

from .config import RESUME_MAY_CHANGE, ConfigError, TrainConfig
from .distributed import DistContext, EpochSampler, derive_seed, destroy, init_from_env
from .losses import GraspLoss, grasp_loss

STATE_FORMAT = "egagrasp-train-state"
STATE_VERSION = 1
LOSS_NAMES = GraspLoss._fields  # total, quality, cos, sin, width


@dataclass
class RunResult:
    """What a training run produced.  Accuracies are fractions in [0, 1]."""

    run_dir: Path
    best_checkpoint: Path
    last_checkpoint: Path
    epochs_completed: int
    best_epoch: int
    best_val_accuracy: float | None
    test_accuracy: float | None
    test: dict[str, Any] | None
    history: list[dict[str, Any]] = field(default_factory=list)
    interrupted: bool = False
    rank: int = 0  # this process's rank in a distributed run (only rank 0 writes files)


# -- randomness ----------------------------------------------------------------------------

def _seed_all(seed: int) -> None:
    """Seed Python's, NumPy's and torch's CPU global generators from one 63-bit seed."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.default_generator.manual_seed(seed)


@contextlib.contextmanager
def _preserved_global_rng() -> Iterator[None]:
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
            with _preserved_global_rng():
                _seed_all(s)
                return self.dataset[i]
        _seed_all(s)
        return self.dataset[i]


def _worker_init(worker_id: int) -> None:
    # items are re-seeded one by one (SeededItems); this only keeps workers from sharing state
    # and from oversubscribing the cores
    torch.set_num_threads(1)
    _seed_all(torch.initial_seed() % 2**63)
    # Ctrl-C (and torchrun's SIGTERM) can reach the whole process group: the main process
    # stops cleanly and shuts its workers down, so they ignore both (a worker killed by a signal
    # would make the main process raise mid-checkpoint); an orphaned worker exits by itself
    # (torch's parent watchdog)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


# -- signals ---------------------------------------------------------------------------------

class _StopRequest:
    """SIGINT/SIGTERM set a flag checked between steps; a second signal aborts at once."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handler(self, signum, frame) -> None:
        if self.signum is not None:  # second signal: give up on the clean stop
            self.restore()
            raise KeyboardInterrupt
        self.signum = signum
        # the handler runs between any two bytecodes of the main thread: it must never raise
        # there (a print to the buffered sys.stderr raises when the signal lands inside another
        # write to it, e.g. tqdm's bar, and BrokenPipeError when stderr is gone), or the
        # exception would surface in whatever code was running — so write to fd 2 directly
        with contextlib.suppress(OSError):
            os.write(2, f"\n{signal.Signals(signum).name}: finishing this step, then saving a "
                        "checkpoint (press again to abort)\n".encode())

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not the main thread: leave signals alone
                return

    def restore(self) -> None:
        for sig, prev in self._previous.items():
            with contextlib.suppress(ValueError, TypeError):
                signal.signal(sig, prev)
        self._previous.clear()

    @property
    def requested(self) -> bool:
        return self.signum is not None


# -- logs --------------------------------------------------------------------------------------

class _RunLog:
    """log.txt + metrics.jsonl (+ TensorBoard when importable); silent on ranks other than 0."""

    def __init__(self, run_dir: Path, enabled: bool, tensorboard: bool) -> None:
        self.enabled = enabled
        self.run_dir = run_dir
        self.tb = None
        if not enabled:
            return
        self.text = open(run_dir / "log.txt", "a", buffering=1)  # noqa: SIM115 - closed in close()
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(log_dir=str(run_dir / "tb"))
            except ImportError:
                self.info("tensorboard is not installed: no TensorBoard logs (pip install "
                          "'egagrasp[tensorboard]'); log.txt and metrics.jsonl are written as usual")

    def info(self, msg: str, echo: bool = True) -> None:
        if not self.enabled:
            return
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        self.text.write(f"{stamp}  {msg}\n")
        if echo:
            print(msg, file=sys.stderr, flush=True)

    def epoch(self, record: dict[str, Any]) -> None:
        if not self.enabled:
            return
        with open(self.run_dir / "metrics.jsonl", "a") as f:
            f.write(json.dumps(record) + "\n")
        if self.tb is not None:
            e = record["epoch"]
            for name in LOSS_NAMES:
                key = "loss" if name == "total" else f"loss_{name}"
                self.tb.add_scalar(f"train/{key}", record[key], e)
            for key in ("val_loss", "val_accuracy"):
                if record.get(key) is not None:
                    self.tb.add_scalar(f"val/{key.removeprefix('val_')}", record[key], e)
            self.tb.add_scalar("lr", record["lr"], e)
            self.tb.add_scalar("speed/images_per_s", record["images_per_s"], e)
            self.tb.add_scalar("speed/data_wait", record["data_wait"], e)
            self.tb.flush()

    def image(self, tag: str, image: np.ndarray, epoch: int) -> None:
        if self.tb is not None:
            self.tb.add_image(tag, image, epoch, dataformats="CHW")

    def close(self) -> None:
        if not self.enabled:
            return
        if self.tb is not None:
            self.tb.close()
        self.text.close()


def _truncate_jsonl(path: Path, epochs: int) -> list[dict[str, Any]]:
    """Keep the records of the first ``epochs`` epochs (a crash can leave one more)."""
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:  # a line torn by a crash mid-write
            continue
    records = [r for r in records if r.get("epoch", 0) <= epochs]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in records))
    os.replace(tmp, path)
    return records


# -- checkpoints of a run ----------------------------------------------------------------------

#: each save renames the previous complete file to this name first (see fileio.atomic_write)
PREVIOUS = {"last.pt": "last.prev.pt", "best.pt": "best.prev.pt"}


def _save_keeping_previous(ckpt: dict[str, Any], path: Path) -> None:
    atomic_write(path, lambda f: torch.save(ckpt, f), fsync=True,
                 keep_previous=path.with_name(PREVIOUS[path.name]))


def _why_unreadable(path: Path, exc: BaseException | None = None) -> str:
    """One line on why ``path`` is no checkpoint we can use (never torch's advice to load
    with weights_only=False: a file that needs it is refused)."""
    import pickle

    from egagrasp.fileio import missing_or_empty

    why, size = missing_or_empty(path)
    if why is not None:
        return why
    if isinstance(exc, pickle.UnpicklingError):
        return "not a plain checkpoint (it needs arbitrary unpickling): refused"
    if isinstance(exc, (EOFError, RuntimeError)):
        return f"truncated or corrupt ({size} bytes)"
    if exc is not None:
        return f"unreadable ({type(exc).__name__})"
    return "holds no training state"


def _load_checkpoint(path: Path) -> tuple[dict[str, Any] | None, str | None]:
    """(the checkpoint dict, None) or (None, why it cannot be used)."""
    if not path.is_file():
        return None, "no such file"
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, empty file, a pickle of arbitrary objects, text
        return None, _why_unreadable(path, exc)
    if not isinstance(state, dict) or not isinstance(state.get("state_dict"), dict):
        return None, "not an egagrasp checkpoint (no state_dict)"
    return state, None


def _read_resume_state(run: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """(checkpoint, training state) from last.pt, else from last.prev.pt (the save before),
    saying so; ConfigError with one line naming the file(s) when neither can be used."""
    problems = []
    for name in ("last.pt", PREVIOUS["last.pt"]):
        path = run / name
        state, why = _load_checkpoint(path)
        ts = state.get("training_state") if state is not None else None
        if state is not None and (not isinstance(ts, dict) or ts.get("format") != STATE_FORMAT):
            state, why = None, "holds no training state"
        if state is not None:
            if problems:
                print(f"warning: {problems[0]}; resuming from {path} (the checkpoint saved "
                      f"before it, epoch {ts.get('epoch')} step {ts.get('step_in_epoch', 0)})",
                      file=sys.stderr, flush=True)
            return state, ts
        if name == "last.pt" or path.exists():
            problems.append(f"cannot resume from {path}: {why}")
    raise ConfigError("; ".join(problems) + " (and no earlier checkpoint to fall back to)")


def _read_best(run: Path, ts: dict[str, Any]) -> dict[str, torch.Tensor] | None:
    """Weights of the epoch the training state selected (best.pt, else best.prev.pt);
    None when no model was selected yet."""
    epoch = (ts.get("best") or {}).get("epoch", 0)
    if not epoch:
        return None
    problems = []
    for name in ("best.pt", PREVIOUS["best.pt"]):
        path = run / name
        state, why = _load_checkpoint(path)
        if state is not None and (state.get("meta") or {}).get("epoch") != epoch:
            state, why = None, (f"holds epoch {(state.get('meta') or {}).get('epoch')}, not "
                                f"the selected epoch {epoch}")
        if state is not None:
            if problems:
                print(f"warning: {problems[0]}; using {path} (epoch {epoch})", file=sys.stderr,
                      flush=True)
            return state["state_dict"]
        if name == "best.pt" or path.exists():
            problems.append(f"cannot read the selected model {path}: {why}")
    raise ConfigError("; ".join(problems) + f" (cannot resume {run}: the weights of epoch "
                      f"{epoch}, which validation selected, are lost)")


# -- setup helpers -------------------------------------------------------------------------------

def resolve_device(name: str) -> str:
    """``auto`` → ``cuda`` when available, else ``cpu``; ``cuda`` without a GPU is an error."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' requested but torch sees no CUDA device; use "
                          "--device cpu (or auto)")
    return name


def default_workers() -> int:
    """Data-loader workers per process: the cores of this node shared by its processes, ≤ 4."""
    local = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(0, min(4, cores // max(1, local)))


def split_indices(cfg: TrainConfig, dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(train, val, test) index arrays for ``cfg``'s split, fold and validation share.

    The test split is fold ``cfg.fold`` of a ``cfg.folds``-fold split (image-wise: items;
    object-wise: whole objects); validation is carved from the remaining training part, by
    object for an object-wise split, so no object is shared between any two of the three.
    """
    from egagrasp.data import splits

    n = len(dataset)
    groups = None if cfg.split == "iw" else [str(g) for g in dataset.object_ids]
    if cfg.folds == 1:  # no test split: every item trains (a fine-tune's final model)
        idx = np.arange(n, dtype=np.int64)
        if cfg.val_fraction > 0 and n >= 2:
            train, val = splits.train_val_split(idx, cfg.val_fraction, seed=cfg.split_seed,
                                                groups=groups)
            return (np.asarray(train, dtype=np.int64), np.asarray(val, dtype=np.int64),
                    np.zeros(0, dtype=np.int64))
        return idx, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    try:
        trainval, test = splits.kfold_split(n if groups is None else groups, cfg.folds,
                                            cfg.fold, seed=cfg.split_seed)
        val = np.zeros(0, dtype=np.int64)
        train = trainval
        if cfg.val_fraction > 0 and len(trainval) >= 2:
            train, val = splits.train_val_split(trainval, cfg.val_fraction,
                                                seed=cfg.split_seed, groups=groups)
    except ValueError as exc:
        what = "images" if groups is None else f"objects ({len(set(groups))} in the dataset)"
        raise ConfigError(f"cannot split {n} items by {what} into folds={cfg.folds} with "
                          f"val_fraction={cfg.val_fraction}: {exc}") from exc
    if len(train) == 0:
        raise ConfigError(f"the training split is empty ({n} items, folds={cfg.folds}, "
                          f"val_fraction={cfg.val_fraction})")
    train = np.asarray(train, dtype=np.int64)
    if cfg.train_images is not None and cfg.train_images < len(train):
        # a seeded prefix of one permutation: the subsets of a data-size curve are nested
        # (741 ⊂ 2,500 ⊂ all) and validation and test stay those of the full split
        order = np.random.default_rng(cfg.split_seed + 7919).permutation(len(train))
        train = np.sort(train[order[: cfg.train_images]])
    return (train, np.asarray(val, dtype=np.int64), np.asarray(test, dtype=np.int64))


def _check_input_size(model: nn.Module, size: int) -> None:
    m = getattr(model, "size_multiple", 1)
    low = getattr(model, "min_size", 1)
    if size % m or size < low:
        near = max(low, -(-size // m) * m)
        raise ConfigError(f"model {model.model_config['name']!r} needs input_size a multiple of "
                          f"{m} and at least {low}; got {size} (e.g. {near})")


def _plain_state_dict(module: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}


def _sample_image(module: nn.Module, dataset, index: int, prep: Preprocessing,
                  device: torch.device) -> np.ndarray:
    """1×H×4W image: input depth | target quality | predicted quality | predicted width."""
    item = dataset[index]
    x = item["x"][None].to(device)
    with torch.inference_mode():
        out = module(x)
    ch = prep.channels.index("d") if "d" in prep.channels else 0
    depth = item["x"][ch].float()
    depth = (depth - depth.min()) / (depth.max() - depth.min() + 1e-9)
    panels = [depth, item["quality"][0].float(), out.quality[0, 0].float().cpu().clamp(0, 1),
              out.width[0, 0].float().cpu().clamp(0, 1)]
    return torch.cat(panels, dim=1)[None].numpy()


# -- the trainer ---------------------------------------------------------------------------------

class _Trainer:
    def __init__(self, cfg: TrainConfig, ctx: DistContext,
                 on_step: Callable[[int, int], None] | None,
                 datasets: tuple[Dataset, Dataset] | None = None) -> None:
        self.cfg = cfg
        self.datasets = datasets
        self.ctx = ctx
        self.on_step = on_step
        self.device = ctx.device
        self.cuda = self.device.type == "cuda"
        self.run_dir = Path(cfg.resume or cfg.out)
        self.stop = _StopRequest()

    # collective helpers ------------------------------------------------------------------------
    def _on_main(self, fn: Callable[[], Any]) -> Any:
        """Run ``fn`` on rank 0 and give every rank its result (or its error)."""
        if not self.ctx.enabled:
            return fn()
        import torch.distributed as dist

        box: list[Any] = [None]
        if self.ctx.is_main:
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

    # setup -----------------------------------------------------------------------------------------
    def _lock_run_dir(self) -> None:
        """Rank 0: hold an exclusive lock on ``RUN/.lock`` for the whole run, so a second
        ``train`` (a resume started while the first still runs) is refused instead of both
        writing the same checkpoints."""
        import fcntl

        self.run_dir.mkdir(parents=True, exist_ok=True)
        f = open(self.run_dir / ".lock", "a+")  # noqa: SIM115 - held until the process ends
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            who = f.read().strip() or "another process"
            f.close()
            raise ConfigError(f"{self.run_dir} is being trained right now ({who}); wait for it "
                              "to finish or stop it (Ctrl-C saves a checkpoint) before "
                              "--resume") from None
        f.seek(0)
        f.truncate()
        f.write(f"egagrasp train, pid {os.getpid()}\n")
        f.flush()
        self._lock_file = f

    def _stop_workers(self) -> None:
        """Shut the persistent data workers down now: left to the interpreter's exit after an
        exception (the traceback keeps the loaders alive), they kept a crashed run's process
        alive and its run folder locked."""
        for name in ("loader", "val_loader"):
            loader = getattr(self, name, None)
            it = getattr(loader, "_iterator", None)
            if it is not None and hasattr(it, "_shutdown_workers"):
                it._shutdown_workers()
                loader._iterator = None

    def _unlock_run_dir(self) -> None:
        f = getattr(self, "_lock_file", None)
        if f is not None:
            f.close()
            self._lock_file = None

    def _prepare_run_dir(self) -> dict[str, Any] | None:
        """Rank 0: check/create the run folder; return the resume state (or None)."""
        cfg, run = self.cfg, self.run_dir
        if cfg.resume or not (run / "last.pt").exists():
            self._lock_run_dir()
        if cfg.resume:
            cfg_path, last = run / "config.yaml", run / "last.pt"
            if not cfg_path.is_file() or not (last.is_file() or (run / PREVIOUS["last.pt"]).is_file()):
                raise ConfigError(f"cannot resume {run}: it holds no config.yaml and last.pt "
                                  "(is it a run folder written by egagrasp train?)")
            saved = TrainConfig.load(cfg_path)
            diffs = {k: v for k, v in saved.differences(cfg).items() if k not in RESUME_MAY_CHANGE}
            if diffs:
                listed = "; ".join(f"{k}: {a!r} → {b!r}" for k, (a, b) in diffs.items())
                raise ConfigError(
                    f"cannot resume {run} exactly with changed options ({listed}); only "
                    f"{', '.join(sorted(RESUME_MAY_CHANGE))} may change. Start from "
                    f"TrainConfig.load('{cfg_path}') or pass only --resume (and --epochs)")
            state, ts = _read_resume_state(run)
            best = _read_best(run, ts)
            if best is not None:
                ts["best_state_dict"] = best
            ts["state_dict"] = state["state_dict"]
            return ts
        if (run / "last.pt").exists():
            raise ConfigError(f"{run} already holds a run (last.pt): continue it with "
                              f"--resume {run}, or choose another --out")
        run.mkdir(parents=True, exist_ok=True)
        return None

    def _setup(self) -> None:
        cfg, ctx = self.cfg, self.ctx
        from egagrasp import models
        from egagrasp.data import open_dataset

        if cfg.batch_size % ctx.world_size:
            raise ConfigError(f"batch_size {cfg.batch_size} (global) is not divisible by the "
                              f"{ctx.world_size} processes; use a multiple of {ctx.world_size}")
        self.batch = cfg.batch_size // ctx.world_size
        self.deterministic = (not self.cuda) if cfg.deterministic is None else cfg.deterministic
        self._det_before = torch.are_deterministic_algorithms_enabled()
        if self.deterministic:
            if self.cuda:
                os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
                torch.backends.cudnn.deterministic = True
            torch.use_deterministic_algorithms(True, warn_only=True)
        if self.cuda:
            torch.backends.cudnn.benchmark = not self.deterministic
        amp = cfg.amp
        if amp == "auto":
            amp = "bf16" if self.cuda and torch.cuda.is_bf16_supported() else "none"
        if amp == "fp16" and not self.cuda:
            raise ConfigError("amp fp16 needs CUDA; on CPU use amp none or bf16")
        self.amp = amp
        self.amp_dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(amp)
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=amp == "fp16")
        self.channels_last = self.cuda if cfg.channels_last is None else cfg.channels_last
        self.memory_format = torch.channels_last if self.channels_last else torch.contiguous_format

        # data
        self.prep = Preprocessing(input_size=cfg.input_size, crop=cfg.crop, **cfg.preprocessing)
        opts = dict(cfg.dataset_options)
        if cfg.cache_dir:
            opts["cache_dir"] = cfg.cache_dir
        augment = cfg.augment_resolved
        if self.datasets is not None:
            self.train_ds, self.eval_ds = self.datasets
        elif cfg.root is None:
            raise ConfigError("no dataset root: pass --root DIR (or root: in the config file)")
        else:
            self.train_ds = open_dataset(cfg.dataset, cfg.root, prep=self.prep, augment=augment,
                                         **opts)
            self.eval_ds = (open_dataset(cfg.dataset, cfg.root, prep=self.prep, augment=False,
                                         **opts) if augment else self.train_ds)
        # the dataset resolves defaults (e.g. Cornell's centre-crop size); the checkpoint must
        # record the resolved values, or inference on camera frames would crop differently
        resolved = getattr(self.train_ds, "prep", None)
        # (a fine-tune keeps its starting model's preprocessing exactly: it runs as that one)
        if isinstance(resolved, Preprocessing) and cfg.init is None:
            self.prep = resolved
        self.train_idx, self.val_idx, self.test_idx = split_indices(cfg, self.train_ds)
        self.workers = default_workers() if cfg.num_workers is None else cfg.num_workers

        # model
        _seed_all(derive_seed(cfg.seed, "init"))
        model = models.build(cfg.model, in_channels=self.prep.in_channels, **cfg.model_options)
        _check_input_size(model, cfg.input_size)
        #: the preprocessing the checkpoints record (the datasets use ``self.prep``)
        self.model_prep = self.prep
        if cfg.init is not None:  # fine-tuning: start from those weights (resume overwrites)
            from egagrasp.models import checkpoint
            from egagrasp.models.hub import resolve

            start = checkpoint.read(resolve(cfg.init))
            model.load_state_dict(start["state_dict"])
            # the fine-tune runs exactly as the model it came from: the training-only keys
            # its options added to ``extra`` (crops anywhere, …) stay in the run's config
            self.model_prep = self.prep.replace(
                extra=dict((start.get("preprocessing") or {}).get("extra") or {}))
        self.encoder = encoder_parameters(model) if cfg.freeze_encoder_epochs else []
        if cfg.freeze_encoder_epochs and not self.encoder:
            raise ConfigError(f"freeze_encoder_epochs: {cfg.model} has no encoder this can "
                              "find (no upsampling layer)")
        if cfg.freeze_encoder_epochs and ctx.enabled:
            raise ConfigError("freeze_encoder_epochs is not supported in distributed runs")
        model.preprocessing = self.model_prep
        model.to(self.device, memory_format=self.memory_format)
        if ctx.enabled and cfg.sync_bn and self.cuda:
            model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        self.model = model
        if ctx.enabled:
            from torch.nn.parallel import DistributedDataParallel as DDP

            self.net = DDP(model, device_ids=[self.device.index] if self.cuda else None)
        else:
            self.net = model
        opt_cls = torch.optim.AdamW if cfg.optimizer == "adamw" else torch.optim.Adam
        self.opt = opt_cls(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        if cfg.scheduler == "cosine":
            self.sched = torch.optim.lr_scheduler.CosineAnnealingLR(
                self.opt, T_max=cfg.epochs, eta_min=cfg.min_lr)
        elif cfg.scheduler == "step":
            self.sched = torch.optim.lr_scheduler.StepLR(self.opt, step_size=cfg.step_size,
                                                         gamma=cfg.step_gamma)
        else:
            self.sched = None

        # loaders
        pin = self.cuda
        self.sampler = EpochSampler(self.train_idx, seed=cfg.seed, num_replicas=ctx.world_size,
                                    rank=ctx.rank)
        # an item whose files cannot be used is dropped from its batch and counted (the same
        # items every epoch, so resuming stays exact); see egagrasp.data.guard
        self.loader = DataLoader(
            SkipUnreadable(SeededItems(self.train_ds, cfg.seed)), batch_size=self.batch,
            sampler=self.sampler, collate_fn=collate,
            num_workers=self.workers, pin_memory=pin, persistent_workers=self.workers > 0,
            worker_init_fn=_worker_init, prefetch_factor=4 if self.workers else None,
            generator=torch.Generator().manual_seed(derive_seed(cfg.seed, "loader")))
        self.val_shard = self.val_idx[ctx.rank::ctx.world_size]
        self.test_shard = self.test_idx[ctx.rank::ctx.world_size]
        self.eval_batch = cfg.eval_batch_size or max(1, self.batch)
        self.val_loader = None
        if len(self.val_shard):
            self.val_loader = DataLoader(
                Subset(SkipUnreadable(self.eval_ds), self.val_shard.tolist()),
                batch_size=self.eval_batch, collate_fn=collate,
                num_workers=min(self.workers, 2), pin_memory=pin,
                persistent_workers=self.workers > 0, worker_init_fn=_worker_init)

        # progress of the run
        self.epoch = 0            # completed epochs
        self.step_in_epoch = 0    # steps of the current epoch already done (resume mid-epoch)
        self.global_step = 0
        self.best = {"epoch": 0, "val_accuracy": None, "val_loss": None}
        self.best_sd: dict[str, torch.Tensor] | None = None
        self.history: list[dict[str, Any]] = []
        self.partial = None       # running sums of an interrupted epoch
        self.skips = SkipLog(list(getattr(self.train_ds, "item_ids", []) or []) or None)

    def _restore(self, ts: dict[str, Any]) -> None:
        cfg = self.cfg
        if ts.get("world_size") != self.ctx.world_size and ts.get("step_in_epoch", 0):
            raise ConfigError(
                f"{self.run_dir} stopped mid-epoch with {ts.get('world_size')} process(es); "
                f"resume it with the same number (now {self.ctx.world_size})")
        threads = ts.get("num_threads")
        if not self.cuda and threads and int(threads) != torch.get_num_threads():
            # the interrupted run's thread count, or the resumed run is not bit-identical
            # (OMP_NUM_THREADS or the machine differ): the cause of the 1-in-7 case
            if self.ctx.is_main:
                print(f"resume: using {threads} CPU thread(s) as the interrupted run did "
                      f"(this process had {torch.get_num_threads()}), so the result is "
                      "bit-identical", file=sys.stderr)
            torch.set_num_threads(int(threads))
        self.model.load_state_dict(ts["state_dict"])
        self.opt.load_state_dict(ts["optimizer"])
        if self.sched is not None and ts.get("scheduler") is not None:
            self.sched.load_state_dict(ts["scheduler"])
            if cfg.scheduler == "cosine":
                self.sched.T_max = cfg.epochs  # the run may have been extended
        if ts.get("scaler"):
            self.scaler.load_state_dict(ts["scaler"])
        self.epoch = int(ts["epoch"])
        self.step_in_epoch = int(ts["step_in_epoch"])
        self.global_step = int(ts["global_step"])
        self.best = dict(ts["best"])
        self.best_sd = ts.get("best_state_dict")
        self.history = list(ts.get("history", []))
        self.partial = ts.get("partial")
        self.skips.load_state(ts.get("skipped_items", []))
        set_rng_state(ts["rng"])

    # checkpoints -------------------------------------------------------------------------------
    def _meta(self, kind: str) -> dict[str, Any]:
        return {"kind": kind, "epoch": self.epoch, "global_step": self.global_step,
                "best_epoch": self.best["epoch"], "val_accuracy": self.best["val_accuracy"],
                "dataset": self.cfg.dataset, "split": self.cfg.split, "fold": self.cfg.fold,
                "folds": self.cfg.folds, "seed": self.cfg.seed, "config": self.cfg.to_dict()}

    def _save_last(self, partial: dict[str, Any] | None = None) -> None:
        from egagrasp.models.checkpoint import checkpoint_dict

        if not self.ctx.is_main:
            return
        ckpt = checkpoint_dict(self.model, self.model_prep, self._meta("last"))
        ckpt["training_state"] = {
            "format": STATE_FORMAT, "format_version": STATE_VERSION,
            "epoch": self.epoch, "step_in_epoch": self.step_in_epoch,
            "global_step": self.global_step, "world_size": self.ctx.world_size,
            # CPU float reductions are split across threads: a resume with another thread
            # count sums in another order and is no longer bit-identical
            "num_threads": torch.get_num_threads(),
            "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict() if self.sched is not None else None,
            "scaler": self.scaler.state_dict() if self.scaler.is_enabled() else None,
            "best": dict(self.best), "history": self.history, "partial": partial,
            "sampler": {"seed": self.cfg.seed, "epoch": self.epoch,
                        "start": self.step_in_epoch * self.batch},
            "rng": rng_state(),
            "skipped_items": self.skips.to_state(),
        }
        _save_keeping_previous(ckpt, self.run_dir / "last.pt")

    def _save_best(self) -> None:
        from egagrasp.models.checkpoint import checkpoint_dict

        if self.ctx.is_main:
            _save_keeping_previous(checkpoint_dict(self.model, self.model_prep,
                                                   self._meta("best")),
                                   self.run_dir / "best.pt")

    # one epoch ----------------------------------------------------------------------------------
    def _train_epoch(self, log: _RunLog) -> dict[str, Any] | None:
        """Train one epoch (or its remainder); None when stopped by a signal."""
        from tqdm import tqdm

        cfg, ctx, e = self.cfg, self.ctx, self.epoch
        self.sampler.set_epoch(e, start=self.step_in_epoch * self.batch)
        weights = cfg.loss_weights
        p = self.partial or {}
        sums = torch.tensor(p.get("sums", [0.0] * len(LOSS_NAMES)), dtype=torch.float64,
                            device=self.device)
        images, wait, elapsed = p.get("images", 0), p.get("wait", 0.0), p.get("time", 0.0)
        self.partial = None
        steps = self.step_in_epoch + len(self.loader)
        show = cfg.progress and ctx.is_main
        bar = tqdm(total=steps, initial=self.step_in_epoch, unit="batch", leave=False,
                   desc=f"epoch {e + 1}/{cfg.epochs}", dynamic_ncols=True,
                   disable=None if show else True)  # None: shown on a terminal only
        self.net.train()
        frozen = e < cfg.freeze_encoder_epochs
        for p_ in self.encoder:
            p_.requires_grad_(not frozen)
        t0 = time.perf_counter() - elapsed
        last_post = 0.0
        it = iter(self.loader)
        while True:
            tw = time.perf_counter()
            try:
                batch = next(it)
            except StopIteration:
                break
            wait += time.perf_counter() - tw
            self.skips.add(batch.pop("skipped"))
            if "x" not in batch:  # every item of this batch was skipped: no step, same position
                self.step_in_epoch += 1
                bar.update(1)
                continue
            step = self.step_in_epoch
            x = batch["x"].to(self.device, non_blocking=True, memory_format=self.memory_format)
            target = {k: batch[k].to(self.device, non_blocking=True) for k in TARGET_KEYS + EXTRA_TARGETS if k in batch}
            # dropout etc. draw from a generator seeded per step: resumable anywhere
            s = derive_seed(cfg.seed, "step", e, step, ctx.rank)
            torch.default_generator.manual_seed(s)
            if self.cuda:
                torch.cuda.manual_seed(s)
            with torch.autocast(self.device.type, dtype=self.amp_dtype,
                                enabled=self.amp_dtype is not None):
                out = self.net(x)
            loss = grasp_loss(out, target, **weights)
            self.opt.zero_grad(set_to_none=True)
            self.scaler.scale(loss.total).backward()
            if cfg.grad_clip > 0:
                self.scaler.unscale_(self.opt)
                nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip)
            self.scaler.step(self.opt)
            self.scaler.update()
            n = x.shape[0]
            sums += torch.stack([t.detach().double() for t in loss]) * n
            images += n
            self.step_in_epoch += 1
            self.global_step += 1
            bar.update(1)
            now = time.perf_counter()
            if now - last_post > 0.5:  # reading the sums syncs a GPU: not every step
                last_post = now
                running = sums[0].item() / images
                if not math.isfinite(running):
                    raise FloatingPointError(f"the loss became {running} in epoch {e + 1} "
                                             f"(by step {step + 1}); lower --lr or check the data")
                bar.set_postfix(loss=f"{running:.4f}",
                                img_s=f"{images * ctx.world_size / (now - t0):.1f}")
            if self.on_step is not None:
                self.on_step(e, self.step_in_epoch)
            if ctx.any(self.stop.requested):
                bar.close()
                return {"stopped": True, "sums": sums.cpu().tolist(), "images": images,
                        "wait": wait, "time": time.perf_counter() - t0}
        bar.close()
        train_time = time.perf_counter() - t0
        tot = ctx.all_reduce_sum([*sums.cpu().tolist(), images, wait, train_time])
        k = len(LOSS_NAMES)
        if tot[k] == 0:
            why = "; ".join(r["message"] for r in self.skips.rows()[:3])
            raise DatasetError(f"no training image of epoch {e + 1} could be read ({why})")
        n_all = max(tot[k], 1.0)
        losses = [v / n_all for v in tot[:k]]
        if not math.isfinite(losses[0]):
            raise FloatingPointError(f"the loss became {losses[0]} in epoch {e + 1}; lower "
                                     "--lr or check the data")
        record = {"epoch": e + 1, "global_step": self.global_step}
        for name, v in zip(LOSS_NAMES, losses, strict=True):
            record["loss" if name == "total" else f"loss_{name}"] = v
        train_time = tot[k + 2] / ctx.world_size
        record.update(images=int(tot[k]), train_time_s=train_time,
                      images_per_s=tot[k] / max(train_time, 1e-9),
                      data_wait=tot[k + 1] / max(tot[k + 2], 1e-9))
        return record

    def _validate(self) -> dict[str, Any]:
        """Sharded validation: loss and rectangle-metric accuracy, summed over processes."""

        ctx, module = self.ctx, self.model
        ctx.broadcast_buffers(module)
        module.eval()
        loss_sum, n, correct, total = 0.0, 0, 0, 0
        with torch.inference_mode():
            if self.val_loader is not None:
                for batch in self.val_loader:
                    self.skips.add(batch.pop("skipped"))
                    if "x" not in batch:
                        continue
                    x = batch["x"].to(self.device, memory_format=self.memory_format)
                    target = {k: batch[k].to(self.device) for k in TARGET_KEYS + EXTRA_TARGETS if k in batch}
                    out = module(x)
                    loss_sum += grasp_loss(out, target, **self.cfg.loss_weights).total.item() \
                        * x.shape[0]
                    n += x.shape[0]
        if len(self.val_shard):
            correct, total, _ = self._evaluate(module, self.val_shard, optimize=False)
        module.train()
        loss_sum, n, correct, total = ctx.all_reduce_sum([loss_sum, n, correct, total])
        return {"val_loss": loss_sum / max(n, 1), "val_accuracy": correct / max(total, 1),
                "val_correct": int(correct), "val_total": int(total)}

    def _test(self) -> dict[str, Any] | None:
        """Evaluate the selected weights once on the test split (sharded)."""

        if not len(self.test_idx):
            return None
        if self.best_sd is not None:
            self.model.load_state_dict(self.best_sd)
        ctx = self.ctx
        correct = total = 0
        ms = [0.0, 0.0]
        if len(self.test_shard):
            correct, total, res = self._evaluate(self.model, self.test_shard)
            if res is not None:
                ms = [res.ms_network * total, res.ms_postprocess * total]
        correct, total, t_net, t_post = ctx.all_reduce_sum([correct, total, *ms])
        return {"accuracy": correct / max(total, 1), "correct": int(correct),
                "total": int(total), "ms_network": t_net / max(total, 1),
                "ms_postprocess": t_post / max(total, 1), "top_k": self.cfg.top_k,
                "images": self.test_idx.tolist()}

    def _evaluate(self, module: nn.Module, shard: np.ndarray, optimize: bool = True
                  ) -> tuple[int, int, Any]:
        """(correct, total, EvalResult | None) on ``shard`` without the images already known
        to be unusable; images evaluate skips are counted too (none usable: 0 of 0)."""
        from egagrasp.engine.evaluate import evaluate

        shard = np.asarray([i for i in shard if int(i) not in self.skips.items], dtype=np.int64)
        if not len(shard):
            return 0, 0, None
        try:
            res = evaluate(module, self.eval_ds, shard, preprocessing=self.prep,
                           top_k=self.cfg.top_k, batch_size=self.eval_batch,
                           device=self.device, optimize=optimize)
        except DatasetError:
            if not all(int(i) in self.skips.items for i in shard):
                raise
            return 0, 0, None
        self.skips.merge(res.skipped_items)
        return res.correct, res.total, res

    def skipped_counts(self) -> dict[str, int]:
        """Reason → images skipped: by the dataset scan (labels, missing or unreadable files)
        and while loading (unreadable, implausible depth, size mismatch)."""
        scan = getattr(self.train_ds, "skipped", None) or {}
        return dict(sorted((Counter(scan) + self.skips.counts()).items()))

    # the run ------------------------------------------------------------------------------------
    def run(self) -> RunResult:
        cfg, ctx = self.cfg, self.ctx
        threads_before = torch.get_num_threads()
        try:
            resume_state = self._on_main(self._prepare_run_dir)
            self._setup()
            if resume_state is not None:
                self._restore(resume_state)
        except BaseException:
            self._unlock_run_dir()
            torch.set_num_threads(threads_before)
            raise
        log = _RunLog(self.run_dir, ctx.is_main, cfg.tensorboard)
        try:
            return self._run(log, resumed=resume_state is not None)
        finally:
            self._unlock_run_dir()
            self._stop_workers()
            torch.set_num_threads(threads_before)  # a resume may have matched the old run's
            log.close()
            self.stop.restore()
            torch.use_deterministic_algorithms(self._det_before)

    def _header(self, log: _RunLog, resumed: bool) -> None:
        cfg = self.cfg
        if resumed:
            log.info(f"resuming {self.run_dir} after epoch {self.epoch}"
                     + (f", step {self.step_in_epoch}" if self.step_in_epoch else ""))
        n_params = sum(p.numel() for p in self.model.parameters())
        opts = "".join(f" {k}={v}" for k, v in cfg.model_options.items())
        if cfg.init:
            log.info(f"fine-tuning from {cfg.init}"
                     + (f", encoder frozen for the first {cfg.freeze_encoder_epochs} epoch(s)"
                        if cfg.freeze_encoder_epochs else ""))
        log.info(f"model {cfg.model}{opts} ({n_params:,} parameters); "
                 f"{cfg.dataset} at {cfg.root}: {len(self.train_idx)} train / "
                 f"{len(self.val_idx)} val / {len(self.test_idx)} test images "
                 f"({cfg.split}, fold {cfg.fold} of {cfg.folds}); augment "
                 f"{cfg.augment_resolved}; input {cfg.input_size} ({cfg.crop} crop)")
        few = [f"{n} {name}" for name, n in (("train", len(self.train_idx)),
               ("val", len(self.val_idx)), ("test", len(self.test_idx))) if 0 < n < FEW_IMAGES]
        if few:
            log.info(f"warning: only {' / '.join(few)} images (fewer than {FEW_IMAGES}): an "
                     "accuracy on so few images says little; read its 95 % interval")
        log.info(f"device {self.device} x{self.ctx.world_size} process(es), amp {self.amp}, "
                 f"channels_last {self.channels_last}, deterministic {self.deterministic}, "
                 f"{self.workers} data worker(s)/process, batch {cfg.batch_size} "
                 f"({self.batch}/process), {cfg.optimizer} lr {cfg.lr:g}, scheduler "
                 f"{cfg.scheduler}, seed {cfg.seed}; run folder {self.run_dir}")

    def _run(self, log: _RunLog, resumed: bool) -> RunResult:
        cfg, ctx = self.cfg, self.ctx
        if ctx.is_main:
            cfg.replace(resume=None, out=str(self.run_dir)).save(self.run_dir / "config.yaml")
            # resumed: a crash between log and checkpoint can leave an epoch too many; fresh: a
            # run that crashed before its first checkpoint can leave lines of its own
            _truncate_jsonl(self.run_dir / "metrics.jsonl", self.epoch)
        self._header(log, resumed)
        scan = getattr(self.train_ds, "skipped", None)
        if scan:
            log.info("dataset scan skipped " + ", ".join(f"{k}: {v}" for k, v in
                                                         sorted(scan.items())))
        if resumed and self.epoch >= cfg.epochs:
            path = self.run_dir / "results.json"
            done = self._on_main(lambda: json.loads(path.read_text()) if path.is_file() else None)
            if done is not None:
                log.info(f"{self.run_dir} has already completed its {self.epoch} epochs")
                return self._result(done)
        has_val = len(self.val_idx) > 0
        if not has_val:
            log.info("no validation split (val_fraction 0 or too few images): the last "
                     "epoch's weights are kept as best.pt")
        sample = int(self.val_idx[0] if has_val else self.train_idx[0])
        self.stop.install()
        while self.epoch < cfg.epochs:
            lr = self.opt.param_groups[0]["lr"]
            t_epoch = time.perf_counter()
            record = self._train_epoch(log)
            if record is None or record.get("stopped"):
                self._save_last(partial=record)
                ctx.barrier()
                sig = signal.Signals(self.stop.signum).name if self.stop.signum else "stop"
                log.info(f"{sig}: stopped at epoch {self.epoch + 1} step {self.step_in_epoch}; "
                         f"saved {self.run_dir / 'last.pt'}; continue with "
                         f"egagrasp train --resume {self.run_dir}")
                return self._result(None, interrupted=True)
            self.epoch += 1
            self.step_in_epoch = 0
            last_epoch = self.epoch == cfg.epochs
            val = {}
            if has_val and (self.epoch % cfg.val_every == 0 or last_epoch):
                val = self._validate()
            improved = False
            if not has_val:
                improved = True
            elif val:
                best = self.best["val_accuracy"]
                # strictly better accuracy wins; an equal accuracy wins on a lower val loss
                improved = best is None or val["val_accuracy"] > best or (
                    val["val_accuracy"] == best and val["val_loss"] < self.best["val_loss"])
            if improved:
                self.best = {"epoch": self.epoch, "val_accuracy": val.get("val_accuracy"),
                             "val_loss": val.get("val_loss")}
                self.best_sd = _plain_state_dict(self.model)
                self._save_best()
            record.update({"val_loss": val.get("val_loss"),
                           "val_accuracy": val.get("val_accuracy"),
                           "val_correct": val.get("val_correct"),
                           "val_total": val.get("val_total"),
                           "best_epoch": self.best["epoch"],
                           "best_val_accuracy": self.best["val_accuracy"],
                           "lr": lr, "time_s": time.perf_counter() - t_epoch})
            if self.sched is not None:
                self.sched.step()
            self.history.append(record)
            self._log_epoch(log, record, sample)
            self._save_last()
            ctx.barrier()
            if ctx.any(self.stop.requested) and not last_epoch:
                log.info(f"stopped after epoch {self.epoch}; saved {self.run_dir / 'last.pt'}; "
                         f"continue with egagrasp train --resume {self.run_dir}")
                return self._result(None, interrupted=True)
        self.stop.restore()
        test = self._test()
        results = {"test": test, "best_epoch": self.best["epoch"],
                   "best_val_accuracy": self.best["val_accuracy"], "epochs": self.epoch,
                   "skipped": self.skipped_counts(), "skipped_items": self.skips.rows(),
                   "config": cfg.to_dict()}
        if ctx.is_main:
            self._finish(log, results)
        ctx.barrier()
        return self._result(results)

    def _log_epoch(self, log: _RunLog, r: dict[str, Any], sample: int) -> None:
        if not self.ctx.is_main:
            return
        val = ""
        if r["val_accuracy"] is not None:
            val = (f"  val acc {accuracy_text(r['val_correct'], r['val_total'])} loss "
                   f"{r['val_loss']:.4f}  best "
                   f"{100 * (r['best_val_accuracy'] or 0):.1f}% @{r['best_epoch']}")
        log.info(f"epoch {r['epoch']}/{self.cfg.epochs}  loss {r['loss']:.4f} (q "
                 f"{r['loss_quality']:.4f} cos {r['loss_cos']:.4f} sin {r['loss_sin']:.4f} "
                 f"w {r['loss_width']:.4f}){val}  lr {r['lr']:.2e}  {r['images_per_s']:.1f} "
                 f"img/s  data-wait {100 * r['data_wait']:.0f}%  {r['time_s']:.1f} s")
        log.epoch(r)
        if log.tb is not None:
            log.image("sample/depth|q_target|q_pred|width_pred",
                      _sample_image(self.model, self.eval_ds, sample, self.prep, self.device),
                      r["epoch"])
            self.model.train()

    def _finish(self, log: _RunLog, results: dict[str, Any]) -> None:
        from egagrasp.models.checkpoint import atomic_torch_save, read

        test = results["test"]
        best = self.run_dir / "best.pt"
        if test is not None:
            ckpt = read(best)
            ckpt["meta"]["test_accuracy"] = test["accuracy"]
            ckpt["meta"]["test_total"] = test["total"]
            atomic_torch_save(ckpt, best)
            log.info(f"test (fold {self.cfg.fold}, {test['total']} images, weights of epoch "
                     f"{results['best_epoch']}): accuracy "
                     f"{accuracy_text(test['correct'], test['total'])}, {test['ms_network']:.1f} ms "
                     f"network + {test['ms_postprocess']:.1f} ms post-processing per image")
        if results.get("skipped"):
            listed = ", ".join(f"{k}: {v}" for k, v in results["skipped"].items())
            log.info(f"skipped ({listed}); the files: results.json skipped_items")
        tmp = self.run_dir / ".results.json.tmp"
        tmp.write_text(json.dumps(results, indent=1))
        os.replace(tmp, self.run_dir / "results.json")
        log.info(f"done: {best} (selected epoch {results['best_epoch']})")

    def _result(self, results: dict[str, Any] | None, interrupted: bool = False) -> RunResult:
        test = (results or {}).get("test")
        return RunResult(
            run_dir=self.run_dir, best_checkpoint=self.run_dir / "best.pt",
            last_checkpoint=self.run_dir / "last.pt", epochs_completed=self.epoch,
            best_epoch=self.best["epoch"], best_val_accuracy=self.best["val_accuracy"],
            test_accuracy=test["accuracy"] if test else None, test=test,
            history=list(self.history), interrupted=interrupted, rank=self.ctx.rank)


def init_config(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with the model, its options, the input size and the preprocessing of the
    checkpoint ``cfg.init`` (a path or packaged name), so a fine-tuned model runs exactly as
    the one it started from, and the loss weights of the run that trained it
    (:data:`INHERITED_LOSS`, where ``cfg`` leaves them at their defaults)."""
    from egagrasp.models import checkpoint
    from egagrasp.models.hub import resolve

    if cfg.init is None:
        return cfg
    try:
        ck = checkpoint.read(resolve(cfg.init))
    except EgaGraspError as exc:
        raise ConfigError(f"init {cfg.init}: {exc}") from exc
    model = ck["model"]
    prep = dict(ck["preprocessing"])
    input_size, crop = int(prep.pop("input_size")), prep.pop("crop", "center")
    # the training-only keys of ``extra`` (which crops are cut, colour augmentation) may be
    # set for the fine-tune: they change what it trains on, never how the result runs
    given = {k: v for k, v in ((cfg.preprocessing or {}).get("extra") or {}).items()
             if k in TRAINING_EXTRA}
    if given:
        prep["extra"] = {**(prep.get("extra") or {}), **given}
    # the loss it was trained with, for the options left at their defaults: a model trained
    # with weighted positives collapses towards "no grasp anywhere" under the plain mean
    trained = (ck.get("meta") or {}).get("config") or {}
    defaults = TrainConfig()
    loss = {k: float(trained[k]) for k in INHERITED_LOSS
            if k in trained and getattr(cfg, k) == getattr(defaults, k)}
    return cfg.replace(model=model["name"], model_options=dict(model.get("options") or {}),
                       input_size=input_size, crop=crop, preprocessing=prep, **loss)


#: loss options a fine-tune takes from its starting run's config unless they are set
INHERITED_LOSS = ("loss_quality", "loss_angle", "loss_width", "loss_positive_weight")

#: keys of ``preprocessing.extra`` that only the training augmentation reads
#: (:meth:`egagrasp.data.common.ImageGraspDataset._view_topdown`): a fine-tune may set them
TRAINING_EXTRA = ("crop_anywhere", "colour_dropout", "colour_jitter")


def encoder_parameters(model: nn.Module) -> list[nn.Parameter]:
    """The encoder's parameters: every layer registered before the network's first
    upsampling layer (``nn.Upsample``, a transposed convolution, or a module named
    ``up*``/``decoder*``) — the part ``freeze_encoder_epochs`` keeps fixed."""
    params: list[nn.Parameter] = []
    for name, m in model.named_modules():
        if not name:
            continue
        leaf = name.rsplit(".", 1)[-1]
        if isinstance(m, (nn.Upsample, nn.ConvTranspose2d)) or leaf.startswith(
                ("up", "decoder")):
            return params
        if not list(m.children()):
            params += list(m.parameters(recurse=False))
    return []  # no upsampling found: no encoder to freeze (never the whole network)


def train(config: TrainConfig, *, dataset: Dataset | None = None,
          eval_dataset: Dataset | None = None,
          on_step: Callable[[int, int], None] | None = None) -> RunResult:
    """Train ``config.model`` as ``config`` says; returns where the results are.

    ``dataset`` replaces the one ``config`` names (``open_dataset(config.dataset, config.root)``)
    with any :class:`~egagrasp.data.base.GraspDataset` whose items match ``input_size``;
    ``eval_dataset`` (default: ``dataset``) is its un-augmented twin for validation and test.
    The split into train/val/test follows ``config`` either way.

    Under torchrun (``WORLD_SIZE`` > 1) this process joins the process group and trains its
    shard (see :mod:`egagrasp.engine.distributed`).  ``on_step(epoch, step)`` is called after
    every optimizer step (0-based epoch, 1-based step within it), e.g. for tests.

    Raises :class:`~egagrasp.engine.config.ConfigError` for invalid options and
    ``DatasetError`` for a missing dataset, before any training starts.
    """
    if config.init is not None and config.resume is None:
        config = init_config(config)
    device_type = resolve_device(config.device)
    ctx = init_from_env(device_type)
    datasets = None if dataset is None else (dataset, eval_dataset or dataset)
    result = _Trainer(config, ctx, on_step, datasets).run()
    destroy(ctx)
    return result


def resume_config(run_dir: str | os.PathLike, **overrides: Any) -> TrainConfig:
    """The config of the run in ``run_dir``, set to resume it (``overrides``, e.g. ``epochs``,
    may change only :data:`~egagrasp.engine.config.RESUME_MAY_CHANGE` options)."""
    path = Path(run_dir) / "config.yaml"
    return TrainConfig.from_file(path, **{**overrides, "resume": os.fspath(run_dir)})
