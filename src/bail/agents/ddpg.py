"""DDPG behaviour agent (Lillicrap et al. 2016, as used for the BAIL paper's batches, docs/design.md §4.8).

Single-file in the style of cleanrl / CORL: config, networks, device replay buffer, jitted update.

Performance layout (docs/design.md §3):
- the replay buffer lives on the device, preallocated; an episode is written with one jitted,
  donated ``dynamic_update_slice`` (no copy of the whole buffer per episode);
- after each episode, ``update(n)`` runs all n updates in ONE jitted call, a ``lax.fori_loop`` with
  a traced trip count, so a new episode length never recompiles;
- acting uses the NumPy forward pass on exported actor weights (:class:`bail.nets.Policy`),
  refreshed after each ``update``, never one JAX call per environment step.

The plumbing every behaviour agent shares (the buffer, :class:`OffPolicyAgent`) is
``bail.agents.base``.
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
from bail.nets import Params, init_mlp, mlp, soft_update, squash


@dataclass(frozen=True)
class DDPGConfig:
    """DDPG hyper-parameters; defaults are the BAIL paper's DDPG batches (docs/design.md §4.8)."""

    actor_hidden: tuple[int, int] = (400, 300)  # Lillicrap et al. 2016 §7
    critic_hidden: tuple[int, int] = (400, 300)  # action joins at the 2nd layer, Lillicrap §7
    actor_lr: float = 1e-4  # Lillicrap §7
    critic_lr: float = 1e-3  # Lillicrap §7
    critic_weight_decay: float = 1e-2  # Lillicrap §7: L2 1e-2 on Q, PyTorch Adam coupled decay
    gamma: float = 0.99  # Lillicrap §7
    tau: float = 0.005  # docs/design.md §4.8 (Fujimoto et al.'s DDPG code; the paper used 0.001)
    batch_size: int = 100  # docs/design.md §4.8 (Fujimoto et al.'s DDPG code; the paper used 64)
    out_init: float | None = 3e-3  # Lillicrap §7: final layers uniform(±3e-3); None: PyTorch's default


class DDPGState(NamedTuple):
    """DDPG's training state: networks, targets and Adam states (the arrays a collection checkpoints)."""

    actor: Params
    critic: Params
    actor_target: Params
    critic_target: Params
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    key: jax.Array


def init_critic(key: jax.Array, obs_dim: int, act_dim: int, hidden: tuple[int, int],
                out_init: float | None) -> Params:
    """Critic layers: state → h1, [h1, action] → h2 → 1 (action joined at the second layer)."""
    k1, k2 = jax.random.split(key)
    return init_mlp(k1, [obs_dim, hidden[0]]) + init_mlp(k2, [hidden[0] + act_dim, hidden[1], 1],
                                                         out_scale=out_init)


def critic_apply(critic: Params, obs: jax.Array, act: jax.Array) -> jax.Array:
    """Q(s, a) of shape (batch,): ReLU(s W1 + b1) concatenated with a, then a 2-layer ReLU MLP."""
    h = jax.nn.relu(obs @ critic[0]["w"] + critic[0]["b"])
    return mlp(critic[1:], jnp.concatenate([h, act], axis=-1))[..., 0]


def actor_apply(actor: Params, obs: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """μ(s) = centre + half-range · tanh(mlp(s)): the same map as :class:`bail.nets.Policy`."""
    return squash(mlp(actor, obs), low, high)


def optimizers(config: DDPGConfig) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
    """(actor, critic) optimisers. PyTorch's ``Adam(weight_decay=λ)`` adds λ·θ to the gradient
    before the moment estimates (coupled L2), which is ``add_decayed_weights`` before ``adam``."""
    critic_tx = optax.chain(optax.add_decayed_weights(config.critic_weight_decay),
                            optax.adam(config.critic_lr))
    return optax.adam(config.actor_lr), critic_tx


@partial(jax.jit, static_argnames="config", donate_argnums=0)
def update_many(state: DDPGState, replay: Replay, size: jax.Array, n: jax.Array, low: jax.Array,
                high: jax.Array, *, config: DDPGConfig) -> tuple[DDPGState, dict[str, jax.Array]]:
    """``n`` DDPG updates (Lillicrap et al. 2016, Algorithm 1) on minibatches drawn uniformly with
    replacement from rows ``[0, size)``. ``n`` and ``size`` are traced (a ``fori_loop`` with a
    dynamic trip count), so any episode length and buffer fill reuse one compiled program, shared
    by all agents with the same config and shapes; ``state`` is donated.

    Returns the new state and the mean critic (TD mean-squared error) and actor (−Q) losses.
    """
    actor_tx, critic_tx = optimizers(config)

    def one_update(i, carry):
        state, critic_sum, actor_sum = carry
        key, k_idx = jax.random.split(state.key)
        idx = jax.random.randint(k_idx, (config.batch_size,), 0, size)
        obs, act, rew = replay.obs[idx], replay.act[idx], replay.rew[idx]
        next_obs, done = replay.next_obs[idx], replay.done[idx]

        # Critic: y = r + γ (1 − terminal) Q'(s', μ'(s')), no bootstrap only on true terminations.
        next_q = critic_apply(state.critic_target, next_obs,
                              actor_apply(state.actor_target, next_obs, low, high))
        target = jax.lax.stop_gradient(rew + config.gamma * (1.0 - done) * next_q)
        critic_loss, grads = jax.value_and_grad(
            lambda c: jnp.mean((critic_apply(c, obs, act) - target) ** 2))(state.critic)
        updates, critic_opt = critic_tx.update(grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, updates)

        # Actor: maximise Q(s, μ(s)) under the freshly updated critic.
        actor_loss, grads = jax.value_and_grad(
            lambda a: -jnp.mean(critic_apply(critic, obs, actor_apply(a, obs, low, high))))(state.actor)
        updates, actor_opt = actor_tx.update(grads, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, updates)

        state = DDPGState(actor, critic, soft_update(state.actor_target, actor, config.tau),
                          soft_update(state.critic_target, critic, config.tau),
                          actor_opt, critic_opt, key)
        return state, critic_sum + critic_loss, actor_sum + actor_loss

    zero = jnp.zeros((), jnp.float32)
    state, critic_sum, actor_sum = jax.lax.fori_loop(0, n, one_update, (state, zero, zero))
    denom = jnp.maximum(n, 1).astype(jnp.float32)
    return state, {"critic_loss": critic_sum / denom, "actor_loss": actor_sum / denom}


class DDPG(OffPolicyAgent):
    """A DDPG agent with its device replay buffer (the :class:`OffPolicyAgent` interface).

    Behaviour actions are ``act(obs)`` plus the collector's Gaussian noise σ (docs/design.md §4.8).
    """

    name = "ddpg"
    start_steps = 1000  # docs/design.md §4.8: 1 000 uniformly random steps first
    loss_names = ("critic_loss", "actor_loss")
    state: DDPGState

    def __init__(self, obs_dim: int, act_low: np.ndarray, act_high: np.ndarray, capacity: int,
                 seed: int = 0, config: DDPGConfig = DDPGConfig(), chunk: int = 1000):
        super().__init__(obs_dim, act_low, act_high, capacity, chunk)
        self.config = config
        k_actor, k_critic, k_train = jax.random.split(jax.random.PRNGKey(seed), 3)
        actor = init_mlp(k_actor, [obs_dim, *config.actor_hidden, self.act_dim], out_scale=config.out_init)
        critic = init_critic(k_critic, obs_dim, self.act_dim, config.critic_hidden, config.out_init)
        actor_tx, critic_tx = optimizers(config)
        copy = lambda p: jax.tree.map(jnp.array, p)  # targets start equal, as distinct buffers
        self.state = DDPGState(actor, critic, copy(actor), copy(critic), actor_tx.init(actor),
                               critic_tx.init(critic), k_train)
        self._export()

    def _export(self) -> None:
        self._policy = self._deterministic_policy(host_copy(self.state.actor))

    def _update_many(self, n: int) -> tuple[DDPGState, dict[str, jax.Array]]:
        return update_many(self.state, self.replay.data, jnp.int32(self.replay.size), jnp.int32(n),
                           *self._bounds, config=self.config)
