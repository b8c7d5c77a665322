"""The upper envelope's fit: eq. (3)'s K-penalty regression with early stopping on a hold-out
(paper §4.1), one network or an ensemble vmapped as one program (docs/design.md §4.3)."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from bail import cache
from bail.envelope.cache import cached_fit, fit_inputs, keep_fit
from bail.envelope.model import (
    Envelope,
    EnvelopeConfig,
    EnvelopeEnsemble,
    clip_value,
    clip_window,
    combine,
    envelope_loss,
    envelope_optimizer,
    envelope_stats,
    init_envelope,
    k_penalty,
)
from bail.errors import ConfigError
from bail.memory import aligned_empty, release_freed_memory, to_device
from bail.nets import Params, device_states, mlp, to_numpy
from bail.seeds import envelope_streams

VAL_CHUNK = 8192  # rows per validation-loss chunk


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
    key = cache.digest((obs, G), fit_inputs(cfg, seed))
    found = cached_fit(key)
    if found is None:
        members, done, budget = _fit_members(obs, G, seed, progress, cfg)
        keep_fit(key, members, done, budget)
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
    splits, keys, inits = _members(G, obs.shape[1], seed, cfg)
    n_train = len(splits[0][0])  # the same for every member
    bs = min(cfg.batch_size, n_train)
    n_batches = n_train // bs
    params, train, validate, member = _programs(inits, splits, x, g, cfg)
    opt = envelope_optimizer(cfg)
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
        batches = _minibatches(keys, splits, epochs, n_batches, bs)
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


def _members(G: np.ndarray, obs_dim: int, seed: int, cfg: EnvelopeConfig) -> tuple[list, list, list]:
    """Each member's (training, hold-out) split, shuffling key and initial parameters, from its
    streams (:func:`bail.seeds.envelope_streams`)."""
    splits, keys, inits = [], [], []
    for k in range(cfg.ensemble):
        rng, key = envelope_streams(seed, k)
        train_idx, val_idx = _split(G, cfg.holdout, rng)
        if len(val_idx) == 0:
            raise ConfigError(f"{len(G)} points leave no hold-out for the envelope's early stopping "
                              f"({cfg.holdout:g} of them is under one point): the fit needs at least "
                              f"{math.ceil(1 / cfg.holdout)}")
        splits.append((train_idx, val_idx))
        key, init_key = jax.random.split(key)
        keys.append(key)
        inits.append(init_envelope(init_key, obs_dim, cfg))
    return splits, keys, inits


def _programs(inits: list, splits: list, x: jax.Array, g: jax.Array, cfg: EnvelopeConfig):
    """The members' parameters as the programs take them, and the programs: ``train(params,
    opt_state, batches)`` (the epochs of one check), ``validate(params)`` (each member's
    validation loss) and ``member(params, k)`` (member k's parameters): the single-network
    programs for the paper's one envelope, the vmapped ones for an ensemble."""
    n_val = len(splits[0][1])
    # Validation in fixed chunks (padding weighted 0) bounds the activations' memory.
    n_chunks = math.ceil(n_val / VAL_CHUNK)
    pad = n_chunks * VAL_CHUNK - n_val
    chunks = np.stack([np.r_[val, np.zeros(pad, np.int32)].reshape(n_chunks, -1) for _, val in splits])
    weights = to_device(np.r_[np.ones(n_val), np.zeros(pad)].reshape(n_chunks, -1), np.float32)
    if len(inits) == 1:  # the paper's fit: the single-network programs
        val_data = (x, g, to_device(chunks[0], np.int32), weights)

        def train(params, opt_state, batches):
            params, opt_state, loss = _epoch(params, opt_state, to_device(batches[0], np.int32), x, g, cfg)
            return params, opt_state, [float(loss)]

        def validate(params):
            return [float(_val_loss(params, *val_data, cfg.K))]

        return inits[0], train, validate, lambda params, k: params
    val_data = (x, g, to_device(chunks, np.int32), weights)

    def train_members(params, opt_state, batches):
        params, opt_state, loss = _epoch_members(params, opt_state, to_device(batches, np.int32), x, g, cfg)
        return params, opt_state, np.asarray(loss).tolist()

    def validate_members(params):
        return np.asarray(_val_loss_members(params, *val_data, cfg.K)).tolist()

    return (jax.tree.map(lambda *a: jnp.stack(a), *inits), train_members, validate_members,
            lambda params, k: jax.tree.map(lambda a: a[k], params))


def _minibatches(keys: list, splits: list, epochs: int, n_batches: int, bs: int) -> np.ndarray:
    """The members' minibatch indices for ``epochs`` epochs, (members, epochs · n_batches, bs):
    one permutation of each member's training points per epoch, drawn from its key (which
    advances)."""
    batches = aligned_empty((len(keys), epochs * n_batches, bs), np.int32)
    for k, (train_idx, _) in enumerate(splits):
        keys[k], sort_keys = _shuffle_keys(keys[k], epochs, len(train_idx))
        for i, epoch_keys in enumerate(np.asarray(sort_keys)):  # one permutation per epoch
            np.take(train_idx, _permute(epoch_keys)[: n_batches * bs],
                    out=batches[k, i * n_batches:(i + 1) * n_batches].reshape(-1))
    return batches
