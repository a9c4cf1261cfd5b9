"""A tiny training run through the engine, as a script the engine tests start and kill.

Usage::

    python tests/engine_script.py OUT_DIR [TrainConfig key=value ...]
    torchrun --standalone --nproc_per_node=2 tests/engine_script.py OUT_DIR ...

Writes ``OUT_DIR/final-rank<r>.pt`` (the final state dict of each rank). Environment:
``KILL_AT_STEP=k`` ends the process with ``os._exit(17)`` once ``k`` steps are done (a
crash mid-run); ``KILL_IN_SAVE_AT=k`` makes the checkpoint write of step ``k`` stop
after half the bytes with ``os._exit(18)`` (a crash mid-write). The test module imports
the builders below, so in-process and subprocess runs train the same thing.
"""
from __future__ import annotations

import io
import os
import sys
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.utils.data import TensorDataset

from thesislib.cli import parse_overrides
from thesislib.engine import Trainer, TrainConfig, unwrap
from thesislib.utils import set_deterministic

_calls = 0  # loss_fn calls in this process = steps done, for a fresh (killed) run


class TinyMLP(nn.Module):
    """Linear-BN-ReLU-Dropout-Linear: BN buffers and dropout masks test the resume."""

    def __init__(self, hidden: int = 16) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(8, hidden), nn.BatchNorm1d(hidden), nn.ReLU(),
                                 nn.Dropout(0.3), nn.Linear(hidden, 3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def make_dataset(n: int = 40) -> TensorDataset:
    g = torch.Generator().manual_seed(0)
    return TensorDataset(torch.randn(n, 8, generator=g), torch.randint(0, 3, (n,), generator=g))


def loss_fn(model: nn.Module, batch) -> tuple[torch.Tensor, dict[str, float]]:
    global _calls
    if _calls == int(os.environ.get("KILL_AT_STEP", "-1")):
        os._exit(17)
    _calls += 1
    x, y = batch
    logits = model(x)
    return F.cross_entropy(logits, y), {"acc": (logits.argmax(1) == y).float().mean().item()}


def eval_fn(model: nn.Module) -> dict[str, float]:
    x, y = make_dataset().tensors
    return {"accuracy": (model(x).argmax(1) == y).float().mean().item()}


def make_trainer(config: TrainConfig, hidden: int = 16, model_name: str = "tiny-mlp") -> Trainer:
    torch.manual_seed(1234)  # the same initial weights whatever the run's seed
    return Trainer(TinyMLP(hidden), config, make_dataset(), loss_fn, eval_fn=eval_fn,
                   model_name=model_name, model_config={"hidden": hidden})


def _die_while_saving(step: int) -> None:
    """Make ``torch.save`` of the step-``step`` checkpoint write half a file, then exit."""
    real_save = torch.save

    def save(obj, f, *args, **kwargs):
        if isinstance(obj, dict) and obj.get("step") == step:
            buffer = io.BytesIO()
            real_save(obj, buffer, *args, **kwargs)
            f.write(buffer.getvalue()[: len(buffer.getvalue()) // 2])
            f.flush()
            os._exit(18)
        return real_save(obj, f, *args, **kwargs)

    torch.save = save


def main(argv: list[str]) -> None:
    out = Path(argv[1])
    config = parse_overrides(TrainConfig, overrides=argv[2:])
    set_deterministic(threads=1)
    if "KILL_IN_SAVE_AT" in os.environ:
        _die_while_saving(int(os.environ["KILL_IN_SAVE_AT"]))
    trainer = make_trainer(config)
    trainer.fit()
    out.mkdir(parents=True, exist_ok=True)
    torch.save(unwrap(trainer.model).state_dict(), out / f"final-rank{trainer.rank}.pt")


if __name__ == "__main__":
    main(sys.argv)
