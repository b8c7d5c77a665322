"""IQL: Implicit Q-Learning (Kostrikov, Nair & Levine 2022, *Offline Reinforcement Learning with
Implicit Q-Learning*), following the authors' code (ikostrikov/implicit_q_learning).

IQL never queries Q at an action the batch does not hold. Per update, on a minibatch of N
transitions, in the order of the authors' ``learner.py``:

    value:          L_V = mean L_2^τ(min_j Q'_j(s, a) − V(s)),   L_2^τ(u) = |τ − 1(u < 0)| u²
    actor (advantage-weighted regression):
                     L_π = −mean min(exp(β (min_j Q'_j(s, a) − V(s))), 100) · log π(a | s)
    critic:         L_Q = mean Σ_j (r + γ (1 − terminal) V(s') − Q_j(s, a))²
    target:          θ' ← τ_t θ + (1 − τ_t) θ'

with the V just updated in the actor's and the critic's steps, and Q' the target critics. The
policy is a Gaussian with mean tanh(mlp(s)) scaled to the action bounds and a state-independent
log σ clipped to [−5, 2] (the authors' ``NormalTanhPolicy`` without its tanh-squashed
distribution); it acts with its mean. For the locomotion tasks the authors scale the rewards by
1000 / (the best − the worst episode return of the batch) before training.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.agents.td3 import Critics, init_twin_critic, twin_critic_loss, twin_q
from bail.algos.registry import Algorithm, register
from bail.config import check_minibatch, check_ranges
from bail.data import Batch
from bail.errors import ConfigError
from bail.loop import Program
from bail.memory import to_device
from bail.nets import Params, Policy, init_mlp, mlp, soft_update, squash, to_numpy


@dataclass(frozen=True)
class IQLConfig:
    """IQL's settings (``[iql]``): the paper's locomotion values (its appendix) and the authors'
    ``configs/mujoco_config.py`` and ``learner.py``.

    Attributes:
        expectile: τ of the expectile loss, paper (locomotion) and authors' code (0.7)
        temperature: β, the inverse temperature of the advantage weights, paper and authors' code (3.0)
        max_weight: the advantage weights exp(β·A) are clipped at this, authors' code (100)
        hidden: hidden layer sizes of the actor, each twin critic and the value network, authors' code
        actor_lr: the actor's learning rate, Adam, authors' code
        critic_lr: the critics' learning rate, Adam, authors' code
        value_lr: the value network's learning rate, Adam, authors' code
        cosine_schedule: the actor's learning rate decays to 0 by a cosine over the run's updates,
            authors' code (opt_decay_schedule = "cosine", over max_steps); a run with it cannot be
            extended by --resume --updates N (its first updates ran on the shorter cosine)
        batch_size: N, the minibatch, authors' code (256)
        gamma: discount γ, authors' code
        tau: τ_t of the target critics' soft update, authors' code (0.005)
        log_std_min: lower clip of the policy's log σ, authors' code (-5)
        log_std_max: upper clip of the policy's log σ, authors' code (2)
        reward_scale: rewards × 1000 / (best − worst episode return), the authors' code for the
            locomotion tasks
    """

    expectile: float = 0.7
    temperature: float = 3.0
    max_weight: float = 100.0
    hidden: tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    value_lr: float = 3e-4
    cosine_schedule: bool = True
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    reward_scale: bool = True

    def __post_init__(self) -> None:
        check_ranges(self, "iql.", positive=("hidden", "actor_lr", "critic_lr", "value_lr", "batch_size",
                                             "max_weight"),
                     nonnegative=("temperature",), unit=("expectile", "gamma", "tau"))
        if not self.log_std_min < self.log_std_max:
            raise ConfigError(f"iql.log_std_min must be below log_std_max, got {self.log_std_min} and "
                              f"{self.log_std_max}")


class IQLState(NamedTuple):
    """Everything an update changes; its leaves are what a run checkpoints."""

    actor: Params
    log_std: jax.Array  # (act_dim,), state-independent
    critic: Critics
    critic_target: Critics
    value: Params
    actor_opt: Any
    critic_opt: Any
    value_opt: Any


def expectile_loss(diff: jax.Array, expectile: float) -> jax.Array:
    """L_2^τ(u) = |τ − 1(u < 0)| u², elementwise (the authors' ``critic.loss``: weight τ where u > 0)."""
    return jnp.where(diff > 0, expectile, 1 - expectile) * diff**2


def advantage_weights(q: jax.Array, v: jax.Array, temperature: float, max_weight: float) -> jax.Array:
    """min(exp(β (Q − V)), max_weight): AWR's weights, clipped as in the authors' ``actor.update``."""
    return jnp.minimum(jnp.exp((q - v) * temperature), max_weight)


def gaussian_log_prob(actions: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """log N(a; μ, diag σ²), summed over the action dimensions."""
    return jnp.sum(-0.5 * ((actions - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * math.log(2 * math.pi), -1)


def reward_scale(batch: Batch) -> float:
    """1000 / (the best − the worst undiscounted episode return): the authors' locomotion scaling
    (1.0 for a batch whose episodes all return the same)."""
    _, returns = batch.episode_returns()
    spread = float(returns.max() - returns.min()) if len(returns) else 0.0
    return 1000.0 / spread if spread > 0 else 1.0


def iql_program(observations: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_observations: np.ndarray,
                terminals: np.ndarray, act_low: np.ndarray, act_high: np.ndarray, updates: int,
                config: IQLConfig = IQLConfig()) -> Program:
    """IQL as a :class:`bail.loop.Program` on device copies of the batch (``rewards`` already
    scaled; ``terminals`` true terminations only). ``updates`` is the run's length, the horizon
    of the actor's cosine schedule. ``run`` is n updates as one ``lax.scan``; its losses are the
    means of the value, actor and critic losses and of the advantage weights. ``export`` gives the
    :class:`bail.nets.Policy` acting with the Gaussian's mean.
    """
    check_minibatch(len(observations), config.batch_size, "iql.batch_size")
    x, x_next = to_device(observations, np.float32), to_device(next_observations, np.float32)
    a, r = to_device(actions, np.float32), to_device(np.ravel(rewards), np.float32)
    d = to_device(np.ravel(terminals).astype(np.float32), np.float32)
    low, high = np.asarray(act_low, np.float32), np.asarray(act_high, np.float32)
    lo, hi = jnp.asarray(low), jnp.asarray(high)
    obs_dim, act_dim, n_batch = x.shape[1], a.shape[1], config.batch_size
    actor_lr = optax.cosine_decay_schedule(config.actor_lr, updates) if config.cosine_schedule else config.actor_lr
    actor_tx = optax.adam(actor_lr)
    critic_tx, value_tx = optax.adam(config.critic_lr), optax.adam(config.value_lr)

    def init(key):
        k_actor, k_critic, k_value = jax.random.split(key, 3)
        actor = init_mlp(k_actor, [obs_dim, *config.hidden, act_dim])
        log_std = jnp.zeros(act_dim, jnp.float32)
        critic = init_twin_critic(k_critic, obs_dim, act_dim, config.hidden)
        value = init_mlp(k_value, [obs_dim, *config.hidden, 1])
        return IQLState(actor, log_std, critic, critic, value, actor_tx.init((actor, log_std)),
                        critic_tx.init(critic), value_tx.init(value))

    def run(state, key, x, x_next, a, r, d, *, n):
        def step(state: IQLState, k):
            idx = jax.random.randint(k, (n_batch,), 0, x.shape[0])
            s, act, rew, s2, done = x[idx], a[idx], r[idx], x_next[idx], d[idx]
            q = jnp.minimum(*twin_q(state.critic_target, s, act))

            def value_loss(value):
                return jnp.mean(expectile_loss(q - mlp(value, s)[:, 0], config.expectile))
            v_loss, grads = jax.value_and_grad(value_loss)(state.value)
            upd, value_opt = value_tx.update(grads, state.value_opt, state.value)
            value = optax.apply_updates(state.value, upd)

            weights = advantage_weights(q, mlp(value, s)[:, 0], config.temperature, config.max_weight)

            def actor_loss(params):
                actor, log_std = params
                mean = squash(mlp(actor, s), lo, hi)
                log_std = jnp.clip(log_std, config.log_std_min, config.log_std_max)
                return -jnp.mean(weights * gaussian_log_prob(act, mean, log_std))
            a_loss, grads = jax.value_and_grad(actor_loss)((state.actor, state.log_std))
            upd, actor_opt = actor_tx.update(grads, state.actor_opt, (state.actor, state.log_std))
            actor, log_std = optax.apply_updates((state.actor, state.log_std), upd)

            y = jax.lax.stop_gradient(rew + config.gamma * (1 - done) * mlp(value, s2)[:, 0])
            c_loss, grads = jax.value_and_grad(twin_critic_loss)(state.critic, s, act, y)
            upd, critic_opt = critic_tx.update(grads, state.critic_opt, state.critic)
            critic = optax.apply_updates(state.critic, upd)
            new = IQLState(actor, log_std, critic, soft_update(state.critic_target, critic, config.tau), value,
                           actor_opt, critic_opt, value_opt)
            return new, (v_loss, a_loss, c_loss, weights.mean())

        state, (v, pi, c, w) = jax.lax.scan(step, state, jax.random.split(key, n))
        return state, {"value_loss": v.mean(), "actor_loss": pi.mean(), "critic_loss": c.mean(),
                       "mean_weight": w.mean()}

    def export(state: IQLState) -> Policy:
        return Policy(to_numpy(state.actor), np.zeros(obs_dim, np.float32), np.ones(obs_dim, np.float32), low, high)

    return Program(init, run, export, (x, x_next, a, r, d), ("value_loss", "actor_loss", "critic_loss",
                                                             "mean_weight"))


def _iql(config, batch: Batch, act_low, act_high, selection) -> Program:
    """IQL (``config.iql``) on every transition, its rewards scaled as the authors' code does."""
    scale = reward_scale(batch) if config.iql.reward_scale else 1.0
    return iql_program(batch.observations, batch.actions, batch.rewards * np.float32(scale),
                       batch.next_observations, batch.terminals, act_low, act_high, config.updates, config.iql)


# An IQL update (twin critics, the value network and the actor, 256-256, minibatch 256, no target
# actor) took 11.7 ms against a BC update's 1.23 ms (400-300, minibatch 100) on one pinned core of
# this project's machine (bench/peer_costs.py, 2026-12-17).
def _horizon(config) -> str | None:
    return ("the actor's cosine learning-rate schedule spans the run's own updates (runs started with "
            "--iql.no-cosine-schedule extend)" if config.iql.cosine_schedule else None)


register(Algorithm("iql", "IQL", (("iql", IQLConfig),), _iql, Policy, cost=9.5, horizon=_horizon,
                   small=(("iql.hidden", ("32", "32")),)))
