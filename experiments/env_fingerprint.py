"""Do two installs step the MuJoCo tasks alike? A fingerprint of each task under this interpreter's
gymnasium and mujoco.

    python experiments/env_fingerprint.py [ENV ...] [--steps 300]

For each task (default: Hopper-v5, Walker2d-v5, HalfCheetah-v5), one reset with seed 123, then
``--steps`` actions drawn uniformly from [-1, 1] by NumPy's generator of seed 0, the task reset
(unseeded: its generator goes on) whenever an episode ends: prints the versions, the episodes
played, the return summed over all of them and the sum of the observations' magnitudes, both to the
last bit (``float.hex``). Two installs that print the same lines (the versions aside) play the same
episodes. It needs only gymnasium and NumPy, so it runs in d3rlpy's virtual environment too
(``bench/d3rlpy_offline.py``), whose evaluations are compared with bail's.
"""

from __future__ import annotations

import argparse
from typing import NoReturn

import gymnasium as gym
import mujoco
import numpy as np

TASKS = ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5")


def fingerprint(env_id: str, steps: int) -> tuple[int, float, float]:
    """(episodes begun, return summed over the steps, sum of |observation| over every reset's and
    every step's observation)."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=123)
    rng = np.random.default_rng(0)
    episodes, total, size = 1, 0.0, float(np.abs(obs).sum())
    for t in range(steps):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        total += float(reward)
        size += float(np.abs(obs).sum())
        if (terminated or truncated) and t < steps - 1:
            obs, _ = env.reset()
            episodes += 1
            size += float(np.abs(obs).sum())
    env.close()
    return episodes, total, size


class Parser(argparse.ArgumentParser):
    """``bail.cli.Parser``'s one-line refusal of a bad argument, here because this script runs where
    bail is not installed."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"env_fingerprint: error: {message}\n")


def main() -> None:
    ap = Parser(description=__doc__.split("\n")[0])
    ap.add_argument("envs", nargs="*", default=list(TASKS))
    ap.add_argument("--steps", type=int, default=300)
    args = ap.parse_args()
    if args.steps < 1:
        ap.error("--steps must be at least 1")
    for env_id in args.envs:  # every name checked before any task is played
        try:
            gym.spec(env_id)
        except gym.error.Error as e:
            ap.error(f"{env_id}: {e}")
    print(f"gymnasium {gym.__version__}, mujoco {mujoco.__version__}")
    for env_id in args.envs:
        episodes, total, size = fingerprint(env_id, args.steps)
        print(f"{env_id}: {args.steps} steps in {episodes} episodes, return {total.hex()}, sum |obs| {size.hex()}")


if __name__ == "__main__":
    main()
