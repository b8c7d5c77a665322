"""``bail evaluate``: roll out a saved policy again, by default as its run's last evaluation did."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bail.envs import env_spaces
from bail.errors import CheckpointError, ConfigError
from bail.evaluate import EvalResult, evaluate
from bail.nets import load_tensors
from bail.rundir import RunDir, load_policy
from bail.train import snapshot_policy


def replay(policy: str | Path, env_id: str | None = None, episodes: int | None = None, seed: int | None = None,
           snapshot: bool = False) -> tuple[EvalResult, str, int, int, str]:
    """Evaluate the policy of a run directory or a policy file (with ``snapshot``, the state an
    unfinished run saved at its last evaluation) in ``env_id``, over ``episodes`` episodes from
    ``seed``; None for any of these: the run's own (:meth:`bail.rundir.RunDir.evaluation_defaults`,
    the policy's stored env first), so that the run's last evaluation is replayed. Returns the
    result, the env id, episodes and first seed used, and what was evaluated, in words ("" for
    the final policy). ConfigError where no environment is known; CheckpointError for a policy
    that does not fit its environment."""
    path = Path(policy)
    what = ""
    if snapshot:
        if not path.is_dir():
            raise ConfigError(f"{path}: --snapshot evaluates a run directory's saved state; give the run directory")
        loaded: Any
        loaded, update = snapshot_policy(path)
        file, what = RunDir(path).state_file, f" (the state saved after {update} updates)"
    else:
        loaded = load_policy(path)
        file = RunDir(path).policy_file() if path.is_dir() else path
    run_env, run_episodes, run_seed = RunDir(file.parent).evaluation_defaults()
    env_id = env_id or load_tensors(file)[1].get("env_id") or run_env
    episodes, seed = episodes or run_episodes, run_seed if seed is None else seed
    if not env_id:
        raise ConfigError(f"{file}: no environment stored with the policy; pass --env")
    obs_dim, _, _ = env_spaces(env_id)
    if loaded.obs_dim != obs_dim:
        raise CheckpointError(f"{file}: policy takes {loaded.obs_dim}-dim observations but {env_id} has {obs_dim}")
    return evaluate(loaded, env_id, episodes=episodes, seed=seed), env_id, episodes, seed, what
