"""The cells of a sweep: a batch to collect, or a training run, each knowing where its result goes
and whether it is done (docs/design.md §8)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from bail.algos.registry import TrainConfig
from bail.collect import CollectConfig, checkpoint_path
from bail.rundir import RunDir


@dataclass(frozen=True)
class CollectCell:
    """Generate one batch with ``bail collect``; done when ``path`` exists."""

    batch: str
    config: CollectConfig
    path: Path

    @property
    def label(self) -> str:
        """The cell's name in the sweep log."""
        return f"collect {self.batch}"

    @property
    def done(self) -> bool:
        """Whether the batch file is written."""
        return self.path.exists()

    @property
    def checkpoint(self) -> Path:
        """The checkpoint an interrupted collection resumes from (``<batch file>.ckpt``)."""
        return checkpoint_path(self.path)


@dataclass(frozen=True)
class TrainCell:
    """One ``bail train`` run; done when ``out/policy.safetensors`` exists."""

    batch: str
    variant: str
    seed: int
    config: TrainConfig
    out: Path
    needs: str | None  # the CollectCell.batch it trains on, or None for an existing file

    @property
    def label(self) -> str:
        """The cell's name in the sweep log."""
        return f"train {self.batch}/{self.variant}/s{self.seed}"

    @property
    def done(self) -> bool:
        """Whether the run finished (its policy is written) with the cell's updates: a finished
        run of fewer (copied in from a shorter sweep) is extended, as ``bail train --resume
        --updates`` does, where its algorithm allows (``run_sweep`` refuses the others)."""
        return RunDir(self.out).finished and not self.shorter

    @property
    def started(self) -> bool:
        """Whether the run began (its ``config.json`` is written), so that it resumes."""
        return RunDir(self.out).started

    @property
    def shorter(self) -> bool:
        """Whether the run began with fewer updates than the cell's (an unreadable config.json
        counts as not shorter: resuming then names the problem)."""
        stored = RunDir(self.out).recorded("updates")
        return isinstance(stored, int) and stored < self.config.updates
