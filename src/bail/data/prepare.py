"""A run's batch, ready to train on: the shipped one or a file, validated against its environment."""

from __future__ import annotations

import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from bail.data.batch import Batch
from bail.data.io import load_batch
from bail.data.validate import validate_batch
from bail.envs import env_spaces
from bail.errors import ConfigError

SHIPPED_BATCH = "hopper_ddpg_sigma0.5.h5"
IN_MEMORY = "<in-memory Batch>"  # the dataset a run records when it trained on a Batch it was given


def shipped_batch_path() -> Path:
    """Path of the Hopper-v5 batch that ships inside the package (DDPG, σ = 0.5)."""
    return Path(str(resources.files("bail") / "datasets" / SHIPPED_BATCH))


def prepare_batch(dataset: str | None, env_id: str | None, clip_actions: bool = False,
                  batch: Batch | None = None) -> tuple[Batch, str | None, np.ndarray, np.ndarray]:
    """Load (or, given ``batch``, take) a batch and validate it against its environment.

    Returns (batch, env id or None, action low, action high). Without an env the action bounds
    are the data's own per-dimension range.
    """
    if batch is None:
        source = dataset or str(shipped_batch_path())
        batch = load_batch(source)  # validated as it loads
    else:
        if not isinstance(batch, Batch):
            raise ConfigError(f"expected a bail.data.Batch, got {type(batch).__name__}")
        source = IN_MEMORY
    other_env = env_id is not None and batch.env_id is not None and env_id != batch.env_id
    env_id = env_id or batch.env_id
    if env_id is None:
        if source == IN_MEMORY:
            batch = validate_batch(batch, source=source)
        return batch, None, batch.actions.min(0), batch.actions.max(0)
    obs_dim, low, high = env_spaces(env_id)
    batch = validate_batch(batch, source=source, obs_dim=obs_dim, act_low=low, act_high=high,
                           clip_actions=clip_actions)
    if other_env:  # warned once the environment exists and fits the batch, so bad input stays one line
        warnings.warn(f"the batch was collected in {batch.env_id}, but the run evaluates in {env_id}: its "
                      "returns will not be comparable with the batch's", stacklevel=2)
    return batch, env_id, low, high
