"""What the training tests share: a tiny config on the real Cornell samples and comparisons
of two runs' checkpoints and losses (``from train_helpers import …``: the test files' folder
is on the import path)."""

from __future__ import annotations

from pathlib import Path

import torch

from egagrasp.engine.config import TrainConfig


def tiny_train_config(root: Path, out: Path, cache_dir: Path, **kw) -> TrainConfig:
    """10 Cornell images at ``root``, 5 folds (8 train+val / 2 test), 64 px, batch 4, 2 epochs,
    a 4-channel EGA-Net, main-process data loading, no progress bar or TensorBoard; ``kw``
    overrides any option."""
    opts = dict(dataset="cornell", root=str(root), model="eganet",
                model_options={"base_channels": 4}, input_size=64, folds=5, batch_size=4,
                epochs=2, lr=1e-3, num_workers=0, out=str(out), cache_dir=str(cache_dir),
                progress=False, tensorboard=False)
    opts.update(kw)
    return TrainConfig(**opts)


def _state(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def assert_same_weights(a: Path, b: Path, context: object = "") -> None:
    """The checkpoints ``a`` and ``b`` hold the same tensors, bit for bit; ``context`` goes
    into the failure message."""
    sa, sb = _state(a), _state(b)
    assert sa.keys() == sb.keys(), context
    differ = [k for k in sa if not torch.equal(sa[k], sb[k])]
    assert not differ, f"{len(differ)} tensors differ, e.g. {differ[:3]} {context}"


def losses_of(history: list[dict]) -> list[dict]:
    """The loss and validation figures of a run's history (what must match on resume)."""
    return [{k: v for k, v in r.items() if k.startswith(("loss", "val_"))} for r in history]
