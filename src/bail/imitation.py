"""Behavioural cloning on the selected pairs (paper §4.2, Algorithm 1 lines 8-10, Table 3;
docs/design.md §4.5).

Used by BAIL, plain BC and the naive selections. The selected data stay on the device and each
stretch of updates between two evaluations is one jitted ``lax.scan``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.config import check_ranges
from bail.loop import Program
from bail.memory import to_device
from bail.nets import Params, Policy, device_states, init_mlp, mlp, squash, to_numpy


@dataclass(frozen=True)
class BCConfig:
    """Behavioural cloning of the selected pairs (paper §4.2, Table 3): ``[bc]`` of a run's config.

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

    def __post_init__(self) -> None:
        check_ranges(self, "bc.", positive=("hidden", "lr", "batch_size"))


def bc_loss(params: Params, obs: jax.Array, actions: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """Mean squared error between the tanh-scaled policy action and the batch action."""
    return jnp.mean((squash(mlp(params, obs), low, high) - actions) ** 2)


WEIGHT_BITS = 30  # weighted sampling: probabilities quantised to multiples of 2^-30 (int32 sums)


def sampling_counts(weights: np.ndarray, bits: int = WEIGHT_BITS) -> np.ndarray:
    """Integer counts c_i = ⌊w_i/Σw · 2^bits⌋ (int64): row i is drawn with probability c_i/Σc.

    The quantisation keeps the sampler exact in int32 arithmetic; it moves each probability by
    less than 2^-bits (≈ 1e-9 at 30 bits) and drops rows lighter than that."""
    w = np.asarray(weights, np.float64)
    counts = np.floor(w / w.sum() * 2.0 ** bits).astype(np.int64)
    if counts.sum() == 0:
        raise ValueError("no row has a weight of 2^-bits of the total")
    return counts


def draw_rows(key: jax.Array, cdf: jax.Array, n: int) -> jax.Array:
    """n row indices with P(i) = c_i/Σc, from the cumulative counts ``cdf`` (int32): a uniform
    integer u in [0, Σc) picks the row i with cdf[i−1] ≤ u < cdf[i]."""
    u = jax.random.randint(key, (n,), 0, cdf[-1])
    return jnp.searchsorted(cdf, u, side="right").astype(jnp.int32)


def bc_program(observations: np.ndarray, actions: np.ndarray, act_low: np.ndarray,
               act_high: np.ndarray, config: BCConfig = BCConfig(), weights: np.ndarray | None = None) -> Program:
    """Behavioural cloning as a :class:`bail.loop.Program` on device copies of the pairs.

    ``run`` is n Adam steps on minibatches drawn uniformly with replacement, as one ``lax.scan``;
    its loss is the mean BC loss; ``export`` gives the :class:`bail.nets.Policy`. ``init`` and
    ``run`` can be ``vmap``ped over seeds.

    With ``weights`` (bail-weighted, paper §6's third avenue) the minibatch rows are drawn with
    probabilities w_i/Σw (:func:`sampling_counts`, :func:`draw_rows`) and the loss is the plain
    mean, whose expectation is the weighted BC loss Σ_i w_i ℓ_i / Σw. Sampling in proportion to
    the weights, rather than drawing uniformly and weighting the loss, is our choice: with an
    effective fraction of 25 % most uniformly drawn rows would weigh almost nothing, so each
    minibatch of 100 would carry ~25 effective pairs and the gradient more variance; drawn by
    weight, a minibatch carries 100 pairs as BAIL's does, and weights 0/1 on a set give exactly
    BC on that set's distribution.
    """
    x, mean, std = device_states(observations, config.normalize_states)
    y = to_device(actions, np.float32)
    low, high = np.asarray(act_low, np.float32), np.asarray(act_high, np.float32)
    lo, hi = jnp.asarray(low), jnp.asarray(high)
    opt = optax.adam(config.lr)

    def init(key):
        params = init_mlp(key, [x.shape[1], *config.hidden, y.shape[1]])
        return params, opt.init(params)

    def run(state, key, x, y, *cdf, n):
        def step(state, k):
            params, opt_state = state
            if cdf:
                idx = draw_rows(k, cdf[0], config.batch_size)
            else:
                idx = jax.random.randint(k, (config.batch_size,), 0, x.shape[0])
            loss, grads = jax.value_and_grad(bc_loss)(params, x[idx], y[idx], lo, hi)
            upd, opt_state = opt.update(grads, opt_state, params)
            return (optax.apply_updates(params, upd), opt_state), loss

        state, losses = jax.lax.scan(step, state, jax.random.split(key, n))
        return state, {"bc_loss": losses.mean()}

    def export(state):
        return Policy(to_numpy(state[0]), mean, std, low, high)

    data = (x, y) if weights is None else (x, y, to_device(np.cumsum(sampling_counts(weights)), np.int32))
    return Program(init, run, export, data, ("bc_loss",))
