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

from bail.errors import CheckpointError
from bail.nets import Params, Policy, init_mlp, mlp, obs_stats, to_numpy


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


def _prepare(observations, act_low, act_high, config: BCConfig):
    """Returns (normalised observations as float32, obs mean, obs std, low, high)."""
    obs = np.asarray(observations, np.float32)
    mean, std = obs_stats(obs, config.normalize_states)
    return (obs - mean) / std, mean, std, np.asarray(act_low, np.float32), np.asarray(act_high, np.float32)


def _bc_program(obs_dim: int, act_dim: int, low: np.ndarray, high: np.ndarray, config: BCConfig):
    """The pure functions of one BC run: ``init(key) -> state`` and
    ``run(state, key, x, y, n) -> (state, mean loss)`` for n updates on device data (x, y) as one
    ``lax.scan``. The data are arguments, never closed-over constants (XLA would copy those into
    the compiled program). Both functions can be ``vmap``ped over seeds."""
    centre, half = jnp.asarray((high + low) / 2), jnp.asarray((high - low) / 2)
    opt = optax.adam(config.lr)

    def init(key):
        params = init_mlp(key, [obs_dim, *config.hidden, act_dim])
        return params, opt.init(params)

    def run(state, key, x, y, n):
        def step(state, k):
            params, opt_state = state
            idx = jax.random.randint(k, (config.batch_size,), 0, x.shape[0])
            loss, grads = jax.value_and_grad(bc_loss)(params, x[idx], y[idx], centre, half)
            upd, opt_state = opt.update(grads, opt_state, params)
            return (optax.apply_updates(params, upd), opt_state), loss

        state, losses = jax.lax.scan(step, state, jax.random.split(key, n))
        return state, losses.mean()

    return init, run


@dataclass
class BCState:
    """A host copy of everything a BC run needs to continue: the update count, the PRNG key and
    the leaves of (parameters, optimiser state). Saved as safetensors by the run directory."""

    update: int
    key: np.ndarray
    leaves: list[np.ndarray]

    def tensors(self) -> dict[str, np.ndarray]:
        out = {f"leaf/{i}": np.asarray(v) for i, v in enumerate(self.leaves)}
        out.update(update=np.asarray([self.update], np.int64), key=np.asarray(self.key))
        return out

    @classmethod
    def from_tensors(cls, tensors: dict[str, np.ndarray]) -> "BCState":
        n = sum(k.startswith("leaf/") for k in tensors)
        return cls(int(tensors["update"][0]), tensors["key"], [tensors[f"leaf/{i}"] for i in range(n)])


def train_bc(observations: np.ndarray, actions: np.ndarray, act_low: np.ndarray, act_high: np.ndarray,
             updates: int, eval_every: int, seed: int = 0, config: BCConfig = BCConfig(),
             on_eval: Callable[[int, Policy, float, BCState], None] | None = None,
             resume: BCState | None = None) -> Policy:
    """Train a deterministic policy by MSE regression on (observations, actions).

    Minibatches are drawn uniformly with replacement from the given pairs. Every ``eval_every``
    updates (and after the last) ``on_eval(update, policy, mean_loss, state)`` is called with the
    current policy exported to NumPy and the run's state; ``resume`` continues from such a state
    and gives bit-for-bit the run that was not interrupted. Returns the final policy.
    """
    x, mean, std, low, high = _prepare(observations, act_low, act_high, config)
    x, y = jnp.asarray(x), jnp.asarray(actions, jnp.float32)
    init, run = _bc_program(x.shape[1], y.shape[1], low, high, config)
    run = jax.jit(run, static_argnames="n")
    init_key, key = jax.random.split(jax.random.PRNGKey(seed))
    state = init(init_key)
    done = 0
    if resume is not None:
        leaves, treedef = jax.tree.flatten(state)
        # safetensors stores 0-d arrays (Adam's step count) as shape (1,): compare sizes, reshape.
        if [np.size(v) for v in resume.leaves] != [v.size for v in leaves]:
            raise CheckpointError("saved training state does not match this run's networks")
        state = jax.tree.unflatten(treedef, [jnp.asarray(v, t.dtype).reshape(t.shape)
                                             for v, t in zip(resume.leaves, leaves)])
        key, done = jnp.asarray(resume.key), resume.update
    while done < updates:
        n = min(eval_every - done % eval_every, updates - done)
        key, k = jax.random.split(key)
        state, loss = run(state, k, x, y, n=n)
        done += n
        if on_eval is not None:
            snapshot = BCState(done, np.asarray(key), [np.asarray(v) for v in jax.tree.leaves(state)])
            on_eval(done, Policy(to_numpy(state[0]), mean, std, low, high), float(loss), snapshot)
    return Policy(to_numpy(state[0]), mean, std, low, high)


def train_bc_seeds(observations: np.ndarray, actions: np.ndarray, act_low: np.ndarray,
                   act_high: np.ndarray, updates: int, seeds: list[int],
                   config: BCConfig = BCConfig()) -> list[Policy]:
    """``train_bc`` for several seeds at once, ``vmap``ped into one program; returns one policy
    per seed, the same as separate ``train_bc`` runs with ``eval_every >= updates`` up to float rounding."""
    x, mean, std, low, high = _prepare(observations, act_low, act_high, config)
    x, y = jnp.asarray(x), jnp.asarray(actions, jnp.float32)
    init, run = _bc_program(x.shape[1], y.shape[1], low, high, config)
    split = jax.vmap(jax.random.split)
    keys = split(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)))  # the same keys as train_bc
    state = jax.vmap(init)(keys[:, 0])
    run_all = jax.jit(jax.vmap(run, in_axes=(0, 0, None, None, None)), static_argnums=4)
    state, _ = run_all(state, split(keys[:, 1])[:, 1], x, y, updates)
    return [Policy(to_numpy(jax.tree.map(lambda a, i=i: a[i], state[0])), mean, std, low, high)
            for i in range(len(seeds))]
