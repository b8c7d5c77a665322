"""``bail.fit``: train from Python in one call, on a Batch in memory, a file or a Minari id."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path
from typing import Any

from bail.algos.registry import configure
from bail.data import Batch
from bail.errors import ConfigError
from bail.train import RunResult, train


def fit(data: Batch | str | Path | None = None, algo: str = "bail", out: str | Path | None = None,
        env: str | None = None, seed: int = 0, progress: bool = True, resume: bool = False,
        tensorboard: str | Path | None = None, wandb: str | None = None, **settings: Any) -> RunResult:
    """Train ``algo`` on ``data`` and return the :class:`bail.train.RunResult`, whose ``policy``
    maps a batch of observations (k, obs_dim) to actions and whose ``metrics`` are the
    evaluations (empty returns when no env is known).

    ``data`` is a :class:`bail.data.Batch` in memory, a dataset path, ``"minari:<id>"``, or None
    for the batch shipped with bail. ``env`` is the Gymnasium id to evaluate in (default: the
    one stored with the data; without one the run trains and skips evaluation). ``settings`` are
    the keys of a run's ``config.json`` — ``updates=20_000``, ``eval_every=2_000``,
    ``bc={"batch_size": 256}``, ``selection={"fraction": 0.1, "envelope": {"K": 1000}}`` — checked
    as ``bail train --config`` checks them. The run directory ``out`` (default: a new temporary
    directory, named on stderr and in ``result.out``; remove it when done) holds what ``bail
    train`` writes; ``resume`` continues it; ``tensorboard`` also logs the evaluations to that
    TensorBoard directory, ``wandb`` to that Weights & Biases project (offline by default);
    ``progress`` shows the fit's and the training's progress bars. ``result.metrics`` holds
    numbers (None where the run did not evaluate).
    """
    if isinstance(data, Batch):
        batch, dataset = data, None
    elif data is None or isinstance(data, (str, Path)):
        batch, dataset = None, None if data is None else str(data)
    else:
        raise ConfigError(f"data must be a Batch, a dataset path or 'minari:<id>', not {type(data).__name__}")
    config = configure(({**settings, "algo": algo, "dataset": dataset, "env_id": env, "seed": seed}, "bail.fit"))
    if out is None:
        if resume:
            raise ConfigError("resume=True needs out, the run directory to continue")
        out = tempfile.mkdtemp(prefix=f"bail-{algo}-")
        print(f"bail.fit: run directory {out}, a new temporary directory that stays until removed (pass out= to "
              "choose it)", file=sys.stderr)
    return train(config, out, progress=progress, resume=resume, batch=batch, tensorboard=tensorboard, wandb=wandb)
