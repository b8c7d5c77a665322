"""The DDPG that made the BAIL paper's batches, run beside ``bail collect --agent ddpg``.

    ~/torch-venv/bin/python bench/reference_ddpg.py --code DIR --env HalfCheetah-v5 --seed 0 \\
        --steps 300000 --noise 0.5 --out ddpg_reference/HalfCheetah-v5-s0.json

``DIR`` holds the BAIL authors' ``DDPG_col.py`` and ``utils.py`` (lanyavik/BAIL at 22ca5e6,
``spinup/spinup/algos/BAIL/``; ``DDPG_col.py`` is sfujim/BCQ 115f77d's ``DDPG.py``), taken
unchanged: ``git -C <the fetched repository> show 22ca5e6:spinup/spinup/algos/BAIL/DDPG_col.py``.
The loop is that of the same commit's ``main_ddpg_run.py`` (``ddpg_genbuf``): 1 000 steps of
``action_space.sample()``, then the actor's action plus N(0, σ²) clipped to the bounds; a
transition's done is 0 at the time limit and the termination otherwise; after each episode
``policy.train(replay_buffer, episode_timesteps)``; seeds set with ``torch.manual_seed``,
``np.random.seed`` and the action space's. What is not the authors': Gymnasium's v5 task for
gym's v2 (its ``reset(seed=)`` for ``env.seed``), and the evaluation, which is bail's
(``bail.evaluate.evaluate`` every ``--eval-every`` steps on ``--episodes`` episodes seeded
``seed + 100 + i``, as ``bail collect`` evaluates) instead of 10 episodes of one test env after
every episode, which no training step reads. The JSON written has the keys of a batch's
attributes that describe its behaviour (``eval_steps``, ``eval_returns``, ``final_policy_mean``,
``final_policy_std``), so both collections are compared on the same figures.

Needs PyTorch in its own virtual environment (``pip install torch==2.13.0`` and this checkout,
``pip install -e .``); it is not a dependency of bail. One core per run (``torch.set_num_threads(1)``).
"""

from __future__ import annotations

import json
import re
import sys
import time
import types
from pathlib import Path

import numpy as np


def load_reference(code: Path):
    """The authors' ``DDPG_col`` module, with the ``utils`` beside it as the
    ``spinup.algos.BAIL.utils`` it imports (the rest of their spinup package is not needed).
    ``utils``' replay buffer stacks its samples with ``np.array(x, copy=False)``, which NumPy 2
    refuses for a Python float; ``np.asarray(x)``, what it meant under NumPy 1, replaces it."""
    for name in ("spinup", "spinup.algos", "spinup.algos.BAIL"):
        sys.modules.setdefault(name, types.ModuleType(name))
    modules = {}
    for name in ("utils", "DDPG_col"):
        module = types.ModuleType(f"spinup.algos.BAIL.{name}")
        module.__file__ = str(code / f"{name}.py")
        sys.modules[module.__name__] = module
        setattr(sys.modules["spinup.algos.BAIL"], name, module)
        source = (code / f"{name}.py").read_text()
        if name == "utils":
            source = re.sub(r"np\.array\(([a-z0-9]+), copy=False\)", r"np.asarray(\1)", source)
        exec(compile(source, module.__file__, "exec"), module.__dict__)
        modules[name] = module
    return modules["DDPG_col"], modules["utils"]


def main() -> None:
    from bail.cli import Parser

    ap = Parser(prog="reference_ddpg", description=__doc__.split("\n")[0])
    ap.add_argument("--code", type=Path, required=True, help="directory with DDPG_col.py and utils.py (required)")
    ap.add_argument("--env", default="Hopper-v5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=300_000)
    ap.add_argument("--noise", type=float, default=0.5, help="σ of the exploration noise")
    ap.add_argument("--start-steps", type=int, default=1_000)
    ap.add_argument("--eval-every", type=int, default=5_000)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write (required)")
    args = ap.parse_args()
    missing = [f for f in ("DDPG_col.py", "utils.py") if not (args.code / f).is_file()]
    if missing:
        ap.error(f"{args.code}: no {', '.join(missing)}")
    if args.out.exists():
        ap.error(f"{args.out}: already exists")
    try:
        import gymnasium as gym
        import torch
    except ImportError as e:
        ap.error(f"needs PyTorch and Gymnasium ({e})")

    from bail.collect import final_policy_stats
    from bail.evaluate import evaluate

    torch.set_num_threads(1)
    DDPG_col, utils = load_reference(args.code)
    env = gym.make(args.env)
    obs, _ = env.reset(seed=args.seed)
    env.action_space.seed(args.seed)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    state_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    policy = DDPG_col.DDPG(state_dim, action_dim, float(env.action_space.high[0]))
    replay_buffer = utils.ReplayBuffer()
    limit = env.spec.max_episode_steps

    def act(observations: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return policy.actor(torch.as_tensor(np.asarray(observations, np.float32))).numpy()

    eval_steps, eval_returns, tic = [], [], time.perf_counter()
    episode_timesteps = 0
    for t in range(args.steps):
        if t < args.start_steps:
            action = env.action_space.sample()
        else:
            action = policy.select_action(np.array(obs))
            if args.noise != 0:
                action = (action + np.random.normal(0, args.noise, size=action_dim)).clip(
                    env.action_space.low, env.action_space.high)
        new_obs, reward, terminated, truncated, _ = env.step(action)
        episode_timesteps += 1
        done_bool = 0 if episode_timesteps == limit else float(terminated)
        replay_buffer.add((obs, new_obs, action, reward, done_bool))
        obs = new_obs
        if terminated or truncated:
            policy.train(replay_buffer, episode_timesteps)
            obs, _ = env.reset()
            episode_timesteps = 0
        if (t + 1) % args.eval_every == 0:
            result = evaluate(act, args.env, args.episodes, seed=args.seed + 100)
            eval_steps.append(t + 1)
            eval_returns.append(result.mean)
            print(f"{t + 1} steps: return {result.mean:.1f} ({time.perf_counter() - tic:.0f} s)", flush=True)
    final_mean, final_std = final_policy_stats(eval_steps, eval_returns, args.steps, 0.1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "code": "lanyavik/BAIL 22ca5e6 DDPG_col.py, main_ddpg_run.py's loop", "env_id": args.env,
        "seed": args.seed, "steps": args.steps, "noise": args.noise, "start_steps": args.start_steps,
        "eval_every": args.eval_every, "eval_episodes": args.episodes, "eval_steps": eval_steps,
        "eval_returns": eval_returns, "final_policy_mean": final_mean, "final_policy_std": final_std,
        "seconds": round(time.perf_counter() - tic, 1), "torch": torch.__version__}, indent=1) + "\n")
    print(f"wrote {args.out}: final policy {final_mean:.1f} ± {final_std:.1f}")


if __name__ == "__main__":
    main()
