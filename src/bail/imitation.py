"""Behavioural cloning on the selected pairs (paper §4.3, Table 3; DESIGN 4.5).

Used by BAIL, plain BC and the naive selections. The selected data stay on the device and each
stretch of updates between two evaluations is one jitted ``lax.scan``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.nets import Params, Policy, init_mlp, mlp, to_numpy


@dataclass(frozen=True)
class BCConfig:
    hidden: tuple[int, ...] = (400, 300)  # paper Table 3
    lr: float = 1e-3  # Adam, paper Table 3
    batch_size: int = 100  # paper Table 3
    normalize_states: bool = False  # optional state standardisation (not in the paper)


def bc_loss(params: Params, obs: jax.Array, actions: jax.Array, centre: jax.Array, half: jax.Array) -> jax.Array:
    """Mean squared error between the tanh-scaled policy action and the batch action."""
    pred = centre + half * jnp.tanh(mlp(params, obs))
    return jnp.mean((pred - actions) ** 2)


def train_bc(observations: np.ndarray, actions: np.ndarray, act_low: np.ndarray, act_high: np.ndarray,
             updates: int, eval_every: int, seed: int = 0, config: BCConfig = BCConfig(),
             on_eval: Callable[[int, Policy, float], None] | None = None) -> Policy:
    """Train a deterministic policy by MSE regression on (observations, actions).

    Minibatches are drawn uniformly with replacement from the given pairs. Every ``eval_every``
    updates (and after the last) ``on_eval(update, policy, mean_loss)`` is called with the
    current policy exported to NumPy. Returns the final policy.
    """
    obs = np.asarray(observations, np.float32)
    if config.normalize_states:
        mean, std = obs.mean(0), obs.std(0) + 1e-3
    else:
        mean, std = np.zeros(obs.shape[1], np.float32), np.ones(obs.shape[1], np.float32)
    low, high = np.asarray(act_low, np.float32), np.asarray(act_high, np.float32)
    x = jnp.asarray((obs - mean) / std)
    y = jnp.asarray(actions, jnp.float32)
    centre, half = jnp.asarray((high + low) / 2), jnp.asarray((high - low) / 2)

    key = jax.random.PRNGKey(seed)
    key, init_key = jax.random.split(key)
    params = init_mlp(init_key, [obs.shape[1], *config.hidden, y.shape[1]])
    opt = optax.adam(config.lr)
    opt_state = opt.init(params)

    def step(carry, k):
        params, opt_state = carry
        idx = jax.random.randint(k, (config.batch_size,), 0, x.shape[0])
        loss, grads = jax.value_and_grad(bc_loss)(params, x[idx], y[idx], centre, half)
        upd, opt_state = opt.update(grads, opt_state, params)
        return (optax.apply_updates(params, upd), opt_state), loss

    @jax.jit(static_argnames="n")
    def run(params, opt_state, key, n):
        """n updates as one lax.scan; returns the new state and the mean loss."""
        (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), jax.random.split(key, n))
        return params, opt_state, losses.mean()

    done = 0
    while done < updates:
        n = min(eval_every, updates - done)
        key, k = jax.random.split(key)
        params, opt_state, loss = run(params, opt_state, k, n=n)
        done += n
        if on_eval is not None:
            on_eval(done, Policy(to_numpy(params), mean, std, low, high), float(loss))
    return Policy(to_numpy(params), mean, std, low, high)
