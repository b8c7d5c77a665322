"""Behaviour training and batch recording: `bail collect` (BAIL paper §5, docs/design.md §4.8).

A behaviour agent (DDPG, SAC or TD3) trains online: ``start_steps`` uniformly random actions
(default: the agent's own, 1 000 / 10 000 / 25 000), then its behaviour action ``agent.explore``
— for DDPG and TD3 the deterministic action plus Gaussian noise N(0, σ²) clipped to the bounds,
for SAC a sample of its policy (σ unused). After every episode — random ones included, as in
Fujimoto et al.'s DDPG code the paper's batches come from — it runs as many updates as the
episode had steps. SAC and TD3 follow this schedule of the DDPG batches too, not their reference
codes' one update per environment step from ``start_steps`` on (none during the random phase).
Every transition it ever stored — the whole replay buffer, in order — is the batch ("final
buffer" batches). The deterministic policy is
evaluated every ``eval_every`` steps; the mean ± std of the evaluations over the last 10 % of
training is the "final policy" figure stored with the batch.

Everything is a function of ``seed``: a NumPy Generator draws the random and behaviour actions, the
agent's JAX PRNGKey is built from it, the training env is reset with ``seed`` once (later resets
continue its RNG) and the evaluation envs with ``seed + 100 + i`` at every evaluation.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

import bail
from bail.agents import DDPGConfig, make_agent
from bail.config import check_ranges
from bail.data.batch import Batch
from bail.data.io import save_batch
from bail.envs import env_spaces, make_env
from bail.errors import CheckpointError, ConfigError
from bail.evaluate import evaluate, single_thread_blas
from bail.files import check_writable
from bail.host import host
from bail.nets import load_tensors, save_tensors

OUTPUT_INITS = ("small", "torch")  # CollectConfig.ddpg_output_init
EVAL_SEED_OFFSET = 100  # evaluation envs use seed + 100 + i, as in Fujimoto et al.'s TD3/DDPG code


@dataclass(frozen=True)
class CollectConfig:
    """A behaviour agent's training and recording (``bail collect``, paper §5, docs/design.md §4.8).

    Attributes:
        env_id: Gymnasium env id; docs/design.md §3: Gymnasium MuJoCo v5 tasks
        agent: behaviour agent, ddpg | sac | td3; paper §5: DDPG batches for Hopper / Walker2d / HalfCheetah
        noise: exploration noise σ; paper §5: exploration σ ∈ {0.5, 0.1}
        steps: environment steps; paper §5: 1 M environment steps
        seed: seed of every random choice of the collection
        start_steps: uniformly random steps first; None: the agent's default (DDPG 1 000, docs/design.md §4.8;
            SAC 10 000; TD3 25 000)
        eval_every: steps between evaluations of the deterministic policy; docs/design.md §4.8:
            evaluate every 5 000 steps
        eval_episodes: episodes per evaluation; docs/design.md §4.8: 10 deterministic episodes
        final_fraction: docs/design.md §4.8: final-policy stats over the last 10 % of training
        ddpg_output_init: DDPG's output layers: small, uniform(±3e-3) (Lillicrap et al. 2016 §7) |
            torch, PyTorch's default uniform(±1/√fan-in), as the code that made the paper's batches
            (lanyavik/BAIL 22ca5e6 DDPG_col.py; docs/design.md §4.8)
    """

    env_id: str = "Hopper-v5"
    agent: str = "ddpg"
    noise: float = 0.5
    steps: int = 1_000_000
    seed: int = 0
    start_steps: int | None = None
    eval_every: int = 5000
    eval_episodes: int = 10
    final_fraction: float = 0.1
    ddpg_output_init: str = field(default="small", metadata={"choices": OUTPUT_INITS})

    def __post_init__(self) -> None:
        check_ranges(self, positive=("steps", "eval_every", "eval_episodes"), nonnegative=("noise", "start_steps"),
                     unit=("final_fraction",))
        if self.ddpg_output_init not in OUTPUT_INITS:
            raise ConfigError(f"ddpg_output_init must be one of {', '.join(OUTPUT_INITS)}, "
                              f"got {self.ddpg_output_init!r}")
        if self.agent != "ddpg" and self.ddpg_output_init != "small":
            raise ConfigError(f"ddpg_output_init is a setting of the ddpg agent, not of {self.agent}")


def final_policy_stats(eval_steps: list[int], eval_returns: list[float], steps: int,
                       fraction: float = 0.1) -> tuple[float, float]:
    """Mean and std (ddof 0) of the evaluation means at steps ≥ (1 − fraction)·steps (docs/design.md §4.8).

    Returns the last evaluation alone if none falls in that window.
    """
    start = (1.0 - fraction) * steps
    window = [r for s, r in zip(eval_steps, eval_returns) if s >= start] or eval_returns[-1:]
    return float(np.mean(window)), float(np.std(window))


def collect(config: CollectConfig = CollectConfig(), progress: bool = True,
            checkpoint: str | Path | None = None, checkpoint_every: int = 20_000,
            resume: bool = False) -> Batch:
    """Train a behaviour agent for ``config.steps`` environment steps and return its whole replay
    buffer, in collection order, as a Batch (docs/design.md §4.8).

    ``terminals`` are the env's ``terminated`` flags and ``timeouts`` its ``truncated`` flags; if the
    run stops mid-episode its last transition is marked as a timeout, so every episode in the
    batch ends with a flag. ``attrs`` records the configuration, the evaluation curve
    (``eval_steps``, ``eval_returns``: mean undiscounted return of ``eval_episodes`` episodes) and
    ``final_policy_mean`` / ``final_policy_std``; its ``start_steps`` is the number actually used
    (the agent's default when the config leaves it None); ``host`` the machine that finished it
    (bail.host), since a collection is the same batch again only on the same CPU and cores.

    With ``checkpoint``, the whole collection state (buffer so far, agent, random generators,
    evaluations) is written atomically to that file at the first episode end after every
    ``checkpoint_every`` steps; ``resume`` continues from it and returns exactly the batch of an
    uninterrupted run.
    """
    obs_dim, low, high = env_spaces(config.env_id)
    env = make_env(config.env_id)
    chunk = int(env.spec.max_episode_steps or 1000) if env.spec is not None else 1000
    agent = make_agent(config.agent, obs_dim, low, high, capacity=config.steps, seed=config.seed, chunk=chunk,
                       config=DDPGConfig(out_init=None) if config.ddpg_output_init == "torch" else None)
    c = config
    if c.start_steps is None:  # the agent's default; the batch and the checkpoint record the number
        c = replace(c, start_steps=agent.start_steps)
    rng = np.random.default_rng(c.seed)
    buf = _empty_buffer(c.steps, obs_dim, low.shape[0])
    eval_steps: list[int] = []
    eval_returns: list[float] = []

    obs, _ = env.reset(seed=c.seed)
    t0 = 0
    if resume and checkpoint is not None and Path(checkpoint).exists():
        t0, eval_steps, eval_returns = _restore(Path(checkpoint), c, buf, agent, rng, env)
        obs, _ = env.reset()
    bar = tqdm(total=c.steps, initial=t0, desc=f"collect {c.env_id} {c.agent} σ={c.noise}", unit="step",
               disable=not progress)
    try:
        with single_thread_blas():
            _run_steps(c, env, agent, rng, (low, high), buf, (eval_steps, eval_returns), obs, t0, bar,
                       checkpoint, checkpoint_every)
    finally:
        bar.close()
        env.close()
    return Batch(**buf, attrs=_batch_attrs(c, eval_steps, eval_returns))


def _empty_buffer(steps: int, obs_dim: int, act_dim: int) -> dict[str, np.ndarray]:
    """Zeroed arrays for ``steps`` transitions, by D4RL key: the batch being recorded."""
    return {"observations": np.zeros((steps, obs_dim), np.float32),
            "actions": np.zeros((steps, act_dim), np.float32),
            "rewards": np.zeros(steps, np.float32),
            "next_observations": np.zeros((steps, obs_dim), np.float32),
            "terminals": np.zeros(steps, bool), "timeouts": np.zeros(steps, bool)}


def _run_steps(c: CollectConfig, env, agent, rng: np.random.Generator, bounds: tuple[np.ndarray, np.ndarray],
               buf: dict[str, np.ndarray], evals: tuple[list[int], list[float]], obs: np.ndarray, t0: int,
               bar, checkpoint: str | Path | None, checkpoint_every: int) -> None:
    """Steps ``t0`` … ``c.steps − 1`` of the collection from observation ``obs``, recorded into
    ``buf``: the agent trains after every episode, is evaluated every ``c.eval_every`` steps (into
    ``evals``) and, with ``checkpoint``, the state is saved at episode ends past each
    ``checkpoint_every`` steps."""
    assert c.start_steps is not None  # collect() fills in the agent's default
    low, high = bounds
    next_checkpoint = (t0 // checkpoint_every + 1) * checkpoint_every
    episode_start = t0
    for t in range(t0, c.steps):
        if t < c.start_steps:
            action = rng.uniform(low, high).astype(np.float32)
        else:
            action = agent.explore(obs, rng, c.noise)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buf["observations"][t], buf["actions"][t], buf["rewards"][t] = obs, action, reward
        buf["next_observations"][t], buf["terminals"][t], buf["timeouts"][t] = next_obs, terminated, truncated
        obs = next_obs

        last = t == c.steps - 1
        episode_end = terminated or truncated or last
        if episode_end:
            buf["timeouts"][t] |= last and not terminated  # the run cut this episode short
            _train_on_episode(agent, buf, slice(episode_start, t + 1))
            bar.update(t + 1 - episode_start)
            episode_start = t + 1

        if (t + 1) % c.eval_every == 0 or last:
            result = evaluate(agent.policy(), c.env_id, c.eval_episodes, seed=c.seed + EVAL_SEED_OFFSET)
            evals[0].append(t + 1)
            evals[1].append(result.mean)
            bar.set_postfix(eval_return=f"{result.mean:.1f}")

        if episode_end and not last:
            if checkpoint is not None and t + 1 >= next_checkpoint:
                _save(Path(checkpoint), c, buf, t + 1, agent, rng, env, *evals)
                next_checkpoint = ((t + 1) // checkpoint_every + 1) * checkpoint_every
            obs, _ = env.reset()


def _train_on_episode(agent, buf: dict[str, np.ndarray], ep: slice) -> None:
    """Hand the episode's transitions ``buf[...][ep]`` to the agent, then run as many updates as
    the episode had steps."""
    agent.add_episode(buf["observations"][ep], buf["actions"][ep], buf["rewards"][ep],
                      buf["next_observations"][ep], buf["terminals"][ep])
    agent.update(ep.stop - ep.start)


def _batch_attrs(c: CollectConfig, eval_steps: list[int], eval_returns: list[float]) -> dict:
    """The recorded batch's attrs: the configuration (``ddpg_output_init`` where it is not the
    default, so that a default collection's attrs are those of the collections before it), the
    evaluations and the final-policy figure, bail's version and the host."""
    assert c.start_steps is not None  # collect() fills in the agent's default
    final_mean, final_std = final_policy_stats(eval_steps, eval_returns, c.steps, c.final_fraction)
    return {
        "env_id": c.env_id, "agent": c.agent, "noise": float(c.noise), "seed": int(c.seed),
        "steps": int(c.steps), "start_steps": int(c.start_steps), "eval_every": int(c.eval_every),
        "eval_episodes": int(c.eval_episodes),
        **({} if c.ddpg_output_init == "small" else {"ddpg_output_init": c.ddpg_output_init}),
        "final_policy_mean": final_mean, "final_policy_std": final_std, "eval_steps": eval_steps,
        "eval_returns": eval_returns, "version": bail.__version__, "host": host(),
    }


def checkpoint_path(out: str | Path) -> Path:
    """Where :func:`collect_to_file` checkpoints a collection into ``out``: ``OUT.ckpt``."""
    out = Path(out)
    return out.with_name(out.name + ".ckpt")


def collect_to_file(config: CollectConfig, out: str | Path, progress: bool = True,
                    checkpoint_every: int = 20_000, resume: bool = False,
                    command: str | None = None) -> Batch:
    """:func:`collect` into the dataset file ``out`` (.h5, .hdf5 or .npz), checkpointing to
    ``OUT.ckpt`` (removed once ``out`` is written) so that ``resume`` continues an interrupted run.

    ``command`` (default: the equivalent ``bail collect`` command line) is stored with the batch.
    Returns the batch written.
    """
    out = Path(out)
    if out.suffix.lower() not in (".h5", ".hdf5", ".npz"):
        raise ConfigError(f"{out}: output must end in .h5, .hdf5 or .npz")
    checkpoint = checkpoint_path(out)
    check_writable(out)  # before the collection, not after it
    batch = collect(config, progress=progress, checkpoint=checkpoint, checkpoint_every=checkpoint_every,
                    resume=resume)
    if command is None:
        c = config
        command = (f"bail collect --env {c.env_id} --agent {c.agent} --noise {c.noise} --steps {c.steps} "
                   f"--seed {c.seed} --start-steps {batch.attrs['start_steps']} --out {out}")
    batch.attrs["command"] = command
    save_batch(batch, out)
    checkpoint.unlink(missing_ok=True)
    return batch


def _save(path: Path, c: CollectConfig, buf: dict[str, np.ndarray], t: int, agent, rng: np.random.Generator,
          env, eval_steps: list[int], eval_returns: list[float]) -> None:
    """One safetensors file: the first t transitions, the agent's state arrays and, as metadata,
    the configuration, the random generators' states and the evaluations so far."""
    tensors = {f"buffer/{k}": np.ascontiguousarray(v[:t]) for k, v in buf.items()}
    tensors.update({f"agent/{i}": a for i, a in enumerate(agent.state_arrays())})
    meta = {"config": json.dumps(asdict(c), sort_keys=True), "t": str(t),
            "rng": json.dumps(rng.bit_generator.state), "env_rng": json.dumps(env.np_random.bit_generator.state),
            "eval_steps": json.dumps(eval_steps), "eval_returns": json.dumps(eval_returns)}
    save_tensors(path, tensors, meta)


def _restore(path: Path, c: CollectConfig, buf: dict[str, np.ndarray], agent, rng: np.random.Generator,
             env) -> tuple[int, list[int], list[float]]:
    """Load a checkpoint written by :func:`_save` into the buffers, agent and generators; returns
    (steps done, evaluation steps, evaluation returns). Raises CheckpointError if it does not
    belong to this configuration or is damaged."""
    tensors, meta = load_tensors(path)
    try:
        if json.loads(meta["config"]) != json.loads(json.dumps(asdict(c), sort_keys=True)):
            raise CheckpointError(f"{path}: checkpoint was written by a different collect configuration")
        t = int(meta["t"])
        for k, v in buf.items():
            saved = tensors[f"buffer/{k}"]
            if saved.shape != (t,) + v.shape[1:]:
                raise CheckpointError(f"{path}: buffer {k!r} has shape {saved.shape}, expected {(t,) + v.shape[1:]}")
            v[:t] = saved
        n_agent = sum(k.startswith("agent/") for k in tensors)
        agent.load_state_arrays([tensors[f"agent/{i}"] for i in range(n_agent)])
        rng.bit_generator.state = json.loads(meta["rng"])
        env.np_random.bit_generator.state = json.loads(meta["env_rng"])
        eval_steps, eval_returns = json.loads(meta["eval_steps"]), json.loads(meta["eval_returns"])
    except (KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"{path}: damaged collect checkpoint ({e})") from None
    # Re-fill the agent's replay buffer episode by episode, exactly as it was filled.
    ends = np.flatnonzero(buf["terminals"][:t] | buf["timeouts"][:t])
    start = 0
    for end in ends:
        ep = slice(start, end + 1)
        agent.add_episode(buf["observations"][ep], buf["actions"][ep], buf["rewards"][ep],
                          buf["next_observations"][ep], buf["terminals"][ep])
        start = end + 1
    return t, eval_steps, eval_returns
