"""Upper envelope V(s) of the Monte-Carlo returns: eq. (3), Table 2 and appendix B.3 (DESIGN 4.3)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from bail.errors import ConfigError
from bail.memory import aligned_empty, release_freed_memory, to_device
from bail.nets import Params, device_states, init_mlp, mlp, mlp_numpy, to_numpy


VAL_CHUNK = 8192  # rows per validation-loss chunk
VALUE_CHUNK = 8192  # rows per chunk of Envelope.values


@dataclass(frozen=True)
class EnvelopeConfig:
    """The upper envelope's network and fit (eq. (3), Table 2, appendix B.3): ``[selection.envelope]``.

    Attributes:
        hidden: hidden layer sizes of the envelope network, paper Table 2
        K: penalty for V < G, paper Table 2
        lr: learning rate, Adam, paper Table 2
        weight_decay: L2 λ, paper Table 2 (coupled, as PyTorch Adam's weight_decay)
        batch_size: minibatch size; our choice: the paper gives none (the authors' code uses 800)
        holdout: validation fraction for early stopping (§4.1); the fraction is our choice
        max_epochs: most training epochs, authors' code
        patience: epochs without a better validation loss before stopping, authors' code
        out_scale: small-initialised output layer, our choice (not in the paper)
        normalize_states: optional state standardisation (not in the paper)
        clip: clip the envelope at C, appendix B.3
        clip_window: appendix B.3's W on 1 M points; W = min(clip_window, ⌈m/100⌉) is our scaling
    """

    hidden: tuple[int, ...] = (128, 128)
    K: float = 10_000.0
    lr: float = 3e-3
    weight_decay: float = 2e-2
    batch_size: int = 1000
    holdout: float = 0.2
    max_epochs: int = 50
    patience: int = 4
    out_scale: float = 3e-3
    normalize_states: bool = False
    clip: bool = True
    clip_window: int = 10_000


@dataclass
class Envelope:
    """A fitted upper envelope. ``values`` is the unclipped V; ``clip`` is C (None when off)."""

    layers: list[dict[str, np.ndarray]]
    obs_mean: np.ndarray
    obs_std: np.ndarray
    clip: float | None
    config: EnvelopeConfig
    history: list[dict[str, float]]  # per epoch: train and validation loss, wall seconds
    best_epoch: int
    fitted_values: np.ndarray | None = field(default=None, repr=False)  # V(s) of the fit's observations

    def values(self, observations: np.ndarray) -> np.ndarray:
        """Unclipped V(s) as float64, evaluated in chunks of VALUE_CHUNK rows to bound memory."""
        out = np.empty(len(observations), np.float64)
        for i in range(0, len(observations), VALUE_CHUNK):
            chunk = (observations[i:i + VALUE_CHUNK] - self.obs_mean) / self.obs_std
            out[i:i + VALUE_CHUNK] = mlp_numpy(self.layers, chunk)[:, 0]
        return out

    def clipped(self, values: np.ndarray) -> np.ndarray:
        """min(V, C) of already computed values (V itself when clipping is off)."""
        return values if self.clip is None else np.minimum(values, self.clip)

    def clipped_values(self, observations: np.ndarray) -> np.ndarray:
        """min(V(s), C): the values BAIL selects with."""
        return self.clipped(self.values(observations))


def envelope_stats(values: np.ndarray, returns: np.ndarray, clip: float | None) -> dict[str, float | int]:
    """How the envelope sits on the returns, as ``bail envelope`` prints and ``envelope.json`` stores:
    ``fraction_above``, the fraction of points above the unclipped envelope (G > V; eq. (3) with
    a finite K leaves a few); ``mean_gap``, the mean of V − G (how tightly it hugs them); and
    ``nonpositive_values``, the number of points with min(V, C) ≤ 0, where the selection measures
    the gap relative to |V| (``bail.selection.border_score``)."""
    V = np.asarray(values, np.float64)
    G = np.asarray(returns, np.float64)
    clipped = V if clip is None else np.minimum(V, clip)
    return {"fraction_above": float(np.mean(G > V)), "mean_gap": float(np.mean(V - G)),
            "nonpositive_values": int(np.count_nonzero(clipped <= 0))}


def envelope_loss(params: Params, obs: jax.Array, returns: jax.Array, K: float) -> jax.Array:
    """Eq. (3) without the L2 term: mean of ``(V − G)² · (1 if V ≥ G else K)``."""
    v = mlp(params, obs)[:, 0]
    return jnp.mean((v - returns) ** 2 * jnp.where(v >= returns, 1.0, K))


def init_envelope(key: jax.Array, obs_dim: int, cfg: EnvelopeConfig = EnvelopeConfig()) -> Params:
    """Parameters of the envelope network, Table 2: state → 128 → 128 → 1 (ReLU), small-initialised output."""
    return init_mlp(key, [obs_dim, *cfg.hidden, 1], out_scale=cfg.out_scale)


def envelope_optimizer(cfg: EnvelopeConfig = EnvelopeConfig()) -> optax.GradientTransformation:
    """Adam with eq. (3)'s L2 term as coupled weight decay (Table 2, as PyTorch's ``weight_decay``)."""
    return optax.chain(optax.add_decayed_weights(cfg.weight_decay), optax.adam(cfg.lr))


def clip_window(m: int, window: int = 10_000) -> int:
    """W = min(window, ⌈m/100⌉): appendix B.3's 10 000 points, 1 % of its 1 M-point batches, scaled
    to 1 % of smaller batches (our choice: a fixed 10 000 would exceed a small batch)."""
    return max(1, min(window, math.ceil(m / 100)))


def clip_value(values: np.ndarray, returns: np.ndarray, window: int) -> float:
    """Clipping value C of appendix B.3 on plain arrays.

    Appendix B.3, with the points in ascending order of V: "the upper envelope value begins to
    deviate from the Monte Carlo return at state s_i if V(s_j) > G_j for i ≤ j < i + W", and
    C = V(s') for the starting point s' of this deviation. The deviation is the region on the
    right of Figure 1 where V grows past max G: the run of points with V > G that ends at the top
    of the order. It begins just above the highest point with G ≥ V (the envelope's last contact
    with the returns), and C is V there when the run holds at least W points. Otherwise nothing
    deviates and C = max V (nothing is clipped): when the run is shorter than W, and when no
    point has G ≥ V, since an envelope that never meets the returns has no point where it starts
    to leave them.
    """
    v = np.asarray(values, np.float64)
    order = np.argsort(v, kind="stable")
    contacts = np.flatnonzero(v[order] <= np.asarray(returns, np.float64)[order])  # G ≥ V, in the order of V
    if len(contacts) == 0 or len(v) - (contacts[-1] + 1) < window:
        return float(v[order[-1]])
    return float(v[order[contacts[-1] + 1]])


def _split(returns: np.ndarray, holdout: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random train / validation indices (int32); the highest-return sample is always in training."""
    perm = rng.permutation(len(returns)).astype(np.int32)
    n_val = int(holdout * len(returns))
    val, train = perm[:n_val].copy(), perm[n_val:]
    best = int(np.argmax(returns))
    if best in val:
        val[val == best] = train[0]
        train[0] = best
    return train, val


def permutation(key: jax.Array, n: int) -> np.ndarray:
    """``jax.random.permutation(key, n)`` bit for bit, with its sorts done by NumPy.

    JAX shuffles ``arange(n)`` by stable sorts on fresh random 32-bit keys, ⌈3 ln n / ln(2³² − 1)⌉
    times. On 800 k training samples XLA:CPU's two sorts took about 40 % of an envelope epoch
    (``bench/xla_profile.py``); NumPy's stable argsort of the same keys is several times faster.
    """
    x = np.arange(n, dtype=np.int32)
    for _ in range(int(np.ceil(3 * np.log(max(1, n)) / np.log(np.iinfo(np.uint32).max)))):
        key, sub = jax.random.split(key)
        x = x[np.argsort(np.asarray(jax.random.bits(sub, (n,), jnp.uint32)), kind="stable")]
    return x


# Module-level jitted steps with the config static: repeated fits of same-shaped data reuse the
# compiled programs. The data are arguments, not closed-over constants, which XLA would copy.
@partial(jax.jit, static_argnames="cfg")
def _epoch(params: Params, opt_state, batches: jax.Array, x: jax.Array, g: jax.Array,
           cfg: EnvelopeConfig):
    """One pass over the minibatches (rows of ``batches``, indices into x and g) as a lax.scan;
    returns the new parameters and optimiser state and the mean train loss."""
    opt = envelope_optimizer(cfg)

    def step(carry, idx):
        params, opt_state = carry
        loss, grads = jax.value_and_grad(envelope_loss)(params, x[idx], g[idx], cfg.K)
        updates, opt_state = opt.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), loss

    (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), batches)
    return params, opt_state, losses.mean()


@partial(jax.jit, static_argnames="K")
def _val_loss(params: Params, x: jax.Array, g: jax.Array, chunks: jax.Array, weights: jax.Array,
              K: float) -> jax.Array:
    """The loss of eq. (3) over the hold-out rows ``chunks`` (padding weighted 0), chunk by chunk."""
    def chunk(total, xs):
        idx, w = xs
        v = mlp(params, x[idx])[:, 0]
        return total + jnp.sum(w * (v - g[idx]) ** 2 * jnp.where(v >= g[idx], 1.0, K)), None

    total, _ = jax.lax.scan(chunk, jnp.float32(0.0), (chunks, weights))
    return total / weights.sum()


def fit_envelope(observations: np.ndarray, returns: np.ndarray, seed: int = 0, progress: bool = False,
                 config: EnvelopeConfig | None = None, **overrides) -> Envelope:
    """Fit V(s) ≥ G by the K-penalty regression of eq. (3) with early stopping (paper §4.1).

    Returns the Envelope with the parameters of the epoch with the lowest validation loss (a
    restored copy, not the last epoch's), its values on ``observations`` (``fitted_values``) and
    the clipping value C of appendix B.3 computed on all points when ``clip`` is on.
    ``overrides`` replace fields of ``config`` (default EnvelopeConfig()).
    """
    try:
        cfg = replace(config or EnvelopeConfig(), **overrides)
    except TypeError as e:
        raise ConfigError(f"unknown envelope option: {e}") from None
    obs = np.asarray(observations, np.float32)
    G = np.asarray(returns, np.float64)
    if len(obs) != len(G) or len(G) < 2:
        raise ConfigError(f"need at least 2 observations and one return per observation, got {len(obs)} and {len(G)}")
    # One device array of the data (on CPU the batch's own memory, unless standardised);
    # minibatches and validation chunks are gathered from it by index.
    x, mean, std = device_states(obs, cfg.normalize_states)
    g = to_device(G, np.float32)
    rng = np.random.default_rng(seed)
    train_idx, val_idx = _split(G, cfg.holdout, rng)
    if len(val_idx) == 0:
        val_idx = train_idx  # too few points to hold any out: validate on the training set
    bs = min(cfg.batch_size, len(train_idx))
    n_batches = len(train_idx) // bs
    # Validation in fixed chunks (padding weighted 0) bounds the activations' memory.
    n_chunks = math.ceil(len(val_idx) / VAL_CHUNK)
    pad = n_chunks * VAL_CHUNK - len(val_idx)
    val_data = (x, g, to_device(np.r_[val_idx, np.zeros(pad, np.int32)].reshape(n_chunks, -1), np.int32),
                to_device(np.r_[np.ones(len(val_idx)), np.zeros(pad)].reshape(n_chunks, -1), np.float32))

    key = jax.random.PRNGKey(seed)
    key, init_key = jax.random.split(key)
    params = init_envelope(init_key, obs.shape[1], cfg)
    opt_state = envelope_optimizer(cfg).init(params)

    best_params, best_loss, best_epoch, history = params, float(_val_loss(params, *val_data, cfg.K)), 0, []
    bar = tqdm(range(1, cfg.max_epochs + 1), desc="envelope", disable=not progress, leave=False)
    for ep in bar:
        tic = time.perf_counter()
        key, k = jax.random.split(key)
        batches = aligned_empty((n_batches, bs), np.int32)
        np.take(train_idx, permutation(k, len(train_idx))[: n_batches * bs], out=batches.reshape(-1))
        params, opt_state, train_loss = _epoch(params, opt_state, to_device(batches, np.int32), x, g, cfg)
        vl = float(_val_loss(params, *val_data, cfg.K))
        del batches
        release_freed_memory()  # the shuffle's temporaries
        history.append({"epoch": ep, "train_loss": float(train_loss), "val_loss": vl,
                        "seconds": time.perf_counter() - tic})
        bar.set_postfix(val_loss=f"{vl:.4g}")
        if vl < best_loss:
            best_params, best_loss, best_epoch = params, vl, ep
        elif ep - best_epoch >= cfg.patience:
            break
    bar.close()

    envelope = Envelope(to_numpy(best_params), mean, std, None, cfg, history, best_epoch)
    envelope.fitted_values = envelope.values(obs)
    if cfg.clip:
        envelope.clip = clip_value(envelope.fitted_values, G, clip_window(len(G), cfg.clip_window))
    release_freed_memory()  # the fit's device buffers and the clipping pass's sort
    return envelope
