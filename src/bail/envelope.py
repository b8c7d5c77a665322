"""Upper envelope V(s) of the Monte-Carlo returns: eq. (3), Table 2 and appendix B.3 (docs/design.md §4.3)."""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from bail import __version__, cache
from bail.config import check_ranges
from bail.errors import BailError, ConfigError
from bail.host import host
from bail.memory import aligned_empty, release_freed_memory, to_device
from bail.nets import Params, device_states, flatten_params, init_mlp, mlp, mlp_numpy, to_numpy, unflatten_params
from bail.seeds import envelope_streams

VAL_CHUNK = 8192  # rows per validation-loss chunk
VALUE_CHUNK = 8192  # rows per chunk of Envelope.values
ENSEMBLE_RULES = ("mean", "min", "best")


@dataclass(frozen=True)
class EnvelopeConfig:
    """The upper envelope's network and fit (eq. (3), Table 2, appendix B.3): ``[selection.envelope]``.

    What is whose. The paper: the K-penalty loss of eq. (3), "early-stopping regularization" (§4.1;
    no schedule given) and Table 2's network, Adam, learning rate, λ and K. The authors' code
    (lanyavik/BAIL, ``bail_training.py``, ``train_upper_envelope``): minibatch 800 (1 000 updates
    an epoch on 800 k training points), 50 epochs and a patience of 4 epochs; but its early
    stopping never acts (``best_parameters = upper_envelope.state_dict()`` holds references to the
    live weights, so reloading them is a no-op), all 50 epochs run and the last epoch's network is
    returned. Ours: minibatch 1 000, the budget and patience counted in Adam updates — at most
    40 000, stopping after 3 200 without a better validation loss, validating every 800 — and the
    parameters of the best check returned, as early stopping means. On 1 M points (800 updates an
    epoch at our minibatch) that is 50 epochs with a patience of 4; counted in epochs, a 20 k-point
    batch (16 updates an epoch) would stop after ~50 updates on a transient minimum of the
    validation loss, far above the returns. See :func:`fit_schedule`.

    Attributes:
        hidden: hidden layer sizes of the envelope network, paper Table 2
        K: penalty for V < G, paper Table 2
        lr: learning rate, Adam, paper Table 2
        weight_decay: L2 λ, paper Table 2 (coupled, as PyTorch Adam's weight_decay in the authors' code)
        batch_size: minibatch size; our choice: the paper gives none (the authors' code uses 800)
        holdout: validation fraction for early stopping (§4.1); 0.2, the authors' code's 80/20 split
        max_updates: at most this many updates; ours: 50 epochs (the authors' code's count) × 800
            updates an epoch at 1 M points and minibatch 1000
        patience_updates: stop after this many updates without a better validation loss; ours:
            4 epochs (the authors' code's count, which never acts there) × 800 at 1 M points
        val_every: updates between validation checks, rounded down to whole epochs (at least one
            epoch): once an epoch at 1 M points, as in the authors' code; our choice
        max_epochs: set (or set patience) to count in epochs as the authors' code's arguments do (default
            there 50), validating every epoch, at any size (ablation)
        patience: epochs without a better validation loss, with max_epochs (default 4)
        out_scale: small-initialised output layer, our choice (not in the paper)
        normalize_states: optional state standardisation (not in the paper)
        clip: clip the envelope at C, appendix B.3
        ensemble: N envelopes fitted together from different initialisations and hold-out splits
            and combined by ensemble_rule (paper §6, first avenue); 1 = the paper's single envelope
        ensemble_rule: how N > 1 envelopes combine: mean | min (pointwise) | best (the member with
            the lowest validation loss: §6's "heuristic to pick the upper envelope"); our choice
        clip_window: appendix B.3's W on 1 M points; W = min(clip_window, ⌈m/100⌉) is our scaling
    """

    hidden: tuple[int, ...] = (128, 128)
    K: float = 10_000.0
    lr: float = 3e-3
    weight_decay: float = 2e-2
    batch_size: int = 1000
    holdout: float = 0.2
    max_updates: int = 40_000
    patience_updates: int = 3_200
    val_every: int = 800
    max_epochs: int | None = None
    patience: int | None = None
    out_scale: float = 3e-3
    normalize_states: bool = False
    clip: bool = True
    ensemble: int = 1
    ensemble_rule: str = "mean"
    clip_window: int = 10_000

    def __post_init__(self) -> None:
        check_ranges(self, "selection.envelope.", nonnegative=("weight_decay",),
                     positive=("hidden", "K", "lr", "batch_size", "max_updates", "patience_updates", "val_every",
                               "max_epochs", "patience", "out_scale", "ensemble", "clip_window"))
        if not 0 < self.holdout < 1:
            raise ConfigError(f"selection.envelope.holdout must be in (0, 1), got {self.holdout}")
        if self.ensemble_rule not in ENSEMBLE_RULES:
            raise ConfigError(f"unknown ensemble rule {self.ensemble_rule!r}; choose from {', '.join(ENSEMBLE_RULES)}")


class _Clipped:
    """min(V, C) for envelopes with ``values`` and ``clip``."""

    clip: float | None

    def values(self, observations: np.ndarray) -> np.ndarray:
        """Unclipped V(s) (each subclass's own)."""
        raise NotImplementedError

    def clipped(self, values: np.ndarray) -> np.ndarray:
        """min(V, C) of already computed values (V itself when clipping is off)."""
        return values if self.clip is None else np.minimum(values, self.clip)

    def clipped_values(self, observations: np.ndarray) -> np.ndarray:
        """min(V(s), C): the values BAIL selects with."""
        return self.clipped(self.values(observations))


@dataclass
class Envelope(_Clipped):
    """A fitted upper envelope. ``values`` is the unclipped V; ``clip`` is C (None when off)."""

    layers: list[dict[str, np.ndarray]]
    obs_mean: np.ndarray
    obs_std: np.ndarray
    clip: float | None
    history: list[dict[str, float]]  # per validation check: epochs and updates done, mean train
    # loss since the last check, validation loss, wall seconds
    best_epoch: int  # epochs done at the check with the lowest validation loss (0: the initial network)
    best_update: int  # updates done at that check
    val_loss: float  # the lowest validation loss (that of the returned parameters)
    fitted_values: np.ndarray | None = field(default=None, repr=False)  # V(s) of the fit's observations

    def values(self, observations: np.ndarray) -> np.ndarray:
        """Unclipped V(s) as float64, evaluated in chunks of VALUE_CHUNK rows to bound memory."""
        out = np.empty(len(observations), np.float64)
        for i in range(0, len(observations), VALUE_CHUNK):
            chunk = (observations[i:i + VALUE_CHUNK] - self.obs_mean) / self.obs_std
            out[i:i + VALUE_CHUNK] = mlp_numpy(self.layers, chunk)[:, 0]
        return out

    def summary(self) -> dict:
        """Where the fit stopped, as ``envelope.json`` stores it."""
        return {"best_epoch": self.best_epoch, "best_update": self.best_update, "val_loss": self.val_loss,
                "history": self.history}


def combine(values: np.ndarray, rule: str, val_losses) -> np.ndarray:
    """The ensemble's V from its members' V (rows of ``values``, shape (N, m)) by ``rule``:
    ``mean`` (pointwise), ``min`` (pointwise: the lowest of the members, the tightest of them
    where every member lies above a point) or ``best`` (the member with the lowest validation
    loss, the first on ties)."""
    if rule == "mean":
        return values.mean(axis=0)
    if rule == "min":
        return values.min(axis=0)
    if rule == "best":
        return values[int(np.argmin(val_losses))]
    raise ConfigError(f"unknown ensemble rule {rule!r}; choose from {', '.join(ENSEMBLE_RULES)}")


@dataclass
class EnvelopeEnsemble(_Clipped):
    """N fitted envelopes (paper §6, first avenue) combined by ``rule`` (:func:`combine`);
    ``values`` is the combined, unclipped V and ``clip`` the C of appendix B.3 computed on it."""

    members: list[Envelope]
    rule: str
    clip: float | None
    fitted_values: np.ndarray | None = field(default=None, repr=False)  # combined V of the fit's observations

    def _best(self) -> int:
        """The member with the lowest validation loss (the first on ties)."""
        return int(np.argmin([m.val_loss for m in self.members]))

    @property
    def chosen(self) -> int | None:
        """The member the ``best`` rule takes (lowest validation loss); None for the other rules."""
        return self._best() if self.rule == "best" else None

    def values(self, observations: np.ndarray) -> np.ndarray:
        """The combined (unclipped) V(s) of the members by the ensemble's rule, as float64."""
        if self.rule == "best":
            return self.members[self._best()].values(observations)
        return combine(np.stack([m.values(observations) for m in self.members]), self.rule, None)

    def summary(self) -> dict:
        """The ensemble's size, rule, chosen member and each member's fit summary (for envelope.json)."""
        return {"ensemble": len(self.members), "ensemble_rule": self.rule, "chosen_member": self.chosen,
                "members": [m.summary() for m in self.members]}


def envelope_stats(values: np.ndarray, returns: np.ndarray, clip: float | None) -> dict[str, float | int]:
    """How the envelope sits on the returns, as ``bail envelope`` prints and ``envelope.json`` stores:
    ``fraction_above``, the fraction of points above the unclipped envelope (G > V; eq. (3) with
    a finite K leaves a few), and ``fraction_at_or_below`` = 1 − fraction_above (G ≤ V);
    ``mean_gap``, the mean of V − G (the fit's tightness: how closely it hugs them); and
    ``nonpositive_values``, the number of points with min(V, C) ≤ 0, where the selection measures
    the gap relative to |V| (``bail.selection.border_score``)."""
    V = np.asarray(values, np.float64)
    G = np.asarray(returns, np.float64)
    clipped = V if clip is None else np.minimum(V, clip)
    above = float(np.mean(G > V))
    return {"fraction_above": above, "fraction_at_or_below": float(np.mean(G <= V)),
            "mean_gap": float(np.mean(V - G)),
            "nonpositive_values": int(np.count_nonzero(clipped <= 0))}


def k_penalty(values: jax.Array, returns: jax.Array, K: float) -> jax.Array:
    """Eq. (3)'s loss of each point, without the L2 term: ``(V − G)² · (1 if V ≥ G else K)``."""
    return (values - returns) ** 2 * jnp.where(values >= returns, 1.0, K)


def envelope_loss(params: Params, obs: jax.Array, returns: jax.Array, K: float) -> jax.Array:
    """Eq. (3) without the L2 term: the mean :func:`k_penalty` of the points."""
    return jnp.mean(k_penalty(mlp(params, obs)[:, 0], returns, K))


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
    deviate from the Monte Carlo return at state s_i if V(s_j) > G_j for i ≤ j < i + 10000" (W
    here), and C = V(s') for the starting point s' of this deviation. The deviation is the region on
    the right of Figure 1 where V grows past max G: the run of points with V > G that ends at the
    top of the order (our reading; the authors' code, ``plot_envelope_with_clipping``, also searches
    down from the top of the order, in strides of W). It begins just above the highest point with
    G ≥ V (the envelope's last contact with the returns), and C is V there when the run holds at least
    W points. Otherwise nothing deviates and C = max V (nothing is clipped): when the run is shorter
    than W, and when no point has G ≥ V, since an envelope that never meets the returns has no point
    where it starts to leave them.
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


def _sort_rounds(n: int) -> int:
    """How many stable sorts on random keys ``jax.random.permutation`` uses for n items."""
    return int(np.ceil(3 * np.log(max(1, n)) / np.log(np.iinfo(np.uint32).max)))


def _round_keys(key: jax.Array, n: int) -> jax.Array:
    """The random sort keys ``jax.random.permutation(key, n)`` draws, one row per round:
    ``key, sub = split(key)``, then 32 random bits per item from ``sub``; shape (rounds, n)."""
    def sort_round(key, _):
        key, bits_key = jax.random.split(key)
        return key, jax.random.bits(bits_key, (n,), jnp.uint32)
    return jax.lax.scan(sort_round, key, None, length=_sort_rounds(n))[1]


@partial(jax.jit, static_argnames=("epochs", "n"))
def _shuffle_keys(key: jax.Array, epochs: int, n: int) -> tuple[jax.Array, jax.Array]:
    """The sort keys of ``epochs`` successive shuffles of n items, each drawn as the fit draws it —
    ``key, sub = split(key)``, then ``jax.random.permutation``'s rounds on ``sub`` — in one dispatch (one
    per epoch cost milliseconds on small batches). Returns the next key and the keys, shape
    (epochs, rounds, n) uint32."""
    def epoch(key, _):
        key, sub = jax.random.split(key)
        return key, _round_keys(sub, n)
    return jax.lax.scan(epoch, key, None, length=epochs)


def _permute(sort_keys: np.ndarray) -> np.ndarray:
    """arange(n) shuffled by successive stable argsorts on the rows of ``sort_keys`` (rounds, n)."""
    x = np.arange(sort_keys.shape[1], dtype=np.int32)
    for bits in sort_keys:
        x = x[np.argsort(bits, kind="stable")]
    return x


# Module-level jitted steps with the config static: repeated fits of same-shaped data reuse the
# compiled programs. The data are arguments, not closed-over constants, which XLA would copy.
def _epoch_impl(params: Params, opt_state, batches: jax.Array, x: jax.Array, g: jax.Array,
           cfg: EnvelopeConfig):
    """One update per minibatch (rows of ``batches``, indices into x and g: the epochs between two
    validation checks) as a lax.scan; returns the new parameters and optimiser state and the mean
    train loss."""
    opt = envelope_optimizer(cfg)

    def step(carry, idx):
        params, opt_state = carry
        loss, grads = jax.value_and_grad(envelope_loss)(params, x[idx], g[idx], cfg.K)
        updates, opt_state = opt.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), loss

    (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), batches)
    return params, opt_state, losses.mean()


_epoch = jax.jit(_epoch_impl, static_argnames="cfg")


@partial(jax.jit, static_argnames="cfg")
def _epoch_members(params: Params, opt_state, batches: jax.Array, x: jax.Array, g: jax.Array,
                   cfg: EnvelopeConfig):
    """``_epoch`` for an ensemble: the members' parameters, optimiser states and minibatches
    stacked on a leading axis, one vmapped program over the shared data."""
    return jax.vmap(lambda p, o, b: _epoch_impl(p, o, b, x, g, cfg))(params, opt_state, batches)


def _val_loss_impl(params: Params, x: jax.Array, g: jax.Array, chunks: jax.Array, weights: jax.Array,
              K: float) -> jax.Array:
    """The loss of eq. (3) over the hold-out rows ``chunks`` (padding weighted 0), chunk by chunk."""
    def chunk(total, xs):
        idx, w = xs
        return total + jnp.sum(w * k_penalty(mlp(params, x[idx])[:, 0], g[idx], K)), None

    total, _ = jax.lax.scan(chunk, jnp.float32(0.0), (chunks, weights))
    return total / weights.sum()


_val_loss = jax.jit(_val_loss_impl, static_argnames="K")


@partial(jax.jit, static_argnames="K")
def _val_loss_members(params: Params, x: jax.Array, g: jax.Array, chunks: jax.Array, weights: jax.Array,
                      K: float) -> jax.Array:
    """``_val_loss`` of each member on its own hold-out rows (``chunks`` stacked on a leading axis)."""
    return jax.vmap(lambda p, c: _val_loss_impl(p, x, g, c, weights, K))(params, chunks)


def fit_schedule(cfg: EnvelopeConfig, updates_per_epoch: int) -> tuple[int, int, int]:
    """The fit's (budget, patience) in updates and the epochs between validation checks.

    With E = ⌊training points / minibatch⌋ updates an epoch, the fit validates every
    k = max(1, ⌊val_every / E⌋) epochs, runs until ``max_updates`` updates are done (the last
    check's stretch shortened to the whole epochs needed, so the budget is exceeded by less than
    an epoch) and stops once ``patience_updates`` updates have passed without a better
    validation loss. At 1 M points E = 800: k = 1, 50 epochs and a patience of 4 epochs — the epoch
    counts of the authors' code, not its schedule (its minibatch is 800 and its early stopping
    never acts: EnvelopeConfig) — so those fits equal the epoch-counted ones below bit for bit.
    With ``max_epochs`` or ``patience`` set the fit counts epochs at every size: k = 1, budget
    max_epochs·E (default 50), patience patience·E (default 4).
    """
    E = updates_per_epoch
    if cfg.max_epochs is not None or cfg.patience is not None:
        epochs = 50 if cfg.max_epochs is None else cfg.max_epochs
        patience = 4 if cfg.patience is None else cfg.patience
        return epochs * E, patience * E, 1
    return cfg.max_updates, cfg.patience_updates, max(1, cfg.val_every // E)


def fit_envelope(observations: np.ndarray, returns: np.ndarray, seed: int = 0, progress: bool = False,
                 config: EnvelopeConfig | None = None, **overrides) -> Envelope | EnvelopeEnsemble:
    """Fit V(s) ≥ G by the K-penalty regression of eq. (3) with early stopping (paper §4.1).

    The schedule (budget, patience, validation checks) is :func:`fit_schedule`'s. Returns the
    Envelope with the parameters of the check with the lowest validation loss (a restored copy,
    not the last one's), its values on ``observations`` (``fitted_values``) and
    the clipping value C of appendix B.3 computed on all points when ``clip`` is on.
    ``overrides`` replace fields of ``config`` (default EnvelopeConfig()).

    With ``ensemble`` = N > 1 (paper §6, first avenue) N such fits run as one vmapped program,
    member k with the hold-out split and initialisation of :func:`bail.seeds.envelope_streams` (seed, k) and
    its own early stopping (a member that has stopped keeps its best parameters while the others
    go on; its later updates are computed and discarded). Returns an :class:`EnvelopeEnsemble`
    whose V combines the members' by ``ensemble_rule``; C is computed on the combined V. Each
    member is the fit a single-network run with its streams would give, up to float rounding.

    A fit of the same states, returns, settings (less clipping and the members' combination, which
    follow it), seed, code and cores is loaded from :mod:`bail.cache` instead, with the same bits.
    """
    try:
        cfg = replace(config or EnvelopeConfig(), **overrides)
    except TypeError as e:
        raise ConfigError(f"unknown envelope option: {e}") from None
    obs = np.asarray(observations, np.float32)
    G = np.asarray(returns, np.float64)
    if len(obs) != len(G) or len(G) < 2:
        raise ConfigError(f"need at least 2 observations and one return per observation, got {len(obs)} and {len(G)}")
    key = cache.digest((obs, G), _fit_inputs(cfg, seed))
    found = _cached_fit(key)
    if found is None:
        members, done, budget = _fit_members(obs, G, seed, progress, cfg)
        _keep_fit(key, members, done, budget)
    else:
        members, done, budget = found
        if progress:
            tqdm.write("envelope: reusing the fit of this batch, returns, settings and seed from the cache "
                       "(BAIL_CACHE=off fits again)")
    fitted = [m.values(obs) for m in members]
    for m, v in zip(members, fitted):
        m.fitted_values = v
    envelope: Envelope | EnvelopeEnsemble
    if cfg.ensemble == 1:
        envelope, V = members[0], fitted[0]
    else:
        V = combine(np.stack(fitted), cfg.ensemble_rule, [m.val_loss for m in members])
        envelope = EnvelopeEnsemble(members, cfg.ensemble_rule, None)
        envelope.fitted_values = V
    if cfg.clip:
        envelope.clip = clip_value(V, G, clip_window(len(G), cfg.clip_window))
    if progress:
        gap = envelope_stats(V, G, envelope.clip)
        best_at = ", ".join(str(m.best_update) for m in members)
        limit = f"of at most {budget}" if done <= budget else f"(the budget of {budget}, rounded up to whole epochs)"
        tqdm.write(f"envelope: stopped after {done} updates {limit}, best at update {best_at}; mean V − G "
                   f"{gap['mean_gap']:.3g}, G ≤ V for {gap['fraction_at_or_below']:.2%} of the points, C = "
                   + ("off" if envelope.clip is None else f"{envelope.clip:.4g}"))
    release_freed_memory()  # the fit's device buffers and the clipping pass's sort
    return envelope


def _fit_members(obs: np.ndarray, G: np.ndarray, seed: int, progress: bool,
                 cfg: EnvelopeConfig) -> tuple[list[Envelope], int, int]:
    """The fit itself: the members' best parameters (unclipped, without their values), the
    updates done and the budget."""
    N = cfg.ensemble  # one member runs the single-network programs, several the vmapped ones
    # One device array of the data (on CPU the batch's own memory, unless standardised);
    # minibatches and validation chunks are gathered from it by index.
    x, mean, std = device_states(obs, cfg.normalize_states)
    g = to_device(G, np.float32)
    splits, keys, inits = [], [], []
    for k in range(N):
        rng, key = envelope_streams(seed, k)
        train_idx, val_idx = _split(G, cfg.holdout, rng)
        if len(val_idx) == 0:
            raise ConfigError(f"{len(G)} points leave no hold-out for the envelope's early stopping "
                              f"({cfg.holdout:g} of them is under one point): the fit needs at least "
                              f"{math.ceil(1 / cfg.holdout)}")
        splits.append((train_idx, val_idx))
        key, init_key = jax.random.split(key)
        keys.append(key)
        inits.append(init_envelope(init_key, obs.shape[1], cfg))
    n_train, n_val = len(splits[0][0]), len(splits[0][1])  # the same for every member
    bs = min(cfg.batch_size, n_train)
    n_batches = n_train // bs
    # Validation in fixed chunks (padding weighted 0) bounds the activations' memory.
    n_chunks = math.ceil(n_val / VAL_CHUNK)
    pad = n_chunks * VAL_CHUNK - n_val
    chunks = np.stack([np.r_[val, np.zeros(pad, np.int32)].reshape(n_chunks, -1) for _, val in splits])
    weights = to_device(np.r_[np.ones(n_val), np.zeros(pad)].reshape(n_chunks, -1), np.float32)
    opt = envelope_optimizer(cfg)
    if N == 1:  # the paper's fit: the single-network programs
        params = inits[0]
        val_data = (x, g, to_device(chunks[0], np.int32), weights)

        def train(params, opt_state, batches):
            params, opt_state, loss = _epoch(params, opt_state, to_device(batches[0], np.int32), x, g, cfg)
            return params, opt_state, [float(loss)]

        def validate(params):
            return [float(_val_loss(params, *val_data, cfg.K))]

        def member(params, k):
            return params
    else:
        params = jax.tree.map(lambda *a: jnp.stack(a), *inits)
        val_data = (x, g, to_device(chunks, np.int32), weights)

        def train(params, opt_state, batches):
            params, opt_state, loss = _epoch_members(params, opt_state, to_device(batches, np.int32), x, g, cfg)
            return params, opt_state, np.asarray(loss).tolist()

        def validate(params):
            return np.asarray(_val_loss_members(params, *val_data, cfg.K)).tolist()

        def member(params, k):
            return jax.tree.map(lambda a: a[k], params)
    opt_state = (opt.init(params) if N == 1 else jax.vmap(opt.init)(params))
    budget, patience, per_check = fit_schedule(cfg, n_batches)

    losses = validate(params)
    best = [{"params": to_numpy(member(params, k)), "loss": losses[k], "epoch": 0, "update": 0}
            for k in range(N)]
    history: list[list[dict]] = [[] for _ in range(N)]
    active = [True] * N
    epoch = done = 0
    # the budget is an upper bound: early stopping usually ends the fit before it (said below)
    bar = tqdm(total=budget, desc="envelope (at most)", disable=not progress, leave=False)
    while done < budget and any(active):
        tic = time.perf_counter()
        epochs = min(per_check, -(-(budget - done) // n_batches))
        batches = aligned_empty((N, epochs * n_batches, bs), np.int32)
        for k, (train_idx, _) in enumerate(splits):
            keys[k], sort_keys = _shuffle_keys(keys[k], epochs, n_train)
            for i, epoch_keys in enumerate(np.asarray(sort_keys)):  # one permutation per epoch
                np.take(train_idx, _permute(epoch_keys)[: n_batches * bs],
                        out=batches[k, i * n_batches:(i + 1) * n_batches].reshape(-1))
        params, opt_state, train_losses = train(params, opt_state, batches)
        losses = validate(params)
        del batches
        release_freed_memory()  # the shuffle's temporaries
        epoch, done = epoch + epochs, done + epochs * n_batches
        seconds = time.perf_counter() - tic
        for k in range(N):
            if not active[k]:
                continue
            history[k].append({"epoch": epoch, "updates": done, "train_loss": train_losses[k],
                               "val_loss": losses[k], "seconds": seconds})
            if losses[k] < best[k]["loss"]:
                best[k] = {"params": to_numpy(member(params, k)), "loss": losses[k], "epoch": epoch, "update": done}
            elif done - best[k]["update"] >= patience:
                active[k] = False
        bar.update(min(epochs * n_batches, budget - bar.n))  # the last epoch may pass the budget
        bar.set_postfix(val_loss=f"{min(losses):.4g}")
    bar.close()

    members = [Envelope(b["params"], mean, std, None, h, b["epoch"], b["update"], b["loss"])
               for b, h in zip(best, history)]
    return members, done, budget


# The fit's source as imported (not as the files on disk may read later): a key of the cache.
FIT_CODE = hashlib.sha256(b"".join(Path(str(sys.modules[m].__file__)).read_bytes()
                                   for m in (__name__, "bail.nets", "bail.seeds"))).hexdigest()
# What the fit does not read: C and the combination of members are computed after it.
AFTER_FIT = ("clip", "clip_window", "ensemble_rule")


def _fit_inputs(cfg: EnvelopeConfig, seed: int) -> dict:
    """Everything besides the states and returns that a fit's bits depend on: its settings, the
    seed, the code of the fit and the numerical libraries, the devices and the host (bail.host:
    XLA's CPU code differs with the instruction set, its reductions with the thread count)."""
    return {"fit": {k: v for k, v in asdict(cfg).items() if k not in AFTER_FIT}, "seed": seed,
            "code": FIT_CODE, "bail": __version__, "jax": jax.__version__, "numpy": np.__version__,
            "optax": optax.__version__, "devices": [str(d) for d in jax.devices()], **host()}


def _keep_fit(key: str, members: list[Envelope], done: int, budget: int) -> None:
    """Store a fit's members in the cache (bail.cache) under ``key``."""
    tensors = {"obs_mean": members[0].obs_mean, "obs_std": members[0].obs_std,
               **flatten_params({f"member{k}": m.layers for k, m in enumerate(members)})}
    cache.store("envelope", key, tensors, {"done": str(done), "budget": str(budget), "members": json.dumps(
        [{"history": m.history, "best_epoch": m.best_epoch, "best_update": m.best_update, "val_loss": m.val_loss}
         for m in members])})


def _cached_fit(key: str) -> tuple[list[Envelope], int, int] | None:
    """The members, updates done and budget of a fit stored under ``key``, or None."""
    found = cache.load("envelope", key)
    if found is None:
        return None
    tensors, meta = found
    try:
        nets = unflatten_params({k: v for k, v in tensors.items() if k.startswith("member")})
        fits = json.loads(meta["members"])
        members = [Envelope([{k: np.asarray(v) for k, v in layer.items()} for layer in nets[f"member{k}"]],
                            tensors["obs_mean"], tensors["obs_std"], None, f["history"], int(f["best_epoch"]),
                            int(f["best_update"]), float(f["val_loss"])) for k, f in enumerate(fits)]
        return members, int(meta["done"]), int(meta["budget"])
    except (BailError, KeyError, ValueError, TypeError) as e:
        warnings.warn(f"ignoring a damaged envelope in the cache ({type(e).__name__}: {e}); it is fitted again",
                      stacklevel=2)
        return None
