"""The upper envelope V(s) of the Monte-Carlo returns: its settings, network, loss (eq. 3, Table 2) and
clipping value C (appendix B.3) (docs/design.md §4.3)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bail.config import check_ranges
from bail.errors import ConfigError
from bail.nets import Params, init_mlp, mlp, mlp_numpy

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
    ensemble_rule: str = field(default="mean", metadata={"choices": ENSEMBLE_RULES})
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


def describe_fit(envelope: Envelope | EnvelopeEnsemble, values: np.ndarray, returns: np.ndarray,
                 rows: int) -> list[str]:
    """What a fit on ``rows`` transitions did, in lines (``bail envelope``): each member's stop
    and validation loss, the tightness of V over the returns, and the clipping value C."""
    members = envelope.members if isinstance(envelope, EnvelopeEnsemble) else [envelope]
    lines = []
    if isinstance(envelope, EnvelopeEnsemble) and len(members) > 1:
        chosen = "" if envelope.chosen is None else f" (the best: member {envelope.chosen})"
        lines.append(f"ensemble of {len(members)} envelopes combined by {envelope.rule}{chosen}")
    for k, m in enumerate(members):
        last = m.history[-1] if m.history else {"epoch": 0, "updates": 0}
        who = f"member {k}: " if len(members) > 1 else ""
        lines.append(f"{who}fitted on {rows} transitions: best at update {m.best_update} (epoch {m.best_epoch}) "
                     f"of {last['updates']} ({last['epoch']} epochs), validation loss {m.val_loss:.4g}")
    stats = envelope_stats(values, returns, envelope.clip)
    lines.append(f"tightness: mean V − G {stats['mean_gap']:.3f}; fraction at or below the envelope (G ≤ V) "
                 f"{stats['fraction_at_or_below']:.4f}")
    lines.append(f"fraction of points above the envelope (G > V): {stats['fraction_above']:.4f}; "
                 f"points with min(V, C) ≤ 0: {stats['nonpositive_values']}")
    lines.append("clipping value C: " + ("off" if envelope.clip is None else f"{envelope.clip:.3f}"))
    return lines
