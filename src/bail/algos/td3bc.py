"""TD3+BC (Fujimoto & Gu 2021, *A Minimalist Approach to Offline Reinforcement Learning*), and
``bail-td3bc``: the same with its imitation term on BAIL's selected pairs (BAIL paper §6's second
avenue, "to optimize the policy by modifying the best actions").

TD3+BC is TD3 (Fujimoto et al. 2018) with a behavioural-cloning term in the actor's loss and the
states normalised by the batch's mean and std (as the authors' code, sfujim/TD3_BC, computes
them). Per update, on a minibatch B of N transitions drawn uniformly from the batch:

    critic:  y = r + γ (1 − terminal) min_j Q'_j(s', clip(π'(s') + clip(ε, ±c)·h, low, high)),  ε ~ N(0, σ²)
             L_Q = Σ_j mean_B (Q_j(s, a) − y)²
    actor, every d-th update:
             π = argmax  λ · mean_B Q_1(s, π(s)) − mean_I (π(s) − a)²,   λ = α / mean_B |Q_1(s, π(s))|
             (λ not differentiated; the authors' code: ``lmbda = alpha / Q.abs().mean().detach()``)
    targets, with the actor: θ' ← τ θ + (1 − τ) θ'

h is the action half-range. For ``td3bc`` the imitation minibatch I is B itself (the paper's
(π(s) − a)² on the same pairs). For ``bail-td3bc`` I is a minibatch of N drawn from the pairs
BAIL selects (eq. 4, Algorithm 1 lines 2-7), while the critic and the Q term keep learning from
every transition: the policy imitates the best actions and a critic of the whole batch moves it
towards higher value. α = 0 makes bail-td3bc BC on BAIL's pairs with TD3+BC's networks. The
``bail-critic`` of commit 810c56a, measured in docs/results/beyond at 20 k updates, differed: it
took the Q term on the selected pairs too, BAIL's 400×300 policy, its learning rate and its
minibatch of 100, and no state normalisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.agents.ddpg import actor_apply
from bail.agents.td3 import (
    Critics,
    critic_step,
    delayed_step,
    init_twin_critic,
    smoothed_target,
    smoothing_noise,
    twin_q,
)
from bail.algos.bail import ALIASES, RETURNS, SMALL_ENVELOPE, envelope_cost, fit_for
from bail.algos.registry import Algorithm, register
from bail.config import check_minibatch, check_ranges
from bail.errors import ConfigError
from bail.loop import Program
from bail.memory import to_device
from bail.nets import Params, Policy, init_mlp, obs_stats, to_numpy
from bail.selection.pipeline import SelectionConfig, select_pairs


@dataclass(frozen=True)
class TD3BCConfig:
    """TD3+BC's settings (``[td3bc]``); the paper's Table / appendix values and the authors' code
    (sfujim/TD3_BC) agree on all of them.

    Attributes:
        alpha: α of λ = α / mean |Q|, the paper and the authors' code (2.5)
        hidden: hidden layer sizes of the actor and of each twin critic, authors' code (256-256)
        actor_hidden: the actor's hidden layer sizes where they differ from the critics' (none given:
            those of hidden); ours, for a bail-td3bc with the BAIL paper's 400-300 policy (its
            Table 3) beside TD3+BC's critics
        actor_lr: the actor's learning rate, Adam, authors' code
        critic_lr: the critics' learning rate, Adam, authors' code
        batch_size: N, the minibatch, authors' code (256)
        gamma: discount γ, authors' code
        tau: τ of the soft target updates, authors' code
        policy_noise: σ of the target policy smoothing, × the action half-range, authors' code
        noise_clip: c, the clip of that noise, × the action half-range, authors' code
        policy_delay: d, updates per actor (and target) step, authors' code
        normalize_states: states minus the batch's mean over its std + 1e-3, the paper and the authors' code
        averaged_actor: also evaluate, at every evaluation, and export (``policy_averaged.safetensors``)
            the Polyak average of the actor that the targets keep (τ): a policy that moves less
            between evaluations than the live one; ours, off by default
    """

    alpha: float = 2.5
    hidden: tuple[int, ...] = (256, 256)
    actor_hidden: tuple[int, ...] = ()
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    normalize_states: bool = True
    averaged_actor: bool = False

    def __post_init__(self) -> None:
        check_ranges(self, "td3bc.",
                     positive=("hidden", "actor_hidden", "actor_lr", "critic_lr", "batch_size", "policy_delay"),
                     nonnegative=("alpha", "policy_noise", "noise_clip"), unit=("gamma", "tau"))


class TD3BCState(NamedTuple):
    """Everything an update changes; its leaves are what a run checkpoints."""

    actor: Params
    critic: Critics
    actor_target: Params
    critic_target: Critics
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array  # int32: updates done, for the policy delay


def q_weight(q: jax.Array, alpha: float) -> jax.Array:
    """λ = α / mean |Q|, not differentiated (the authors' code: ``alpha / Q.abs().mean().detach()``)."""
    return jax.lax.stop_gradient(alpha / jnp.mean(jnp.abs(q)))


def actor_loss(actor: Params, critic: Critics, obs: jax.Array, imitate_obs: jax.Array, imitate_act: jax.Array,
               low: jax.Array, high: jax.Array, alpha: float) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
    """−λ · mean Q_1(s, π(s)) over ``obs`` + mean (π(s) − a)² over the imitated pairs (the paper's objective
    as a loss), with (the BC term, mean Q_1)."""
    q = twin_q(critic, obs, actor_apply(actor, obs, low, high))[0]
    bc = jnp.mean((actor_apply(actor, imitate_obs, low, high) - imitate_act) ** 2)
    return -q_weight(q, alpha) * jnp.mean(q) + bc, (bc, jnp.mean(q))


def td3bc_program(observations: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                  next_observations: np.ndarray, terminals: np.ndarray, act_low: np.ndarray, act_high: np.ndarray,
                  config: TD3BCConfig = TD3BCConfig(), imitate: np.ndarray | None = None) -> Program:
    """TD3+BC as a :class:`bail.loop.Program` on device copies of the batch (``terminals``: true
    terminations only; timeouts bootstrap).

    ``imitate`` (a boolean mask of the rows) draws the imitation minibatch from those rows only:
    ``bail-td3bc``. ``run`` is n updates as one ``lax.scan``; its losses are the mean critic loss,
    and the mean BC term and mean Q_1(s, π(s)) of the actor steps taken. ``export`` gives the
    :class:`bail.nets.Policy`, with the state normalisation; with ``config.averaged_actor`` the
    program's ``others`` also export the target actor as ``averaged``.
    """
    check_minibatch(len(observations), config.batch_size, "td3bc.batch_size")
    obs = np.asarray(observations, np.float32)
    mean, std = obs_stats(obs, config.normalize_states)
    x = to_device(((obs - mean) / std).astype(np.float32), np.float32)
    x_next = to_device(((np.asarray(next_observations, np.float32) - mean) / std).astype(np.float32), np.float32)
    a, r = to_device(actions, np.float32), to_device(np.ravel(rewards), np.float32)
    d = to_device(np.ravel(terminals).astype(np.float32), np.float32)
    rows = np.arange(len(obs)) if imitate is None else np.flatnonzero(imitate)
    if len(rows) == 0:
        raise ConfigError("the selection kept no pair to imitate")
    chosen = to_device(rows.astype(np.int32), np.int32)
    low, high = np.asarray(act_low, np.float32), np.asarray(act_high, np.float32)
    lo, hi = jnp.asarray(low), jnp.asarray(high)
    half = (hi - lo) / 2
    actor_tx, critic_tx = optax.adam(config.actor_lr), optax.adam(config.critic_lr)
    obs_dim, act_dim, n_batch = x.shape[1], a.shape[1], config.batch_size
    same_pairs = imitate is None

    def init(key):
        k_actor, k_critic = jax.random.split(key)
        actor = init_mlp(k_actor, [obs_dim, *(config.actor_hidden or config.hidden), act_dim])
        critic = init_twin_critic(k_critic, obs_dim, act_dim, config.hidden)
        return TD3BCState(actor, critic, actor, critic, actor_tx.init(actor), critic_tx.init(critic),
                          jnp.zeros((), jnp.int32))

    def run(state, key, x, x_next, a, r, d, chosen, *, n):
        def actor_step(args):
            state, critic, idx, k = args
            imitated = idx if same_pairs else chosen[jax.random.randint(k, (n_batch,), 0, chosen.shape[0])]
            *moved, _, (bc, q) = delayed_step(
                lambda actor: actor_loss(actor, critic, x[idx], x[imitated], a[imitated], lo, hi, config.alpha),
                state.actor, state.actor_opt, state.actor_target, critic, state.critic_target, actor_tx, config.tau)
            return (*moved, bc, q)

        def no_actor_step(args):
            state, _, _, _ = args
            zero = jnp.zeros((), jnp.float32)
            return state.actor, state.actor_target, state.critic_target, state.actor_opt, zero, zero

        def step(state: TD3BCState, k):
            k_idx, k_noise, k_imitate = jax.random.split(k, 3)
            idx = jax.random.randint(k_idx, (n_batch,), 0, x.shape[0])
            noise = smoothing_noise(k_noise, (n_batch, act_dim), config.policy_noise, config.noise_clip, half)
            y = smoothed_target(state.critic_target, state.actor_target, r[idx], x_next[idx], d[idx], noise,
                                lo, hi, config.gamma)
            critic, critic_opt, c_loss = critic_step(state.critic, state.critic_opt, x[idx], a[idx], y, critic_tx)
            count = state.step + 1
            takes = count % config.policy_delay == 0
            actor, actor_target, critic_target, actor_opt, bc, q = jax.lax.cond(
                takes, actor_step, no_actor_step, (state, critic, idx, k_imitate))
            new = TD3BCState(actor, critic, actor_target, critic_target, actor_opt, critic_opt, count)
            return new, (c_loss, bc, q, takes)

        state, (c, bc, q, took) = jax.lax.scan(step, state, jax.random.split(key, n))
        steps = jnp.maximum(took.sum(), 1)
        return state, {"critic_loss": c.mean(), "bc_loss": bc.sum() / steps, "actor_q": q.sum() / steps}

    def export(state: TD3BCState) -> Policy:
        return Policy(to_numpy(state.actor), mean.astype(np.float32), std.astype(np.float32), low, high)

    def export_averaged(state: TD3BCState) -> Policy:
        return Policy(to_numpy(state.actor_target), mean.astype(np.float32), std.astype(np.float32), low, high)

    return Program(init, run, export, (x, x_next, a, r, d, chosen), ("critic_loss", "bc_loss", "actor_q"),
                   {"averaged": export_averaged} if config.averaged_actor else {})


def _td3bc(config, batch, act_low, act_high, selection) -> Program:
    """TD3+BC (``config.td3bc``) on every transition, imitating the selected pairs when given."""
    return td3bc_program(batch.observations, batch.actions, batch.rewards, batch.next_observations,
                         batch.terminals, act_low, act_high, config.td3bc,
                         None if selection is None else selection.mask)


def _bail_selection(config, batch, progress: bool = False):
    """The pairs BAIL imitates (Algorithm 1 lines 2-7), with the run's [selection] settings."""
    return select_pairs(batch, "border", config.selection, seed=config.seed, progress=progress)


# A TD3+BC update (twin critics, their target and, every other update, the actor; 256-256,
# minibatch 256) took 9.3 ms against a BC update's 1.23 ms (400-300, minibatch 100) on one pinned
# core of this project's machine (bench/peer_costs.py, 2026-12-17); bail-td3bc runs the same update.
SMALL = (("td3bc.hidden", ("32", "32")),)
register(Algorithm("td3bc", "TD3+BC", (("td3bc", TD3BCConfig),), _td3bc, Policy, cost=7.6, small=SMALL))
register(Algorithm("bail-td3bc", "BAIL + TD3+BC critic", (("selection", SelectionConfig), ("td3bc", TD3BCConfig)),
                   _td3bc, Policy, cost=envelope_cost(7.6), select=_bail_selection, envelope=fit_for,
                   reads=("selection.fraction", *RETURNS, "selection.envelope", "td3bc"),
                   select_reads=("selection.fraction", *RETURNS, "selection.envelope"),
                   aliases=ALIASES[:5], small=(*SMALL_ENVELOPE, *SMALL)))
