"""Behaviour agents that generate batches (docs/design.md §4.8): DDPG, SAC and TD3.

Every agent owns its replay buffer and offers the same small interface, which is all that
:func:`bail.collect.collect` uses; the shared plumbing is :class:`bail.agents.ddpg.OffPolicyAgent`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from bail.agents.base import ReplayBuffer
from bail.agents.ddpg import DDPG, DDPGConfig
from bail.agents.sac import SAC, SACConfig
from bail.agents.td3 import TD3, TD3Config
from bail.errors import ConfigError
from bail.nets import Policy


class Agent(Protocol):
    """What the collector needs from a behaviour agent."""

    name: str
    start_steps: int  # the agent's default number of uniformly random steps before it acts

    def add_episode(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
                    terminated: np.ndarray) -> None:
        """Store transitions in order; ``terminated`` marks true terminations (no bootstrap)."""

    def update(self, n: int) -> dict[str, float]:
        """Run ``n`` gradient updates; returns mean losses."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action in NumPy."""

    def explore(self, obs: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
        """Behaviour action in NumPy, random draws from ``rng`` only: DDPG and TD3 add N(0, noise²)
        to ``act(obs)`` and clip to the bounds; SAC samples its policy and ignores ``noise``."""

    def policy(self) -> Policy:
        """The deterministic policy as exported NumPy weights."""

    def state_arrays(self) -> list[np.ndarray]:
        """Every array of the training state, for checkpoints (not the replay buffer)."""

    def load_state_arrays(self, arrays: list[np.ndarray]) -> None:
        """Restore a state saved by ``state_arrays``."""


AGENTS: dict[str, type] = {"ddpg": DDPG, "sac": SAC, "td3": TD3}


def make_agent(name: str, obs_dim: int, act_low: np.ndarray, act_high: np.ndarray, capacity: int,
               seed: int = 0, chunk: int = 1000, config=None) -> Agent:
    """A new agent with a replay buffer of ``capacity`` transitions and the hyper-parameters
    ``config`` (its config class; None: the defaults); an unknown name raises ConfigError."""
    try:
        cls = AGENTS[name]
    except KeyError:
        raise ConfigError(f"unknown behaviour agent {name!r}; choose from {sorted(AGENTS)}") from None
    if config is None:
        return cls(obs_dim, act_low, act_high, capacity, seed=seed, chunk=chunk)
    return cls(obs_dim, act_low, act_high, capacity, seed=seed, config=config, chunk=chunk)


__all__ = ["AGENTS", "DDPG", "SAC", "TD3", "Agent", "DDPGConfig", "ReplayBuffer", "SACConfig", "TD3Config",
           "make_agent"]
