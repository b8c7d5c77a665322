"""DDPG behaviour agent (Lillicrap et al. 2016, as used for the BAIL paper's batches, docs/design.md §4.8).

Single-file in the style of cleanrl / CORL: config, networks, device replay buffer, jitted update.

Performance layout (docs/design.md §3):
- the replay buffer lives on the device, preallocated; an episode is written with one jitted,
  donated ``dynamic_update_slice`` (no copy of the whole buffer per episode);
- after each episode, ``update(n)`` runs all n updates in ONE jitted call, a ``lax.fori_loop`` with
  a traced trip count, so a new episode length never recompiles;
- acting uses the NumPy forward pass on exported actor weights (:class:`bail.nets.Policy`),
  refreshed after each ``update``, never one JAX call per environment step.

The buffer, :func:`soft_update` and :class:`OffPolicyAgent` (the plumbing every behaviour agent
shares) are reused by the SAC and TD3 agents next to this file.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.nets import Params, Policy, init_mlp, mlp, to_numpy


@dataclass(frozen=True)
class DDPGConfig:
    """DDPG hyper-parameters; defaults are the BAIL paper's DDPG batches (docs/design.md §4.8)."""

    actor_hidden: tuple[int, int] = (400, 300)  # Lillicrap et al. 2016 §7, BAIL §5
    critic_hidden: tuple[int, int] = (400, 300)  # action joins at the 2nd layer, Lillicrap §7
    actor_lr: float = 1e-4  # Lillicrap §7
    critic_lr: float = 1e-3  # Lillicrap §7
    critic_weight_decay: float = 1e-2  # Lillicrap §7: L2 1e-2 on Q, PyTorch Adam coupled decay
    gamma: float = 0.99  # Lillicrap §7
    tau: float = 0.005  # docs/design.md §4.8 (Fujimoto et al.'s DDPG code; the paper used 0.001)
    batch_size: int = 100  # docs/design.md §4.8 (Fujimoto et al.'s DDPG code; the paper used 64)
    out_init: float = 3e-3  # Lillicrap §7: final layers uniform(±3e-3)


class Replay(NamedTuple):
    """Device arrays of ``capacity + chunk`` rows; rows ``[0, size)`` hold transitions in order."""

    obs: jax.Array  # (n, obs_dim) float32
    act: jax.Array  # (n, act_dim) float32
    rew: jax.Array  # (n,) float32
    next_obs: jax.Array  # (n, obs_dim) float32
    done: jax.Array  # (n,) float32: 1 for a true termination (no bootstrap), 0 for a timeout


@partial(jax.jit, donate_argnums=0)
def _write_chunk(replay: Replay, chunk: Replay, start: jax.Array) -> Replay:
    """Returns ``replay`` with ``chunk`` written at row ``start``, in place (the input is donated)."""
    return jax.tree.map(lambda buf, new: jax.lax.dynamic_update_slice_in_dim(buf, new, start, 0),
                        replay, chunk)


class ReplayBuffer:
    """Preallocated device replay buffer filled episode by episode (never wraps).

    Episodes are written in pieces of ``chunk`` rows, zero-padded to exactly ``chunk`` so the
    jitted writer compiles once. ``chunk`` rows of padding beyond ``capacity`` guarantee a write at
    ``size ≤ capacity`` never clamps (``dynamic_update_slice`` would silently shift it). Padding
    rows lie at ``≥ size`` and are overwritten by the next episode; sampling only sees ``[0, size)``.
    Agents other than DDPG (SAC, TD3) can share it.
    """

    def __init__(self, obs_dim: int, act_dim: int, capacity: int, chunk: int = 1000):
        self.capacity, self.chunk, self.size = int(capacity), int(chunk), 0
        n = self.capacity + self.chunk
        self.data = Replay(jnp.zeros((n, obs_dim), jnp.float32), jnp.zeros((n, act_dim), jnp.float32),
                           jnp.zeros((n,), jnp.float32), jnp.zeros((n, obs_dim), jnp.float32),
                           jnp.zeros((n,), jnp.float32))

    def add(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray) -> None:
        """Appends the transitions (typically one episode) in order; raises if full."""
        m = len(rew)
        if self.size + m > self.capacity:
            raise ValueError(f"replay buffer full: {self.size} + {m} > capacity {self.capacity}")
        host = (obs, act, rew, next_obs, terminated)
        for lo in range(0, m, self.chunk):
            hi = min(lo + self.chunk, m)
            pieces = []
            for arr, buf in zip(host, self.data):
                piece = np.zeros((self.chunk,) + buf.shape[1:], np.float32)
                piece[: hi - lo] = np.asarray(arr[lo:hi], np.float32).reshape((hi - lo,) + buf.shape[1:])
                pieces.append(jnp.asarray(piece))
            self.data = _write_chunk(self.data, Replay(*pieces), jnp.int32(self.size))
            self.size += hi - lo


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
                out_init: float) -> Params:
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
    return (high + low) / 2 + (high - low) / 2 * jnp.tanh(mlp(actor, obs))


def soft_update(target: Params, online: Params, tau: float) -> Params:
    """Polyak averaging: returns ``(1 − τ)·target + τ·online``, leaf by leaf."""
    return jax.tree.map(lambda t, o: (1 - tau) * t + tau * o, target, online)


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


def host_copy(params: Params) -> list[dict[str, np.ndarray]]:
    """NumPy copies of the parameters, for acting. Copies, not views: a zero-copy view of a device
    buffer would block donating the training state to the next update."""
    return [{k: v.copy() for k, v in layer.items()} for layer in to_numpy(params)]


def gaussian_explore(action: np.ndarray, rng: np.random.Generator, noise: float, low: np.ndarray,
                     high: np.ndarray) -> np.ndarray:
    """``action + N(0, noise²)`` per dimension, clipped to the bounds, as float32 (docs/design.md §4.8).

    σ is in action units (not scaled by the half-range). No random number is drawn when ``noise``
    is 0, so the generator's stream is the same as for a noiseless run.
    """
    eps = rng.normal(0.0, noise, size=low.shape[0]) if noise > 0 else 0.0
    return np.clip(action + eps, low, high).astype(np.float32)


class OffPolicyAgent(ABC):
    """What DDPG, SAC and TD3 share: the device replay buffer, running a subclass's jitted
    ``update_many``, checkpoint arrays and NumPy acting on exported weights.

    A subclass sets ``name``, ``start_steps`` (its uniform-random steps before acting),
    ``loss_names``, builds ``self.state`` (a pytree of device arrays), and implements
    ``_export`` (refresh ``self._policy`` and any other host copies from ``self.state``) and
    ``_update_many(n)`` (returns the new state and a dict of mean losses).
    """

    name: str
    start_steps: int
    loss_names: tuple[str, ...]
    state: NamedTuple
    _policy: Policy

    def __init__(self, obs_dim: int, act_low: np.ndarray, act_high: np.ndarray, capacity: int,
                 chunk: int):
        self.obs_dim = int(obs_dim)
        self.act_low = np.asarray(act_low, np.float32)
        self.act_high = np.asarray(act_high, np.float32)
        self.act_dim = self.act_low.shape[0]
        self.replay = ReplayBuffer(obs_dim, self.act_dim, capacity, chunk)
        self._bounds = (jnp.asarray(self.act_low), jnp.asarray(self.act_high))

    @abstractmethod
    def _export(self) -> None:
        """Refresh ``self._policy`` (and any other host copy used for acting) from ``self.state``."""

    @abstractmethod
    def _update_many(self, n: int) -> tuple[NamedTuple, dict[str, jax.Array]]:
        """Run ``n`` updates on ``self.replay``; returns the new state and the mean losses."""

    def _deterministic_policy(self, layers: list[dict[str, np.ndarray]]) -> Policy:
        """A :class:`bail.nets.Policy` on raw observations (no standardisation) and these layers."""
        return Policy(layers, np.zeros(self.obs_dim, np.float32), np.ones(self.obs_dim, np.float32),
                      self.act_low.copy(), self.act_high.copy())

    def add_episode(self, obs: np.ndarray, act: np.ndarray, rew: np.ndarray, next_obs: np.ndarray,
                    terminated: np.ndarray) -> None:
        """Stores transitions in the device replay buffer; ``terminated`` stops bootstrapping."""
        self.replay.add(obs, act, rew, next_obs, terminated)

    def update(self, n: int) -> dict[str, float]:
        """Runs ``n`` updates in one jitted call and refreshes the exported acting policy.

        Returns the agent's mean losses over the ``n`` updates (all NaN when ``n`` is 0).
        """
        if n <= 0:
            return {k: float("nan") for k in self.loss_names}
        if self.replay.size == 0:
            raise ValueError(f"cannot update {self.name.upper()} on an empty replay buffer")
        self.state, losses = self._update_many(n)
        self._export()
        return {k: float(v) for k, v in losses.items()}

    def state_arrays(self) -> list[np.ndarray]:
        """Host copies of every array of the training state (networks, targets, optimisers, key),
        for checkpoints; the replay buffer is not included (the collector re-adds it)."""
        return [np.array(leaf) for leaf in jax.tree.leaves(self.state)]

    def load_state_arrays(self, arrays: list[np.ndarray]) -> None:
        """Restore the training state saved by :meth:`state_arrays` (sizes must match)."""
        leaves, treedef = jax.tree.flatten(self.state)
        if [np.size(a) for a in arrays] != [leaf.size for leaf in leaves]:
            raise ValueError("saved agent state does not match this agent's networks")
        self.state = jax.tree.unflatten(treedef, [jnp.asarray(a, leaf.dtype).reshape(leaf.shape)
                                                  for a, leaf in zip(arrays, leaves)])
        self._export()

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action for one observation (or a batch), computed in NumPy."""
        return self._policy(obs)

    def explore(self, obs: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
        """The behaviour action for one observation: ``act(obs)`` plus N(0, noise²), clipped to the
        bounds (:func:`gaussian_explore`), drawn from the collector's generator ``rng``."""
        return gaussian_explore(self.act(obs), rng, noise, self.act_low, self.act_high)

    def policy(self) -> Policy:
        """The current deterministic actor as a NumPy :class:`bail.nets.Policy` (a snapshot)."""
        return self._policy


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
