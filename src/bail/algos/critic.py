"""BAIL with a critic: the best actions, modified by a learned Q (paper §6, second avenue).

The paper's §6 proposes to "optimize the policy by modifying the best actions". Here the policy
starts from BAIL's imitation of the selected pairs (eq. 4) and is pulled towards higher values of
a critic trained on the whole batch, as TD3+BC (Fujimoto & Gu 2021) does with every pair:

    critic  (every update, a minibatch of all m transitions, TD3's target):
        y = r + γ (1 − terminal) min_j Q'_j(s', clip(π'(s') + clip(ε, ±c)·h, low, high)),  ε ~ N(0, σ²)
        L_Q = Σ_j mean (Q_j(s, a) − y)²
    actor   (every ``policy_delay``-th update, a minibatch of the selected pairs only):
        L_π = −λ · mean Q_1(s, π(s)) + mean ‖π(s) − a‖²,   λ = α / mean |Q_1(s, π(s))|  (not differentiated)
    targets (with the actor): θ' ← τ θ + (1 − τ) θ'

h is the action half-range. With α = 0 the actor loss is BAIL's BC loss on the selected pairs.
An update is one critic step; the actor takes one step every ``policy_delay`` updates. The
policy network, its learning rate, its minibatch size and the state standardisation are BAIL's
(``[bc]``); the critic's settings are ``[critic]``: TD3's reference code for the networks and
target, TD3+BC's α = 2.5. None of these values is from the BAIL paper.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.agents.ddpg import actor_apply, soft_update
from bail.agents.td3 import Critics, init_twin_critic, smoothed_target, smoothing_noise, twin_critic_loss, twin_q
from bail.config import check_ranges
from bail.imitation import BCConfig
from bail.loop import Program
from bail.memory import to_device
from bail.nets import Params, Policy, device_states, init_mlp, to_numpy


@dataclass(frozen=True)
class CriticConfig:
    """The critic of ``--algo bail-critic`` (``[critic]``; paper §6, second avenue).

    Attributes:
        alpha: α of the actor loss, TD3+BC's (Fujimoto & Gu 2021) 2.5; 0: BAIL's imitation alone
        hidden: hidden layer sizes of each twin critic, TD3's reference code
        lr: the critics' learning rate, Adam, TD3's reference code
        batch_size: the critics' minibatch of all transitions, TD3's reference code
        gamma: discount γ of the critics' target, TD3's reference code
        tau: τ of the soft target updates, TD3's reference code
        policy_noise: σ of the target policy smoothing, × the action half-range, TD3's reference code
        noise_clip: c, the clip of that noise, × the action half-range, TD3's reference code
        policy_delay: updates per actor (and target) step, TD3's reference code
    """

    alpha: float = 2.5
    hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2

    def __post_init__(self) -> None:
        check_ranges(self, "critic.", positive=("hidden", "lr", "batch_size", "policy_delay"),
                     nonnegative=("alpha", "policy_noise", "noise_clip"), unit=("gamma", "tau"))


class CriticState(NamedTuple):
    """Everything an update changes; its leaves are what a run checkpoints."""

    actor: Params
    critic: Critics
    actor_target: Params
    critic_target: Critics
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array  # int32: updates done, for the policy delay


def actor_loss(actor: Params, critic: Critics, obs: jax.Array, act: jax.Array, low: jax.Array, high: jax.Array,
               alpha: float) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
    """L_π of the module docstring, with (its BC term mean ‖π(s) − a‖² over the action entries,
    mean Q_1(s, π(s)))."""
    pi = actor_apply(actor, obs, low, high)
    q = twin_q(critic, obs, pi)[0]
    lmbda = jax.lax.stop_gradient(alpha / jnp.maximum(jnp.mean(jnp.abs(q)), 1e-6))
    bc = jnp.mean((pi - act) ** 2)
    return -lmbda * jnp.mean(q) + bc, (bc, jnp.mean(q))


def critic_program(observations: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                   next_observations: np.ndarray, terminals: np.ndarray, mask: np.ndarray, act_low: np.ndarray,
                   act_high: np.ndarray, config: CriticConfig = CriticConfig(), bc: BCConfig = BCConfig()) -> Program:
    """BAIL with a critic as a :class:`bail.loop.Program` on device copies of the whole batch.

    ``mask`` marks the selected pairs (BAIL's eq. 4), the only ones the actor imitates; the critic
    learns from every transition. ``run`` is n updates as one ``lax.scan``; its losses are the mean
    critic loss, and the mean BC term and Q_1(s, π(s)) of the actor steps taken. ``export`` gives the
    :class:`bail.nets.Policy`.
    """
    x, mean, std = device_states(observations, bc.normalize_states)
    x_next = to_device(((np.asarray(next_observations, np.float32) - mean) / std).astype(np.float32), np.float32)
    a = to_device(actions, np.float32)
    r = to_device(rewards, np.float32)
    d = to_device(np.asarray(terminals, np.float32), np.float32)
    selected = to_device(np.flatnonzero(mask).astype(np.int32), np.int32)
    low, high = jnp.asarray(act_low, jnp.float32), jnp.asarray(act_high, jnp.float32)
    half = (high - low) / 2
    actor_tx, critic_tx = optax.adam(bc.lr), optax.adam(config.lr)
    obs_dim, act_dim = x.shape[1], a.shape[1]

    def init(key):
        k_actor, k_critic = jax.random.split(key)
        actor = init_mlp(k_actor, [obs_dim, *bc.hidden, act_dim])
        critic = init_twin_critic(k_critic, obs_dim, act_dim, config.hidden)
        return CriticState(actor, critic, actor, critic, actor_tx.init(actor), critic_tx.init(critic),
                           jnp.zeros((), jnp.int32))

    def run(state, key, x, x_next, a, r, d, selected, *, n):
        def actor_step(args):
            state, critic, k = args
            idx = selected[jax.random.randint(k, (bc.batch_size,), 0, selected.shape[0])]
            (_, (bc_term, q_term)), grads = jax.value_and_grad(actor_loss, has_aux=True)(
                state.actor, critic, x[idx], a[idx], low, high, config.alpha)
            upd, actor_opt = actor_tx.update(grads, state.actor_opt, state.actor)
            actor = optax.apply_updates(state.actor, upd)
            return (actor, soft_update(state.actor_target, actor, config.tau),
                    soft_update(state.critic_target, critic, config.tau), actor_opt, bc_term, q_term)

        def no_actor_step(args):
            state, _, _ = args
            zero = jnp.zeros((), jnp.float32)
            return state.actor, state.actor_target, state.critic_target, state.actor_opt, zero, zero

        def step(state, k):
            k_idx, k_noise, k_actor = jax.random.split(k, 3)
            idx = jax.random.randint(k_idx, (config.batch_size,), 0, x.shape[0])
            noise = smoothing_noise(k_noise, (config.batch_size, act_dim), config.policy_noise, config.noise_clip,
                                    half)
            y = smoothed_target(state.critic_target, state.actor_target, r[idx], x_next[idx], d[idx], noise, low,
                                high, config.gamma)
            c_loss, grads = jax.value_and_grad(twin_critic_loss)(state.critic, x[idx], a[idx], y)
            upd, critic_opt = critic_tx.update(grads, state.critic_opt, state.critic)
            critic = optax.apply_updates(state.critic, upd)
            count = state.step + 1
            takes = count % config.policy_delay == 0
            actor, actor_target, critic_tgt, actor_opt, bc_term, q_term = jax.lax.cond(
                takes, actor_step, no_actor_step, (state, critic, k_actor))
            new = CriticState(actor, critic, actor_target, critic_tgt, actor_opt, critic_opt, count)
            return new, (c_loss, bc_term, q_term, takes)

        state, (c_loss, bc_term, q_term, takes) = jax.lax.scan(step, state, jax.random.split(key, n))
        steps = jnp.maximum(takes.sum(), 1).astype(jnp.float32)
        return state, {"critic_loss": c_loss.mean(), "bc_loss": bc_term.sum() / steps,
                       "actor_q": q_term.sum() / steps}

    def export(state):
        return Policy(to_numpy(state.actor), mean, std, np.asarray(act_low, np.float32),
                      np.asarray(act_high, np.float32))

    return Program(init, run, export, (x, x_next, a, r, d, selected), ("critic_loss", "bc_loss", "actor_q"))
