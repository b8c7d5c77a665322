"""Where a run's evaluations go besides ``metrics.csv`` (which stays the record): TensorBoard."""

from __future__ import annotations

from pathlib import Path

from bail.errors import ConfigError


class TensorBoardLogger:
    """Each evaluation row as TensorBoard scalars in ``logdir``, at its update count: the return
    and normalised score (mean and std), every loss and the number of pairs trained on. Written
    with tensorboardX (``pip install 'bail[tensorboard]'``); ``tensorboard --logdir DIR`` shows it."""

    def __init__(self, logdir: str | Path):
        try:
            from tensorboardX import SummaryWriter
        except ImportError:
            raise ConfigError("--tensorboard needs tensorboardX: pip install 'bail[tensorboard]'") from None
        self.writer = SummaryWriter(str(logdir))

    def log(self, row: dict[str, str], update: int) -> None:
        """Write the row's non-empty values (``metrics.csv`` strings) except the update count."""
        for name, value in row.items():
            if name != "update" and value != "":
                self.writer.add_scalar(name, float(value), update)
        self.writer.flush()

    def close(self) -> None:
        """Flush and close the event file."""
        self.writer.close()
