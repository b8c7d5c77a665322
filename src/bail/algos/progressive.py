"""Progressive BAIL (docs/design.md §4.6, the BAIL authors' later code): envelope and policy trained together.

Each iteration draws one minibatch of b pairs (uniformly, with replacement) and

1. takes one Adam step of the K-penalty regression of eq. (3) on it (Table 2's lr and L2 λ);
2. scores the rows by G/V with the envelope just updated (``bail.selection.border_score``,
   which measures the gap relative to |V| where V ≤ 0, as the static selection does);
3. keeps the ⌈p_t·b⌉ rows with the highest score — eq. (4) with x the minibatch's (1 − p_t)
   quantile of G/V, ties broken by position in the minibatch;
4. takes one behavioural-cloning step (Table 3's 400-300 network and Adam; ReLU and tanh to the
   bounds as in the authors' code) on the kept rows only.

p_t is the constant p, or falls linearly from 1 to p over the first ``anneal_updates`` iterations.
Unlike static BAIL (Algorithm 1) there is no hold-out set, no early stopping and no clipping
(appendix B.3): the envelope is the one the joint training has reached. Differences from the
authors' code: V ≤ 0 is handled by that score (theirs maps V < 1 to exp(V − 1)), the BC loss
is a mean over the kept rows (theirs averages over all b rows with the others weighted 0), and
⌈p_t·b⌉ rows are kept (theirs: ⌊p_t·b⌋ plus ties).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.algos.bail import ALIASES
from bail.algos.registry import Algorithm, register
from bail.config import check_minibatch, check_ranges
from bail.envelope import (
    EnvelopeConfig,
    envelope_loss,
    envelope_optimizer,
    init_envelope,
)
from bail.errors import ConfigError
from bail.imitation import BCConfig
from bail.loop import Program
from bail.memory import to_device
from bail.nets import Params, Policy, device_states, init_mlp, mlp, squash, to_numpy
from bail.selection import border_score
from bail.selection.pipeline import SelectionConfig, batch_returns


@dataclass(frozen=True)
class ProgressiveConfig:
    """Progressive BAIL's own settings (``[progressive]``); p comes from SelectionConfig.fraction,
    as for static BAIL.

    Attributes:
        minibatch: b, the envelope's minibatch (ours: the paper gives none; the authors' code: 1000)
        anneal_updates: > 0: p_t from 1 to p linearly over this many iterations; 0: constant p,
            the authors' later code's default (pct_anneal_type = "constant")
    """

    minibatch: int = 1000
    anneal_updates: int = 0

    def __post_init__(self) -> None:
        check_ranges(self, "progressive.", positive=("minibatch",), nonnegative=("anneal_updates",))


class ProgressiveState(NamedTuple):
    """Everything an iteration updates; its leaves are what a run checkpoints."""

    envelope: Params
    envelope_opt: Any
    policy: Params
    policy_opt: Any
    update: jax.Array  # int32: iterations done, the t of p_t


def kept_fraction(update: jax.Array, fraction: float, config: ProgressiveConfig) -> jax.Array:
    """p_t of docs/design.md §4.6 for iteration ``update`` (0-based) and p = ``fraction``, as float32.

    The constant p when ``anneal_updates`` is 0, else ``1 − (1 − p)·min(t, A)/A`` with
    A = ``anneal_updates``: 1 at t = 0, p from t = A on.
    """
    if config.anneal_updates <= 0:
        return jnp.float32(fraction)
    t = jnp.minimum(update, config.anneal_updates).astype(jnp.float32)
    return 1.0 - (1.0 - fraction) * t / config.anneal_updates


def minibatch_mask(returns: jax.Array, values: jax.Array, fraction: jax.Array) -> jax.Array:
    """Eq. (4) within one minibatch of b rows: True for the ⌈fraction·b⌉ rows with the highest G/V.

    Where V ≤ 0 the score is ``border_score``'s (the gap relative to |V|). Among equal scores
    the earlier row is kept. ``fraction`` may be traced (p_t); ⌈fraction·b⌉ is
    taken in float32, so an annealed p_t·b within rounding of an integer may keep one row more.
    """
    b = returns.shape[0]
    order = jnp.argsort(-border_score(returns, values, xp=jnp), stable=True)
    return jnp.zeros(b, bool).at[order].set(jnp.arange(b) < jnp.ceil(fraction * b))


def masked_bc_loss(params: Params, obs: jax.Array, actions: jax.Array, mask: jax.Array,
                   low: jax.Array, high: jax.Array) -> jax.Array:
    """The squared error of Algorithm 1's line 10 between the tanh-scaled policy action and the batch
    action, averaged over the rows where ``mask`` is True only."""
    per_row = jnp.mean((squash(mlp(params, obs), low, high) - actions) ** 2, axis=1)
    return jnp.sum(jnp.where(mask, per_row, 0.0)) / jnp.sum(mask)


def progressive_program(observations: np.ndarray, actions: np.ndarray, returns: np.ndarray,
                        act_low: np.ndarray, act_high: np.ndarray, fraction: float = 0.25,
                        config: ProgressiveConfig = ProgressiveConfig(),
                        envelope: EnvelopeConfig = EnvelopeConfig(),  # noqa: B008 (frozen)
                        bc: BCConfig = BCConfig()) -> Program:  # noqa: B008 (frozen)
    """Progressive BAIL (docs/design.md §4.6) as a :class:`bail.loop.Program`.

    ``returns`` are the G of eq. (1) (``bail.selection.pipeline.batch_returns``); ``fraction`` is p
    (paper §4.2; the authors' progressive code: last_pct = 0.25). ``run`` is n iterations
    of the module docstring's steps 1–4 as one ``lax.scan``; its losses are the means of the BC
    loss on the kept rows and of the envelope loss of eq. (3) (both before their step);
    ``export`` gives the :class:`bail.nets.Policy`. Of ``envelope`` only the network, K, lr,
    weight decay and ``normalize_states`` apply; of ``bc`` the network, lr and
    ``normalize_states`` (the minibatch is ``config.minibatch``).
    """
    obs = np.asarray(observations, np.float32)
    check_minibatch(len(obs), config.minibatch, "progressive.minibatch")
    if not len(obs) == len(actions) == len(returns) or len(obs) == 0:
        raise ConfigError(f"need as many actions and returns as observations (at least one), got "
                          f"{len(obs)}, {len(actions)}, {len(returns)}")
    x_pol, pol_mean, pol_std = device_states(obs, bc.normalize_states)
    if envelope.normalize_states == bc.normalize_states:
        x_env = x_pol  # the same device buffer, passed twice
    else:
        x_env = device_states(obs, envelope.normalize_states)[0]
    y, g = to_device(actions, np.float32), to_device(returns, np.float32)
    low, high = np.asarray(act_low, np.float32), np.asarray(act_high, np.float32)
    lo, hi = jnp.asarray(low), jnp.asarray(high)
    env_opt, pol_opt = envelope_optimizer(envelope), optax.adam(bc.lr)

    def init(key):
        k_env, k_pol = jax.random.split(key)
        env_params = init_envelope(k_env, obs.shape[1], envelope)
        pol_params = init_mlp(k_pol, [obs.shape[1], *bc.hidden, y.shape[1]])
        return ProgressiveState(env_params, env_opt.init(env_params), pol_params,
                                pol_opt.init(pol_params), jnp.int32(0))

    def run(state, key, x_env, x_pol, y, g, n):
        def step(state, k):
            idx = jax.random.randint(k, (config.minibatch,), 0, g.shape[0])
            s_env, G = x_env[idx], g[idx]
            env_loss, grads = jax.value_and_grad(envelope_loss)(state.envelope, s_env, G, envelope.K)
            upd, env_opt_state = env_opt.update(grads, state.envelope_opt, state.envelope)
            env_params = optax.apply_updates(state.envelope, upd)

            keep = minibatch_mask(G, mlp(env_params, s_env)[:, 0], kept_fraction(state.update, fraction, config))
            bc_loss, grads = jax.value_and_grad(masked_bc_loss)(state.policy, x_pol[idx], y[idx], keep,
                                                                lo, hi)
            upd, pol_opt_state = pol_opt.update(grads, state.policy_opt, state.policy)
            pol_params = optax.apply_updates(state.policy, upd)
            return (ProgressiveState(env_params, env_opt_state, pol_params, pol_opt_state, state.update + 1),
                    (bc_loss, env_loss))

        state, (bc_losses, env_losses) = jax.lax.scan(step, state, jax.random.split(key, n))
        return state, {"bc_loss": bc_losses.mean(), "envelope_loss": env_losses.mean()}

    def export(state):
        return Policy(to_numpy(state.policy), pol_mean, pol_std, low, high)

    return Program(init, run, export, (x_env, x_pol, y, g), ("bc_loss", "envelope_loss"))


def _progressive_on_batch(config, batch, act_low: np.ndarray, act_high: np.ndarray, selection: None) -> Program:
    """Progressive BAIL on ``batch``, with the returns of Algorithm 1's line 2 (``config.selection``)."""
    return progressive_program(batch.observations, batch.actions, batch_returns(batch, config.selection),
                               act_low, act_high, config.selection.fraction, config.progressive,
                               config.selection.envelope, config.bc)


register(Algorithm(
    "progressive", "Progressive BAIL",
    (("selection", SelectionConfig), ("bc", BCConfig), ("progressive", ProgressiveConfig)),
    _progressive_on_batch, Policy, cost=5.0, episodes=True,
    reads=("selection.fraction", "selection.augment", "selection.gamma", "selection.horizon",
           *(f"selection.envelope.{k}" for k in ("hidden", "K", "lr", "weight_decay", "out_scale",
                                                 "normalize_states")),
           "bc.hidden", "bc.lr", "bc.normalize_states", "progressive"),
    aliases=ALIASES[:2], small=(("selection.envelope.hidden", ("32", "32")), ("bc.hidden", ("32", "32")))))
