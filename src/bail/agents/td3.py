"""TD3 behaviour agent (Fujimoto et al. 2018, after the authors' reference code ``TD3.py``; docs/design.md §4.8).

Single-file in the style of cleanrl / CORL: config, twin critics, jitted update. The device replay
buffer, the NumPy acting path and the checkpoint plumbing are DDPG's (:mod:`bail.agents.ddpg`):
after each episode ``update(n)`` runs all n updates in ONE jitted ``lax.fori_loop`` with a traced
trip count, and acting is the NumPy forward pass on exported actor weights.

TD3 = DDPG + clipped double Q-learning (the minimum of two critics in the target), target policy
smoothing (clipped Gaussian noise on the target action) and delayed actor and target updates
(every ``policy_delay``-th critic update, counted across calls so episode lengths do not matter).
The twin critics here are also SAC's.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.agents.base import OffPolicyAgent, Replay, host_copy
from bail.agents.ddpg import actor_apply
from bail.nets import Params, init_mlp, mlp, soft_update


@dataclass(frozen=True)
class TD3Config:
    """TD3 hyper-parameters; defaults are the authors' reference code (Fujimoto's ``TD3.py``/``main.py``)."""

    actor_hidden: tuple[int, ...] = (256, 256)  # TD3.py (the paper's 400-300 became 256-256 in the code)
    critic_hidden: tuple[int, ...] = (256, 256)  # TD3.py: Q(s, a) on the concatenated input
    actor_lr: float = 3e-4  # TD3.py
    critic_lr: float = 3e-4  # TD3.py
    gamma: float = 0.99  # TD3.py: discount
    tau: float = 0.005  # TD3.py
    batch_size: int = 256  # main.py
    policy_noise: float = 0.2  # main.py: target smoothing noise, × the action half-range
    noise_clip: float = 0.5  # main.py: clip of that noise, × the action half-range
    policy_delay: int = 2  # main.py: policy_freq


# --- twin critics (clipped double Q), shared with SAC -------------------------------------------

Critics = tuple[Params, Params]


def init_twin_critic(key: jax.Array, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> Critics:
    """Two independent Q networks ``[s, a] → hidden → 1`` with PyTorch's default init."""
    k1, k2 = jax.random.split(key)
    sizes = [obs_dim + act_dim, *hidden, 1]
    return init_mlp(k1, sizes), init_mlp(k2, sizes)


def twin_q(critics: Critics, obs: jax.Array, act: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(Q1(s, a), Q2(s, a)), each of shape (batch,)."""
    x = jnp.concatenate([obs, act], axis=-1)
    return mlp(critics[0], x)[..., 0], mlp(critics[1], x)[..., 0]


def twin_critic_loss(critic: Critics, obs: jax.Array, act: jax.Array, target: jax.Array) -> jax.Array:
    """Σ_j mean (Q_j(s, a) − y)²: both critics regressed on the same target."""
    q1, q2 = twin_q(critic, obs, act)
    return jnp.mean((q1 - target) ** 2) + jnp.mean((q2 - target) ** 2)


def smoothing_noise(key: jax.Array, shape: tuple[int, ...], sigma: float, clip: float, half: jax.Array) -> jax.Array:
    """Target policy smoothing: clip(ε, ±c) × the action half-range, ε ~ N(0, σ²)."""
    return jnp.clip(sigma * jax.random.normal(key, shape), -clip, clip) * half


def smoothed_target(critic_target: Critics, actor_target: Params, rew: jax.Array, next_obs: jax.Array,
                    done: jax.Array, noise: jax.Array, low: jax.Array, high: jax.Array, gamma: float) -> jax.Array:
    """TD3's critic target y = r + γ (1 − terminal) min_j Q'_j(s', clip(μ'(s') + noise, low, high)),
    not differentiated, for the smoothing ``noise`` of :func:`smoothing_noise`."""
    next_act = jnp.clip(actor_apply(actor_target, next_obs, low, high) + noise, low, high)
    return jax.lax.stop_gradient(rew + gamma * (1.0 - done) * jnp.minimum(*twin_q(critic_target, next_obs, next_act)))


def critic_step(critic: Critics, critic_opt: optax.OptState, obs: jax.Array, act: jax.Array, target: jax.Array,
                critic_tx: optax.GradientTransformation) -> tuple[Critics, optax.OptState, jax.Array]:
    """One optimiser step of the twin critics on :func:`twin_critic_loss` towards the target y:
    (critics, optimiser state, loss). TD3's and TD3+BC's critic update."""
    loss, grads = jax.value_and_grad(twin_critic_loss)(critic, obs, act, target)
    updates, critic_opt = critic_tx.update(grads, critic_opt, critic)
    return optax.apply_updates(critic, updates), critic_opt, loss


def delayed_step(actor_loss, actor: Params, actor_opt: optax.OptState, actor_target: Params, critic: Critics,
                 critic_target: Critics, actor_tx: optax.GradientTransformation, tau: float):
    """TD3's delayed update: one optimiser step of the actor on ``actor_loss(actor) -> (loss, aux)``,
    then both targets move τ towards the live networks. Returns (actor, actor target, critic
    target, actor optimiser state, loss, aux). TD3's actor loss is −Q1(s, μ(s)), TD3+BC's adds
    its imitation term."""
    (loss, aux), grads = jax.value_and_grad(actor_loss, has_aux=True)(actor)
    updates, actor_opt = actor_tx.update(grads, actor_opt, actor)
    actor = optax.apply_updates(actor, updates)
    return (actor, soft_update(actor_target, actor, tau), soft_update(critic_target, critic, tau), actor_opt,
            loss, aux)


# --- TD3 ------------------------------------------------------------------------------------------

class TD3State(NamedTuple):
    """TD3's training state: actor, twin critics, their targets and Adam states."""

    actor: Params
    critic: Critics
    actor_target: Params
    critic_target: Critics
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array  # int32: critic updates done so far, for the policy delay
    key: jax.Array


def optimizers(config: TD3Config) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
    """(actor, critic) Adam optimisers, as in TD3.py."""
    return optax.adam(config.actor_lr), optax.adam(config.critic_lr)


@partial(jax.jit, static_argnames="config", donate_argnums=0)
def update_many(state: TD3State, replay: Replay, size: jax.Array, n: jax.Array, low: jax.Array,
                high: jax.Array, *, config: TD3Config) -> tuple[TD3State, dict[str, jax.Array]]:
    """``n`` TD3 updates (Fujimoto et al. 2018, Algorithm 1) on minibatches drawn uniformly with
    replacement from rows ``[0, size)``; ``n`` and ``size`` are traced, ``state`` is donated.

    As in ``TD3.py``, the update counter is incremented first and the actor and both targets move
    when it is a multiple of ``policy_delay`` (a ``lax.cond``, so skipped steps cost nothing).
    Returns the new state, the mean critic loss (sum of the two critics' mean-squared TD errors)
    and the mean actor loss (−Q1) over the actor updates that happened (NaN if none did).
    """
    actor_tx, critic_tx = optimizers(config)
    half = (high - low) / 2

    def delayed(args):
        actor, critic, actor_target, critic_target, actor_opt, obs = args
        *moved, actor_loss, _ = delayed_step(
            lambda a: (-jnp.mean(twin_q(critic, obs, actor_apply(a, obs, low, high))[0]), ()),
            actor, actor_opt, actor_target, critic, critic_target, actor_tx, config.tau)
        return (*moved, actor_loss)

    def skipped(args):
        actor, _, actor_target, critic_target, actor_opt, _ = args
        return actor, actor_target, critic_target, actor_opt, jnp.zeros((), jnp.float32)

    def one_update(i, carry):
        state, critic_sum, actor_sum, actor_count = carry
        key, k_idx, k_noise = jax.random.split(state.key, 3)
        idx = jax.random.randint(k_idx, (config.batch_size,), 0, size)
        obs, act, rew = replay.obs[idx], replay.act[idx], replay.rew[idx]
        next_obs, done = replay.next_obs[idx], replay.done[idx]

        # Critics: y = r + γ (1 − terminal) min_j Q'_j(s', clip(μ'(s') + clip(ε, ±c))), ε ~ N(0, σ²).
        noise = smoothing_noise(k_noise, act.shape, config.policy_noise, config.noise_clip, half)
        target = smoothed_target(state.critic_target, state.actor_target, rew, next_obs, done, noise, low, high,
                                 config.gamma)

        critic, critic_opt, critic_loss = critic_step(state.critic, state.critic_opt, obs, act, target, critic_tx)

        step = state.step + 1
        do_actor = step % config.policy_delay == 0
        actor, actor_target, critic_target, actor_opt, actor_loss = jax.lax.cond(
            do_actor, delayed, skipped,
            (state.actor, critic, state.actor_target, state.critic_target, state.actor_opt, obs))
        state = TD3State(actor, critic, actor_target, critic_target, actor_opt, critic_opt, step, key)
        return state, critic_sum + critic_loss, actor_sum + actor_loss, actor_count + do_actor

    zero = jnp.zeros((), jnp.float32)
    state, critic_sum, actor_sum, actor_count = jax.lax.fori_loop(
        0, n, one_update, (state, zero, zero, jnp.zeros((), jnp.int32)))
    actor_loss = jnp.where(actor_count > 0, actor_sum / jnp.maximum(actor_count, 1), jnp.nan)
    return state, {"critic_loss": critic_sum / jnp.maximum(n, 1).astype(jnp.float32),
                   "actor_loss": actor_loss}


class TD3(OffPolicyAgent):
    """A TD3 agent with its device replay buffer (the :class:`~bail.agents.ddpg.OffPolicyAgent`
    interface shared with DDPG).

    Behaviour actions are ``act(obs)`` plus the collector's Gaussian noise σ, clipped to the bounds
    (TD3's own default is σ = 0.1; the collector's ``--noise`` is what is used).
    """

    name = "td3"
    start_steps = 25_000  # main.py: start_timesteps 25e3 uniformly random steps
    loss_names = ("critic_loss", "actor_loss")
    state: TD3State

    def __init__(self, obs_dim: int, act_low: np.ndarray, act_high: np.ndarray, capacity: int,
                 seed: int = 0, config: TD3Config = TD3Config(), chunk: int = 1000):
        super().__init__(obs_dim, act_low, act_high, capacity, chunk)
        self.config = config
        k_actor, k_critic, k_train = jax.random.split(jax.random.PRNGKey(seed), 3)
        actor = init_mlp(k_actor, [obs_dim, *config.actor_hidden, self.act_dim])
        critic = init_twin_critic(k_critic, obs_dim, self.act_dim, config.critic_hidden)
        actor_tx, critic_tx = optimizers(config)
        copy = lambda p: jax.tree.map(jnp.array, p)  # targets start equal, as distinct buffers
        self.state = TD3State(actor, critic, copy(actor), copy(critic), actor_tx.init(actor),
                              critic_tx.init(critic), jnp.zeros((), jnp.int32), k_train)
        self._export()

    def _export(self) -> None:
        self._policy = self._deterministic_policy(host_copy(self.state.actor))

    def _update_many(self, n: int) -> tuple[TD3State, dict[str, jax.Array]]:
        return update_many(self.state, self.replay.data, jnp.int32(self.replay.size), jnp.int32(n),
                           *self._bounds, config=self.config)
