"""The selection rules: eq. (4), eq. (5) and the naive baselines of §5.1, and the weights of weighted
imitation (docs/design.md §4.4)."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from bail.errors import ConfigError


def _top_k(score: np.ndarray, fraction: float, overwrite: bool = False) -> np.ndarray:
    """Mask of exactly ⌈fraction·m⌉ points with the highest score (stable order among ties).
    With ``overwrite`` the score array is negated in place rather than copied."""
    k = math.ceil(fraction * len(score))
    mask = np.zeros(len(score), bool)
    mask[np.argsort(np.negative(score, out=score if overwrite else None), kind="stable")[:k]] = True
    return mask


def border_score(returns, values, xp=np):
    """Closeness of each return to the envelope, ordered as eq. (4) orders it: G/V where V > 0.

    Eq. (4) keeps ``G_i > x·V(s_i)``, i.e. the relative gap (V − G)/V below 1 − x; for V > 0 that
    is G/V > x, and BAIL keeps the top p of the points by G/V. The paper does not say what it
    does where V ≤ 0; where V < 0 (early HalfCheetah data), G > x·V would ask for a return *above*
    the envelope, and G/V orders the points backwards. So the gap is measured relative to |V|:
    (V − G)/|V| < 1 − x, i.e. the score 1 − (V − G)/|V|, which is G/V for V > 0 (the paper's
    ordering, unchanged) and 2 − G/V for V < 0. At V = 0 the score is +∞ for G > 0, 1 for G = 0
    and −∞ for G < 0. Points with V > 0 keep their order among themselves. ``xp`` is the array
    module (``jax.numpy`` inside jitted code); with NumPy the score is float64.
    """
    G = xp.asarray(returns, xp.float64 if xp is np else None)
    V = xp.asarray(values, xp.float64 if xp is np else None)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = G / V
    at_zero = xp.where(G > 0, xp.inf, xp.where(G < 0, -xp.inf, 1.0))
    return xp.where(V > 0, ratio, xp.where(V < 0, 2.0 - ratio, at_zero))


def _border(returns, values, fraction, **_) -> np.ndarray:
    return _top_k(border_score(returns, values), fraction, overwrite=True)


def _td(values, rewards, next_values, terminals, gamma, x, **_) -> np.ndarray:
    V = np.asarray(values, np.float64)
    target = (np.asarray(rewards, np.float64)
              + gamma * np.asarray(next_values, np.float64) * (1.0 - np.asarray(terminals, np.float64)))
    return target > V - (1.0 - x) * np.abs(V)


def _highest(returns, fraction, **_) -> np.ndarray:
    return _top_k(np.asarray(returns, np.float64), fraction)


def _recent(returns, fraction, **_) -> np.ndarray:
    m = len(returns)
    mask = np.zeros(m, bool)
    mask[m - math.ceil(fraction * m):] = True
    return mask


RULES: dict[str, Callable[..., np.ndarray]] = {"border": _border, "td": _td, "highest": _highest, "recent": _recent}


def select(rule: str, returns=None, values=None, fraction: float = 0.25, rewards=None,
           next_values=None, terminals=None, gamma: float = 0.99, x: float = 0.96) -> np.ndarray:
    """Boolean mask of the state–action pairs to imitate.

    - ``border`` (BAIL, eq. 4): ``G_i > x·V(s_i)`` with x chosen so a fraction p is kept, i.e. the
      top ⌈p·m⌉ pairs by :func:`border_score` (G/V where V > 0).
    - ``td`` (BAIL-TD, eq. 5): ``r_i + γ·V(s'_i)·(1 − d_i) > x·V(s_i)``, written as
      ``> V − (1 − x)·|V|`` so that for V ≤ 0, too, it keeps the targets within (1 − x)·|V| below V
      (the same for V > 0).
    - ``highest``: the top ⌈p·m⌉ pairs by G. ``recent``: the last ⌈p·m⌉ pairs of the buffer.
    ``values`` should already be clipped (``Envelope.clipped_values``).
    """
    if rule not in RULES:
        raise ConfigError(f"unknown selection rule {rule!r}; choose from {', '.join(RULES)}")
    if not 0.0 < fraction <= 1.0:
        raise ConfigError(f"selection fraction must be in (0, 1], got {fraction}")
    return RULES[rule](returns=returns, values=values, fraction=fraction, rewards=rewards, next_values=next_values,
                       terminals=terminals, gamma=gamma, x=x)


# Weighted imitation (paper §6, third avenue: "assign weights to the state-action pairs when
# training with imitation learning"), docs/design.md §4.4.
BETA_BRACKET = (1e-12, 1e12)  # the range searched for β; its ends stand for the limits β → 0 and β → ∞


def imitation_weights(score: np.ndarray, beta: float) -> np.ndarray:
    """Per-pair weights w_i = exp(min(s_i − 1, 0)/β) of the scores s = :func:`border_score`, float64.

    Derivation. BAIL's eq. (4) keeps pair i when s_i > x, a weight 1[s_i > x] that is a step in
    the relative gap below the envelope, d_i = 1 − s_i ((V − G)/V for V > 0, where s = G/V; the
    same relative gap for V ≤ 0, as :func:`border_score` measures it). Softening the step into
    an exponential in the gap, w_i ∝ exp(−d_i/β) = exp((G_i/V_i − 1)/β), keeps the order of eq.
    (4) (a pair nearer the envelope never weighs less) and gives every pair a say that decays
    with its gap at the scale β: the exponentiated-advantage weights of advantage-weighted
    regression, with the return's shortfall measured relative to V as eq. (4) measures it.
    Capped: pairs above the envelope (d_i < 0; eq. (3) with a finite K leaves a few, and
    s = +∞ where V = 0 < G) get the weight of a pair on it, 1, as eq. (4) keeps them like any
    pair near the envelope, so no handful of them can dominate; hence w_i = exp(−max(d_i, 0)/β)
    ∈ [0, 1]. s = −∞ (V = 0 > G) weighs 0. β = ∞ gives every finite score the weight 1 (plain
    BC). The weights are normalised where they are used (:func:`normalised_weights`).
    """
    if not beta > 0:
        raise ConfigError(f"the weights' temperature β must be positive, got {beta}")
    d = 1.0 - np.asarray(score, np.float64)
    if np.isinf(beta):
        return np.where(np.isfinite(d) | (d < 0), 1.0, 0.0)
    with np.errstate(invalid="ignore"):
        return np.exp(-np.maximum(d, 0.0) / beta)


def normalised_weights(weights: np.ndarray) -> np.ndarray:
    """w / Σw: the probabilities with which bail-weighted draws its minibatch rows."""
    w = np.asarray(weights, np.float64)
    total = w.sum()
    if not total > 0:
        raise ConfigError("every pair has weight 0: nothing to imitate")
    return w / total


def effective_fraction(weights: np.ndarray, m: int | None = None) -> float:
    """Kish's effective sample size (Σw)²/Σw² as a fraction of m (default: len(weights)).

    Weights 1 on k pairs and 0 elsewhere give k/m: BAIL's hard selection of a fraction p has
    effective fraction p, which is what makes p comparable with a weighted selection."""
    w = np.asarray(weights, np.float64)
    sq = float(np.dot(w, w))
    return 0.0 if sq == 0 else float(w.sum()) ** 2 / sq / (len(w) if m is None else m)


def beta_for_fraction(score: np.ndarray, fraction: float, m: int | None = None) -> float:
    """The β at which :func:`imitation_weights` has effective fraction ``fraction`` of m pairs.

    The effective size of w = exp(−max(d, 0)/β) grows with β (the Rényi-2 entropy of a Gibbs
    distribution does not decrease with its temperature) from #{d ≤ 0} as β → 0 (the pairs on or
    above the envelope) to #{d finite} as β → ∞ (uniform weights), so bisection in log β finds it
    to a relative 1e-12. A target at or below the lower limit gives the bracket's lowest β
    (the pairs on or above the envelope), one at or above the upper limit β = ∞ (uniform).
    """
    score = np.asarray(score, np.float64)
    lo, hi = BETA_BRACKET

    def gap(beta: float) -> float:
        return effective_fraction(imitation_weights(score, beta), m) - fraction

    if gap(hi) < 0:
        return math.inf
    if gap(lo) >= 0:
        return lo
    while hi / lo > 1 + 1e-12:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if gap(mid) < 0 else (lo, mid)
    return hi
