"""Behavioural cloning on the selected pairs (paper §4.3, Table 3; DESIGN 4.5).

Used by BAIL, plain BC and the naive selections. The selected data stay on the device and each
stretch of updates between two evaluations is one jitted ``lax.scan``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.loop import OnEval, Program, TrainState, run_program
from bail.memory import to_device
from bail.nets import Params, Policy, device_states, init_mlp, mlp, to_numpy


@dataclass(frozen=True)
class BCConfig:
    """Behavioural cloning of the selected pairs (paper §4.3, Table 3): ``[bc]`` of a run's config.

    Attributes:
        hidden: hidden layer sizes of the policy network, paper Table 3
        lr: learning rate, Adam, paper Table 3
        batch_size: minibatch size, paper Table 3
        normalize_states: optional state standardisation (not in the paper)
    """

    hidden: tuple[int, ...] = (400, 300)
    lr: float = 1e-3
    batch_size: int = 100
    normalize_states: bool = False


def bc_loss(params: Params, obs: jax.Array, actions: jax.Array, centre: jax.Array, half: jax.Array) -> jax.Array:
    """Mean squared error between the tanh-scaled policy action and the batch action."""
    pred = centre + half * jnp.tanh(mlp(params, obs))
    return jnp.mean((pred - actions) ** 2)


def bc_program(observations: np.ndarray, actions: np.ndarray, act_low: np.ndarray,
               act_high: np.ndarray, config: BCConfig = BCConfig()) -> Program:
    """Behavioural cloning as a :class:`bail.loop.Program` on device copies of the pairs.

    ``run`` is n Adam steps on minibatches drawn uniformly with replacement, as one ``lax.scan``;
    its loss is the mean BC loss; ``export`` gives the :class:`bail.nets.Policy`. ``init`` and
    ``run`` can be ``vmap``ped over seeds.
    """
    x, mean, std = device_states(observations, config.normalize_states)
    y = to_device(actions, np.float32)
    low, high = np.asarray(act_low, np.float32), np.asarray(act_high, np.float32)
    centre, half = jnp.asarray((high + low) / 2), jnp.asarray((high - low) / 2)
    opt = optax.adam(config.lr)

    def init(key):
        params = init_mlp(key, [x.shape[1], *config.hidden, y.shape[1]])
        return params, opt.init(params)

    def run(state, key, x, y, n):
        def step(state, k):
            params, opt_state = state
            idx = jax.random.randint(k, (config.batch_size,), 0, x.shape[0])
            loss, grads = jax.value_and_grad(bc_loss)(params, x[idx], y[idx], centre, half)
            upd, opt_state = opt.update(grads, opt_state, params)
            return (optax.apply_updates(params, upd), opt_state), loss

        state, losses = jax.lax.scan(step, state, jax.random.split(key, n))
        return state, {"bc_loss": losses.mean()}

    def export(state):
        return Policy(to_numpy(state[0]), mean, std, low, high)

    return Program(init, run, export, (x, y), ("bc_loss",))


def train_bc(observations: np.ndarray, actions: np.ndarray, act_low: np.ndarray, act_high: np.ndarray,
             updates: int, eval_every: int, seed: int = 0, config: BCConfig = BCConfig(),
             on_eval: OnEval | None = None, resume: TrainState | None = None) -> Policy:
    """Train a deterministic policy by MSE regression on (observations, actions).

    Minibatches are drawn uniformly with replacement from the given pairs. Every ``eval_every``
    updates (and after the last) ``on_eval(update, policy, losses, state)`` is called
    (:func:`bail.loop.run_program`); ``resume`` continues from such a state bit for bit.
    Returns the final policy.
    """
    return run_program(bc_program(observations, actions, act_low, act_high, config), updates,
                       eval_every, seed, on_eval, resume)


def train_bc_seeds(observations: np.ndarray, actions: np.ndarray, act_low: np.ndarray,
                   act_high: np.ndarray, updates: int, seeds: list[int],
                   config: BCConfig = BCConfig()) -> list[Policy]:
    """``train_bc`` for several seeds at once, ``vmap``ped into one program; returns one policy
    per seed, the same as separate ``train_bc`` runs with ``eval_every >= updates`` up to float rounding."""
    program = bc_program(observations, actions, act_low, act_high, config)
    split = jax.vmap(jax.random.split)
    keys = split(jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds)))  # the same keys as train_bc
    state = jax.vmap(program.init)(keys[:, 0])
    run_all = jax.jit(jax.vmap(program.run, in_axes=(0, 0, None, None, None)), static_argnums=4)
    state, _ = run_all(state, split(keys[:, 1])[:, 1], *program.data, updates)
    return [program.export(jax.tree.map(lambda a, i=i: a[i], state)) for i in range(len(seeds))]
