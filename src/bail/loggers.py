"""Where a run's evaluations go besides ``metrics.csv`` (which stays the record): TensorBoard and
Weights & Biases. Each logger takes the evaluation rows as ``metrics.csv`` writes them."""

from __future__ import annotations

import hashlib
import importlib.util
import os
from pathlib import Path
from typing import Any

from bail.errors import ConfigError

EXTRAS = {"tensorboardX": ("--tensorboard", "tensorboard"), "wandb": ("--wandb", "wandb")}


def check_available(module: str) -> None:
    """ConfigError, before any work, when the logger's package ``module`` (a key of EXTRAS) is not installed."""
    if importlib.util.find_spec(module) is None:
        option, extra = EXTRAS[module]
        raise ConfigError(f"{option} needs {module}: pip install 'bail[{extra}]'")


def _scalars(row: dict[str, str]) -> dict[str, float]:
    """The row's non-empty values (``metrics.csv`` strings) except the update count, as numbers."""
    return {name: float(value) for name, value in row.items() if name != "update" and value != ""}


class TensorBoardLogger:
    """Each evaluation row as TensorBoard scalars in ``logdir``, at its update count: the return
    and normalised score (mean and std), every loss and the number of pairs trained on. Written
    with tensorboardX (``pip install 'bail[tensorboard]'``); ``tensorboard --logdir DIR`` shows it."""

    def __init__(self, logdir: str | Path):
        check_available("tensorboardX")
        from tensorboardX import SummaryWriter

        self.writer = SummaryWriter(str(logdir))

    def log(self, row: dict[str, str], update: int) -> None:
        """Write the row's scalars at step ``update``."""
        for name, value in _scalars(row).items():
            self.writer.add_scalar(name, value, update)
        self.writer.flush()

    def close(self) -> None:
        """Flush and close the event file."""
        self.writer.close()


class WandbLogger:
    """Each evaluation row logged to the Weights & Biases project ``project``, at its update count,
    as one W&B run per run directory: named after it, with the run's configuration, and with an id
    derived from its path, so that a resumed run continues its W&B run. Offline unless
    ``WANDB_MODE`` says otherwise: the run is written under ``WANDB_DIR`` (default: ./wandb) and
    ``wandb sync`` uploads it; nothing goes over the network by default (``pip install
    'bail[wandb]'``)."""

    def __init__(self, project: str, run_dir: Path, config: dict[str, Any]):
        check_available("wandb")
        import wandb

        run_id = hashlib.sha256(str(run_dir.resolve()).encode()).hexdigest()[:16]
        mode: Any = os.environ.get("WANDB_MODE", "offline")  # wandb checks it
        self.run = wandb.init(project=project, name=run_dir.name, id=run_id, resume="allow", config=config, mode=mode)

    def log(self, row: dict[str, str], update: int) -> None:
        """Log the row's scalars at step ``update``."""
        self.run.log(_scalars(row), step=update)

    def close(self) -> None:
        """Finish the W&B run (offline: its files are complete)."""
        self.run.finish()
