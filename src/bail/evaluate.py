"""Policy roll-outs in Gymnasium MuJoCo with batched inference, and normalised scores (docs/design.md §4.9).

All episodes run side by side: at every time step the policy is called ONCE on the stacked
observations of the episodes still running, then each of those environments is stepped. That keeps
the NumPy forward pass batched (one 400×300 pass for 10 rows costs about as much as for one) and
needs no vector-env machinery: a plain list of environments, each reset with its own seed.

NumPy's small-matrix products are fastest single-threaded (``OPENBLAS_NUM_THREADS=1``, docs/design.md §3).
That variable only works if set before NumPy is imported, which the ``bail`` CLI does; inside a
library call the roll-out limits the BLAS pool with ``threadpoolctl`` when it is installed (it is
not a dependency) and otherwise leaves the process's setting alone.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bail.envs import make_env, normalized_score

try:  # optional: limits OpenBLAS threads for the duration of a roll-out
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover - depends on the environment
    threadpool_limits = None


def single_thread_blas() -> contextlib.AbstractContextManager:
    """A context limiting BLAS to one thread via threadpoolctl, or a no-op without it."""
    if threadpool_limits is None:
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


@dataclass(frozen=True, eq=False)
class EvalResult:
    """Undiscounted returns of ``episodes`` deterministic roll-outs and their summary statistics.

    ``std`` is the population standard deviation (ddof = 0) over episodes. The normalised fields
    are D4RL scores ``100·(R − random)/(expert − random)`` — approximate on v5 tasks, whose
    dynamics differ slightly from the v2 tasks the references were measured on — or None for an
    environment without D4RL reference returns.
    """

    returns: np.ndarray  # (episodes,) float64, episode i was reset with seed + i
    lengths: np.ndarray  # (episodes,) int64, steps until terminated or truncated
    env_id: str

    @property
    def mean(self) -> float:
        """Mean return over the episodes."""
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        """Standard deviation (ddof 0) of the returns."""
        return float(np.std(self.returns))

    @property
    def normalized_mean(self) -> float | None:
        """The mean as a D4RL-normalised score, or None for an env without reference returns."""
        return normalized_score(self.env_id, self.mean)

    @property
    def normalized_std(self) -> float | None:
        # The score is affine in R, so its std is the return std times the same scale factor.
        """The std on the normalised scale, or None for an env without reference returns."""
        lo, hi = normalized_score(self.env_id, 0.0), normalized_score(self.env_id, 1.0)
        return None if lo is None or hi is None else abs(hi - lo) * self.std


def evaluate(policy: Callable[[np.ndarray], np.ndarray], env_id: str, episodes: int = 10,
             seed: int = 0) -> EvalResult:
    """Roll out a deterministic policy for ``episodes`` episodes; docs/design.md §4.9.

    ``policy`` maps a batch of observations ``(k, obs_dim)`` to actions ``(k, act_dim)``, e.g. a
    :class:`bail.nets.Policy`. Episode ``i`` runs in its own environment reset with seed
    ``seed + i`` and ends when the environment reports terminated or truncated (the v5 tasks have
    a 1000-step time limit). Actions are passed to the environments unchanged (MuJoCo clamps them
    to the actuators' control range).

    Returns an :class:`EvalResult` with one undiscounted return and one length per episode, in
    seed order — exactly what a one-env-at-a-time loop over the same seeds gives for a policy whose
    output row depends only on its input row.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    envs = [make_env(env_id) for _ in range(episodes)]
    try:
        obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(envs)])
        returns = np.zeros(episodes, dtype=np.float64)
        lengths = np.zeros(episodes, dtype=np.int64)
        running = np.ones(episodes, dtype=bool)
        with single_thread_blas():
            while running.any():
                idx = np.flatnonzero(running)
                actions = np.asarray(policy(obs[idx])).reshape(len(idx), -1)  # one batched call
                for row, i in enumerate(idx):
                    next_obs, reward, terminated, truncated, _ = envs[i].step(actions[row])
                    returns[i] += float(reward)
                    lengths[i] += 1
                    obs[i] = next_obs
                    if terminated or truncated:
                        running[i] = False
    finally:
        for env in envs:
            env.close()
    return EvalResult(returns=returns, lengths=lengths, env_id=env_id)
