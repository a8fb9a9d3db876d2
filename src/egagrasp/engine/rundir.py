"""The run folder: its lock, its checkpoints (saved keeping the previous one, read with a
fallback to it) and what ``--resume`` reads back.  A run folder holds::

    config.yaml     the resolved options (file + command line)
    log.txt         human-readable log, one line per epoch (:mod:`egagrasp.engine.runlog`)
    metrics.jsonl   one JSON object per epoch (losses per head, val accuracy, lr, time, img/s)
    last.pt         an egagrasp checkpoint + "training_state" (optimizer, scheduler, epoch,
                    step, RNG states, best score, sampler position): what --resume reads
    best.pt         the selected model, a plain egagrasp checkpoint (models.load reads it)
    results.json    the final test result (written once the last epoch is done)
    tb/             TensorBoard events (when tensorboard is installed)

``last.pt`` is an egagrasp model checkpoint (the format: :mod:`egagrasp.models.checkpoint`)
plus ``"training_state"``, a dict of format :data:`STATE_FORMAT` (optimizer, scheduler, scaler,
epoch, step, RNG states, best score, sampler position, skipped items: what the trainer needs to
continue bit-identically); ``best.pt`` is a plain model checkpoint.  Each save first renames
the previous complete file to :data:`PREVIOUS` (``last.prev.pt``, ``best.prev.pt``), so a
crash mid-write, or a file damaged later, falls back to the save before it.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import torch

from egagrasp.fileio import atomic_write

from .config import RESUME_MAY_CHANGE, ConfigError, TrainConfig

STATE_FORMAT = "egagrasp-train-state"
STATE_VERSION = 1

#: each save renames the previous complete file to this name first (see fileio.atomic_write)
PREVIOUS = {"last.pt": "last.prev.pt", "best.pt": "best.prev.pt"}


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


class RunFolder:
    """One run folder, held locked (rank 0) from :meth:`prepare` to :meth:`unlock`."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._lock_file = None

    def lock(self) -> None:
        """Hold an exclusive lock on ``RUN/.lock`` for the whole run, so a second ``train``
        (a resume started while the first still runs) is refused instead of both writing
        the same checkpoints."""
        import fcntl

        self.path.mkdir(parents=True, exist_ok=True)
        f = open(self.path / ".lock", "a+")  # noqa: SIM115 - held until the process ends
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            who = f.read().strip() or "another process"
            f.close()
            raise ConfigError(f"{self.path} is being trained right now ({who}); wait for it "
                              "to finish or stop it (Ctrl-C saves a checkpoint) before "
                              "--resume") from None
        f.seek(0)
        f.truncate()
        f.write(f"egagrasp train, pid {os.getpid()}\n")
        f.flush()
        self._lock_file = f

    def unlock(self) -> None:
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None

    def prepare(self, cfg: TrainConfig) -> dict[str, Any] | None:
        """Check/create the folder for ``cfg`` and lock it; the training state to resume
        from (with ``state_dict`` and ``best_state_dict`` added), or None for a new run."""
        run = self.path
        if cfg.resume or not (run / "last.pt").exists():
            self.lock()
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

    def save(self, ckpt: dict[str, Any], name: str) -> None:
        """Write ``last.pt`` or ``best.pt`` atomically, keeping the previous one."""
        path = self.path / name
        atomic_write(path, lambda f: torch.save(ckpt, f), fsync=True,
                     keep_previous=path.with_name(PREVIOUS[name]))

    def write_results(self, results: dict[str, Any]) -> None:
        """The end of a run: the test accuracy into ``best.pt``'s meta, then
        ``results.json`` (its presence marks the run finished)."""
        from egagrasp.models.checkpoint import atomic_torch_save, read

        test = results["test"]
        best = self.path / "best.pt"
        if test is not None:
            ckpt = read(best)
            ckpt["meta"]["test_accuracy"] = test["accuracy"]
            ckpt["meta"]["test_total"] = test["total"]
            atomic_torch_save(ckpt, best)
        tmp = self.path / ".results.json.tmp"
        tmp.write_text(json.dumps(results, indent=1))
        os.replace(tmp, self.path / "results.json")
