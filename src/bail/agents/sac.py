"""SAC behaviour agent with automatic temperature (Haarnoja et al. 2018, "Soft Actor-Critic
Algorithms and Applications"; the BAIL paper's Ant batches, docs/design.md §4.8).

Single-file in the style of cleanrl / CORL: config, squashed-Gaussian actor, jitted update. The
device replay buffer and checkpoint plumbing are DDPG's (:mod:`bail.agents.ddpg`), the twin
critics TD3's (:mod:`bail.agents.td3`). After each episode ``update(n)`` runs all n updates in ONE
jitted ``lax.fori_loop`` with a traced trip count.

The actor maps s to (mean, log σ) for every action dimension; log σ is clipped to
``[log_std_min, log_std_max]``; an action is ``centre + half-range · tanh(u)`` with
u ~ N(mean, σ²), and its log-density includes the tanh and scaling Jacobians. Acting is NumPy on
exported weights: :meth:`SAC.explore` samples the squashed Gaussian with the collector's NumPy
generator; :meth:`SAC.policy` is the deterministic ``centre + half-range · tanh(mean)``, i.e. the
actor with its last layer cut to the mean columns, a plain :class:`bail.nets.Policy`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.agents.base import OffPolicyAgent, Replay, host_copy
from bail.agents.td3 import Critics, init_twin_critic, twin_critic_loss, twin_q
from bail.nets import Params, init_mlp, mlp, mlp_numpy, soft_update, squash


@dataclass(frozen=True)
class SACConfig:
    """SAC hyper-parameters; defaults are Haarnoja et al. 2018b, Appendix D Table 1 (docs/design.md §4.8)."""

    actor_hidden: tuple[int, ...] = (256, 256)  # Table 1: 2 hidden layers of 256, ReLU
    critic_hidden: tuple[int, ...] = (256, 256)  # Table 1
    actor_lr: float = 3e-4  # Table 1: Adam 3e-4 for every network
    critic_lr: float = 3e-4  # Table 1
    alpha_lr: float = 3e-4  # Table 1 (log α is learned with the same Adam)
    gamma: float = 0.99  # Table 1
    tau: float = 0.005  # Table 1: target smoothing 0.005 (polyak 0.995), target update every step
    batch_size: int = 256  # Table 1
    target_entropy: float | None = None  # Table 1: −dim(A) when None
    init_alpha: float = 1.0  # softlearning and cleanrl: log α starts at 0
    log_std_min: float = -20.0  # softlearning's Gaussian policy clip
    log_std_max: float = 2.0  # softlearning


class SACState(NamedTuple):
    """SAC's training state: actor, twin critics and their targets, log α, Adam states."""

    actor: Params
    critic: Critics
    critic_target: Critics
    log_alpha: jax.Array  # () float32
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState
    key: jax.Array


def log1m_tanh_sq(u: jax.Array) -> jax.Array:
    """log(1 − tanh(u)²) computed as 2 (log 2 − u − softplus(−2u)): exact, and finite where
    tanh(u) rounds to ±1 (the naive form needs an ε there)."""
    return 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))


def gaussian_head(out: jax.Array, config: SACConfig) -> tuple[jax.Array, jax.Array]:
    """Split the actor's output into (mean, clipped log σ), each (batch, act_dim)."""
    mean, log_std = jnp.split(out, 2, axis=-1)
    return mean, jnp.clip(log_std, config.log_std_min, config.log_std_max)


def sample_action(actor: Params, obs: jax.Array, key: jax.Array, low: jax.Array, high: jax.Array,
                  config: SACConfig) -> tuple[jax.Array, jax.Array]:
    """A reparameterised action ``centre + half · tanh(mean + σ ε)``, ε ~ N(0, I), and its
    log-density log π(a|s) of shape (batch,): the Gaussian's, minus Σ log(1 − tanh²(u)) and
    Σ log(half) (the Jacobians of tanh and of the scaling to the bounds)."""
    mean, log_std = gaussian_head(mlp(actor, obs), config)
    eps = jax.random.normal(key, mean.shape)
    u = mean + jnp.exp(log_std) * eps
    log_prob = jnp.sum(-0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi) - log1m_tanh_sq(u), axis=-1)
    return squash(u, low, high), log_prob - jnp.sum(jnp.log((high - low) / 2))


def optimizers(config: SACConfig) -> tuple[optax.GradientTransformation, ...]:
    """(actor, critic, temperature) Adam optimisers."""
    return optax.adam(config.actor_lr), optax.adam(config.critic_lr), optax.adam(config.alpha_lr)


@partial(jax.jit, static_argnames="config", donate_argnums=0)
def update_many(state: SACState, replay: Replay, size: jax.Array, n: jax.Array, low: jax.Array,
                high: jax.Array, *, config: SACConfig) -> tuple[SACState, dict[str, jax.Array]]:
    """``n`` SAC updates (Haarnoja et al. 2018b, Algorithm 1: critics, actor, temperature, then the
    critic targets) on minibatches drawn uniformly with replacement from rows ``[0, size)``; ``n``
    and ``size`` are traced, ``state`` is donated.

    Returns the new state, the mean critic loss (sum of the two critics' mean-squared soft TD
    errors), actor loss E[α log π − min Q], temperature loss −log α · E[log π + H̄], and ``alpha``,
    the temperature after the last update.
    """
    actor_tx, critic_tx, alpha_tx = optimizers(config)
    act_dim = replay.act.shape[1]
    target_entropy = -float(act_dim) if config.target_entropy is None else config.target_entropy

    def one_update(i, carry):
        state, critic_sum, actor_sum, alpha_sum = carry
        key, k_idx, k_next, k_pi = jax.random.split(state.key, 4)
        idx = jax.random.randint(k_idx, (config.batch_size,), 0, size)
        obs, act, rew = replay.obs[idx], replay.act[idx], replay.rew[idx]
        next_obs, done = replay.next_obs[idx], replay.done[idx]
        alpha = jnp.exp(state.log_alpha)

        # Critics: y = r + γ (1 − terminal) (min_j Q'_j(s', a') − α log π(a'|s')), a' ~ π(s').
        next_act, next_log_prob = sample_action(state.actor, next_obs, k_next, low, high, config)
        next_q = jnp.minimum(*twin_q(state.critic_target, next_obs, next_act))
        target = jax.lax.stop_gradient(rew + config.gamma * (1.0 - done) * (next_q - alpha * next_log_prob))

        critic_loss, grads = jax.value_and_grad(twin_critic_loss)(state.critic, obs, act, target)
        updates, critic_opt = critic_tx.update(grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, updates)

        # Actor: minimise E[α log π(ã|s) − min_j Q_j(s, ã)], ã reparameterised, new critics.
        def actor_loss_fn(a):
            new_act, log_prob = sample_action(a, obs, k_pi, low, high, config)
            return jnp.mean(alpha * log_prob - jnp.minimum(*twin_q(critic, obs, new_act))), log_prob

        (actor_loss, log_prob), grads = jax.value_and_grad(actor_loss_fn, has_aux=True)(state.actor)
        updates, actor_opt = actor_tx.update(grads, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, updates)

        # Temperature: α grows while the policy's entropy −log π is below the target H̄.
        excess = jax.lax.stop_gradient(jnp.mean(log_prob) + target_entropy)
        alpha_loss, grad = jax.value_and_grad(lambda la: -la * excess)(state.log_alpha)
        updates, alpha_opt = alpha_tx.update(grad, state.alpha_opt, state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, updates)

        state = SACState(actor, critic, soft_update(state.critic_target, critic, config.tau),
                         log_alpha, actor_opt, critic_opt, alpha_opt, key)
        return state, critic_sum + critic_loss, actor_sum + actor_loss, alpha_sum + alpha_loss

    zero = jnp.zeros((), jnp.float32)
    state, critic_sum, actor_sum, alpha_sum = jax.lax.fori_loop(0, n, one_update, (state, zero, zero, zero))
    denom = jnp.maximum(n, 1).astype(jnp.float32)
    return state, {"critic_loss": critic_sum / denom, "actor_loss": actor_sum / denom,
                   "alpha_loss": alpha_sum / denom, "alpha": jnp.exp(state.log_alpha)}


class SAC(OffPolicyAgent):
    """A SAC agent with its device replay buffer (the :class:`~bail.agents.ddpg.OffPolicyAgent`
    interface shared with DDPG and TD3).

    Behaviour actions are samples of the squashed Gaussian policy (:meth:`explore`); the
    collector's noise σ is ignored, since SAC's exploration is its own learned σ(s).
    """

    name = "sac"
    start_steps = 10_000  # docs/design.md §4.8: the BAIL paper's SAC batches begin with 10 000 random steps
    loss_names = ("critic_loss", "actor_loss", "alpha_loss", "alpha")
    state: SACState

    def __init__(self, obs_dim: int, act_low: np.ndarray, act_high: np.ndarray, capacity: int,
                 seed: int = 0, config: SACConfig = SACConfig(), chunk: int = 1000):
        super().__init__(obs_dim, act_low, act_high, capacity, chunk)
        self.config = config
        k_actor, k_critic, k_train = jax.random.split(jax.random.PRNGKey(seed), 3)
        actor = init_mlp(k_actor, [obs_dim, *config.actor_hidden, 2 * self.act_dim])
        critic = init_twin_critic(k_critic, obs_dim, self.act_dim, config.critic_hidden)
        log_alpha = jnp.asarray(math.log(config.init_alpha), jnp.float32)
        actor_tx, critic_tx, alpha_tx = optimizers(config)
        self.state = SACState(actor, critic, jax.tree.map(jnp.array, critic), log_alpha,
                              actor_tx.init(actor), critic_tx.init(critic), alpha_tx.init(log_alpha),
                              k_train)
        self._export()

    def _export(self) -> None:
        self._actor = host_copy(self.state.actor)  # full actor: mean and log σ columns, for explore
        mean_layers = self._actor[:-1] + [{"w": np.ascontiguousarray(self._actor[-1]["w"][:, :self.act_dim]),
                                           "b": self._actor[-1]["b"][:self.act_dim].copy()}]
        self._policy = self._deterministic_policy(mean_layers)

    def _update_many(self, n: int) -> tuple[SACState, dict[str, jax.Array]]:
        return update_many(self.state, self.replay.data, jnp.int32(self.replay.size), jnp.int32(n),
                           *self._bounds, config=self.config)

    @property
    def alpha(self) -> float:
        """The current temperature α."""
        return float(jnp.exp(self.state.log_alpha))

    def explore(self, obs: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
        """A behaviour action for one observation (or a batch), sampled from the squashed Gaussian
        ``centre + half · tanh(mean + σ ε)`` in NumPy with ε from ``rng`` (one standard normal
        per action dimension). ``noise`` is ignored: SAC explores with its own learned σ(s)."""
        out = mlp_numpy(self._actor, np.asarray(obs, np.float32))
        mean, log_std = out[..., : self.act_dim], out[..., self.act_dim:]
        log_std = np.clip(log_std, self.config.log_std_min, self.config.log_std_max)
        u = mean + np.exp(log_std) * rng.standard_normal(mean.shape)
        return np.clip(squash(u, self.act_low, self.act_high, np), self.act_low, self.act_high).astype(np.float32)
