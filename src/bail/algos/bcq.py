"""BCQ: batch-constrained deep Q-learning (Fujimoto, Meger, Precup 2019, Algorithm 1; the BAIL
paper cites its 2018 preprint as Fujimoto et al. 2018a; docs/design.md §4.7).

The BAIL paper's main baseline, following the authors' continuous-control code (sfujim/BCQ,
``continuous_BCQ/BCQ.py``): a conditional VAE G_ω models the batch's actions, a perturbation model
ξ_φ moves its samples by at most Φ·max_action, and twin critics with a soft clipped double-Q
target value them. For asymmetric bounds max_action is the half-range and actions are clipped to
[low, high].

Performance layout: besides docs/design.md §3's (one jitted ``lax.scan`` per stretch of
iterations, NumPy roll-outs: :class:`BCQPolicy`), the twin critics are one network with stacked
parameters under ``vmap`` (one batched matmul per layer for both), and the critic target (10
candidates per next state, most of an iteration's FLOPs) is computed outside every gradient.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.algos.bcq_policy import BCQPolicy
from bail.algos.registry import Algorithm, register
from bail.config import check_ranges
from bail.errors import ConfigError
from bail.loop import Program
from bail.memory import to_device
from bail.nets import (
    Params,
    init_mlp,
    mlp,
    soft_update,
    squash,
    to_numpy,
)


@dataclass(frozen=True)
class BCQConfig:
    """BCQ hyper-parameters (``[bcq]``); the defaults are the authors' code (sfujim/BCQ,
    continuous_BCQ) and docs/design.md §4.7.

    Attributes:
        vae_hidden: hidden layer sizes of the VAE's encoder and decoder, authors' code; docs/design.md §4.7
        latent_dim: VAE latent size; None: 2·|A|, authors' code
        log_std_min: log σ clamp "for numerical stability", authors' code
        log_std_max: upper log σ clamp, authors' code
        latent_clip: sampled z ~ N(0, 1) clipped to ±0.5, authors' code (VAE.decode)
        kl_weight: VAE loss = reconstruction + 0.5·KL, authors' code; docs/design.md §4.7
        actor_hidden: hidden layer sizes of the perturbation model, authors' code; docs/design.md §4.7
        critic_hidden: hidden layer sizes of each twin critic, authors' code; docs/design.md §4.7
        phi: Φ, perturbation range in units of max_action, authors' code; docs/design.md §4.7
        lmbda: λ of the soft clipped double-Q target, authors' code; docs/design.md §4.7
        target_candidates: n per next state in the target, authors' code; docs/design.md §4.7
        select_candidates: n per state at selection, docs/design.md §4.7 (the authors' code later: 100)
        gamma: discount γ, authors' code; docs/design.md §4.7
        tau: τ of the soft target updates, authors' code; docs/design.md §4.7
        batch_size: minibatch size, authors' code; docs/design.md §4.7
        vae_lr: VAE learning rate, Adam default, authors' code; docs/design.md §4.7
        actor_lr: perturbation model learning rate, authors' code; docs/design.md §4.7
        critic_lr: critics' learning rate, authors' code; docs/design.md §4.7
    """

    vae_hidden: tuple[int, ...] = (750, 750)
    latent_dim: int | None = None
    log_std_min: float = -4.0
    log_std_max: float = 15.0
    latent_clip: float = 0.5
    kl_weight: float = 0.5
    actor_hidden: tuple[int, ...] = (400, 300)
    critic_hidden: tuple[int, ...] = (400, 300)
    phi: float = 0.05
    lmbda: float = 0.75
    target_candidates: int = 10
    select_candidates: int = 10
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 100
    vae_lr: float = 1e-3
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3

    def __post_init__(self) -> None:
        check_ranges(self, "bcq.", nonnegative=("phi", "kl_weight"), unit=("lmbda", "gamma", "tau"),
                     positive=("vae_hidden", "latent_dim", "latent_clip", "actor_hidden", "critic_hidden",
                               "target_candidates", "select_candidates", "batch_size", "vae_lr", "actor_lr",
                               "critic_lr"))
        if not self.log_std_min < self.log_std_max:
            raise ConfigError(f"bcq.log_std_min must be below log_std_max, got {self.log_std_min} and "
                              f"{self.log_std_max}")


class BCQState(NamedTuple):
    """BCQ's training state: VAE, perturbation model, twin critics, their targets and Adam states."""

    vae: dict[str, Params]  # {"encoder": (s, a) → (μ, log σ), "decoder": (s, z) → a}
    actor: Params  # perturbation model ξ_φ
    critic: Params  # twin critics Q_θ1, Q_θ2, parameters stacked on a leading axis of size 2
    actor_target: Params
    critic_target: Params
    vae_opt: optax.OptState
    actor_opt: optax.OptState
    critic_opt: optax.OptState


# --- networks (JAX) ------------------------------------------------------------------------------

def decode(decoder: Params, obs: jax.Array, z: jax.Array, low: jax.Array, high: jax.Array) -> jax.Array:
    """G_ω(s, z): the decoder's action, tanh scaled to [low, high]."""
    return squash(mlp(decoder, jnp.concatenate([obs, z], -1)), low, high)


def perturb(actor: Params, obs: jax.Array, act: jax.Array, low: jax.Array, high: jax.Array,
            phi: float) -> jax.Array:
    """a + ξ_φ(s, a, Φ) clipped to [low, high], where ξ = Φ·half-range·tanh(mlp(s, a)) so the
    perturbation never exceeds Φ·max_action."""
    xi = phi * (high - low) / 2 * jnp.tanh(mlp(actor, jnp.concatenate([obs, act], -1)))
    return jnp.clip(act + xi, low, high)


def twin_q(critic: Params, obs: jax.Array, act: jax.Array) -> jax.Array:
    """(Q_θ1(s, a), Q_θ2(s, a)) stacked on a leading axis of size 2, both in one batched pass."""
    return jax.vmap(mlp, in_axes=(0, None))(critic, jnp.concatenate([obs, act], -1))[..., 0]


def first_critic(critic: Params) -> Params:
    """Q_θ1's parameters out of the stacked twin critics."""
    return jax.tree.map(lambda p: p[0], critic)


def clipped_normal(key: jax.Array, shape: tuple[int, ...], clip: float) -> jax.Array:
    """z ~ N(0, 1) clipped to ±clip: the decoder's input when sampling from the VAE."""
    return jnp.clip(jax.random.normal(key, shape), -clip, clip)


# --- losses and target (Algorithm 1) ---------------------------------------------------------------

def vae_loss(vae: dict[str, Params], obs: jax.Array, act: jax.Array, eps: jax.Array, low: jax.Array,
             high: jax.Array, config: BCQConfig) -> jax.Array:
    """Reconstruction MSE + kl_weight·KL(N(μ, σ) ‖ N(0, 1)), with z = μ + σ·eps (reparametrised).

    Both terms are means over all elements, as in the authors' code; log σ is clamped to
    [log_std_min, log_std_max].
    """
    mean, log_std = jnp.split(mlp(vae["encoder"], jnp.concatenate([obs, act], -1)), 2, axis=-1)
    log_std = jnp.clip(log_std, config.log_std_min, config.log_std_max)
    std = jnp.exp(log_std)
    recon = decode(vae["decoder"], obs, mean + std * eps, low, high)
    kl = -0.5 * jnp.mean(1 + 2 * log_std - mean**2 - std**2)
    return jnp.mean((recon - act) ** 2) + config.kl_weight * kl


def critic_target(decoder: Params, actor_target: Params, critic_target: Params, next_obs: jax.Array,
                  rewards: jax.Array, terminals: jax.Array, z: jax.Array, low: jax.Array, high: jax.Array,
                  config: BCQConfig) -> jax.Array:
    """y = r + γ(1 − terminal)·max_i [λ·min_j Q'_j(s', a_i) + (1 − λ)·max_j Q'_j(s', a_i)], Algorithm 1.

    The candidates are a_i = ξ_φ'(s', G_ω(s', z_i)) for the latents ``z`` of shape
    (batch, n, latent), n per next state. Returns y of shape (batch,), without gradient.
    """
    s = jnp.broadcast_to(next_obs[:, None, :], z.shape[:2] + next_obs.shape[1:])
    candidates = perturb(actor_target, s, decode(decoder, s, z, low, high), low, high, config.phi)
    q = twin_q(critic_target, s, candidates)  # (2, batch, n)
    soft = config.lmbda * q.min(0) + (1 - config.lmbda) * q.max(0)
    return jax.lax.stop_gradient(rewards + config.gamma * (1 - terminals) * soft.max(-1))


def critic_loss(critic: Params, obs: jax.Array, act: jax.Array, y: jax.Array) -> jax.Array:
    """Σ_j mean (y − Q_θj(s, a))²: the sum of both critics' MSEs, as in the authors' code."""
    return jnp.sum(jnp.mean((twin_q(critic, obs, act) - y) ** 2, axis=-1))


def actor_loss(actor: Params, critic: Params, obs: jax.Array, sampled: jax.Array, low: jax.Array,
               high: jax.Array, phi: float) -> jax.Array:
    """−mean Q_θ1(s, ξ_φ(s, a)) for VAE samples a: the deterministic policy gradient objective."""
    act = perturb(actor, obs, sampled, low, high, phi)
    return -jnp.mean(mlp(first_critic(critic), jnp.concatenate([obs, act], -1)))


# --- program -----------------------------------------------------------------------------------

def bcq_program(observations: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                next_observations: np.ndarray, terminals: np.ndarray, act_low: np.ndarray,
                act_high: np.ndarray, config: BCQConfig = BCQConfig(), seed: int = 0) -> Program:
    """BCQ as a :class:`bail.loop.Program` on device copies of the batch.

    ``run`` is n iterations of Algorithm 1 on minibatches drawn uniformly with replacement, as one
    ``lax.scan``; its losses are the means of the critic, actor and VAE losses. ``terminals`` are
    true terminations only (timeouts bootstrap). ``export`` gives a :class:`BCQPolicy` whose latent
    generator is seeded with ``seed``, so every exported policy acts the same on the same calls.
    """
    if len(observations) < config.batch_size:
        raise ConfigError(f"{len(observations)} transitions, fewer than a minibatch of {config.batch_size} "
                          "(bcq.batch_size): a smaller minibatch, or more data")
    data = tuple(to_device(a, np.float32) for a in (observations, actions, np.ravel(rewards),
                                                    next_observations, np.ravel(terminals)))
    obs_dim, act_dim = data[0].shape[1], data[1].shape[1]
    latent = config.latent_dim or 2 * act_dim
    low, high = np.asarray(act_low, np.float32), np.asarray(act_high, np.float32)
    lo, hi = jnp.asarray(low), jnp.asarray(high)
    vae_tx, actor_tx, critic_tx = (optax.adam(config.vae_lr), optax.adam(config.actor_lr),
                                   optax.adam(config.critic_lr))
    batch, n_target, clip = config.batch_size, config.target_candidates, config.latent_clip

    def init(key):
        k_enc, k_dec, k_actor, k_q1, k_q2 = jax.random.split(key, 5)
        vae = {"encoder": init_mlp(k_enc, [obs_dim + act_dim, *config.vae_hidden, 2 * latent]),
               "decoder": init_mlp(k_dec, [obs_dim + latent, *config.vae_hidden, act_dim])}
        actor = init_mlp(k_actor, [obs_dim + act_dim, *config.actor_hidden, act_dim])
        sizes = [obs_dim + act_dim, *config.critic_hidden, 1]
        critic = jax.tree.map(lambda a, b: jnp.stack([a, b]), init_mlp(k_q1, sizes), init_mlp(k_q2, sizes))
        copy = lambda p: jax.tree.map(jnp.array, p)  # targets start equal, as distinct arrays
        return BCQState(vae, actor, critic, copy(actor), copy(critic), vae_tx.init(vae),
                        actor_tx.init(actor), critic_tx.init(critic))

    def run(state, key, obs, act, rew, next_obs, term, n):
        def step(state: BCQState, k):
            k_idx, k_eps, k_next, k_sample = jax.random.split(k, 4)
            # Sample a minibatch of N transitions (s, a, r, s') from the batch.
            idx = jax.random.randint(k_idx, (batch,), 0, obs.shape[0])
            s, a, r, s2, d = obs[idx], act[idx], rew[idx], next_obs[idx], term[idx]

            # ω ← argmin Σ (a − ã)² + λ·KL, ã = G_ω(s, z), z = μ + σ·ε.
            eps = jax.random.normal(k_eps, (batch, latent))
            v_loss, grads = jax.value_and_grad(vae_loss)(state.vae, s, a, eps, lo, hi, config)
            updates, vae_opt = vae_tx.update(grads, state.vae_opt, state.vae)
            vae = optax.apply_updates(state.vae, updates)

            # n actions per next state from the updated G_ω, perturbed by ξ_φ'; y from Q_θ'1, Q_θ'2.
            z = clipped_normal(k_next, (batch, n_target, latent), clip)
            y = critic_target(vae["decoder"], state.actor_target, state.critic_target, s2, r, d, z,
                              lo, hi, config)

            # θ ← argmin Σ_j Σ (y − Q_θj(s, a))².
            c_loss, grads = jax.value_and_grad(critic_loss)(state.critic, s, a, y)
            updates, critic_opt = critic_tx.update(grads, state.critic_opt, state.critic)
            critic = optax.apply_updates(state.critic, updates)

            # φ ← argmax Σ Q_θ1(s, ξ_φ(s, a)), a ~ G_ω(s), under the updated critic.
            sampled = decode(vae["decoder"], s, clipped_normal(k_sample, (batch, latent), clip), lo, hi)
            a_loss, grads = jax.value_and_grad(actor_loss)(state.actor, critic, s, sampled, lo, hi,
                                                           config.phi)
            updates, actor_opt = actor_tx.update(grads, state.actor_opt, state.actor)
            actor = optax.apply_updates(state.actor, updates)

            # θ' ← τθ + (1 − τ)θ', φ' ← τφ + (1 − τ)φ'.
            state = BCQState(vae, actor, critic, soft_update(state.actor_target, actor, config.tau),
                             soft_update(state.critic_target, critic, config.tau),
                             vae_opt, actor_opt, critic_opt)
            return state, (c_loss, a_loss, v_loss)

        state, (c, a, v) = jax.lax.scan(step, state, jax.random.split(key, n))
        return state, {"critic_loss": c.mean(), "actor_loss": a.mean(), "vae_loss": v.mean()}

    def export(state: BCQState) -> BCQPolicy:
        return BCQPolicy(to_numpy(state.vae["decoder"]), to_numpy(state.actor),
                         to_numpy(first_critic(state.critic)), low, high, config.phi, clip,
                         config.select_candidates, seed)

    return Program(init, run, export, data, ("critic_loss", "actor_loss", "vae_loss"))


def _bcq_on_batch(config, batch, act_low: np.ndarray, act_high: np.ndarray, selection: None) -> Program:
    """BCQ (``config.bcq``) on every transition of ``batch``."""
    return bcq_program(batch.observations, batch.actions, batch.rewards, batch.next_observations,
                       batch.terminals, act_low, act_high, config.bcq, seed=config.seed)


# One BCQ iteration (VAE, 10 target candidates per next state, twin critics, actor) costs about
# 30 ms on one core, a BC update about 0.8 ms plus the envelope fit and evaluations.
register(Algorithm("bcq", "BCQ", (("bcq", BCQConfig),), _bcq_on_batch, BCQPolicy, cost=20.0,
                   small=tuple((f"bcq.{net}_hidden", ("32", "32")) for net in ("vae", "actor", "critic"))))
