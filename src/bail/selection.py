"""Selection of the best actions: eq. (4), eq. (5) and the naive baselines of §5.1 (DESIGN 4.4)."""

from __future__ import annotations

import math

import numpy as np

from bail.errors import ConfigError

METHODS = ("border", "td", "highest", "recent", "all")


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
    is G/V > x, and BAIL keeps the top p of the points by G/V. The paper's batches have V > 0
    throughout; where V < 0 (early HalfCheetah data), G > x·V would ask for a return *above* the
    envelope, and G/V orders the points backwards. So the gap is measured relative to |V|:
    (V − G)/|V| < 1 − x, i.e. the score 1 − (V − G)/|V|, which is G/V for V > 0 (the paper's
    ordering, unchanged) and 2 − G/V for V < 0. At V = 0 the score is +∞ for G > 0, 1 for G = 0
    and −∞ for G < 0. Points with V > 0 keep their order among themselves. ``xp`` is the array
    module (``jax.numpy`` inside jitted code); with NumPy the score is float64.
    """
    G = xp.asarray(returns, xp.float64 if xp is np else None)
    V = xp.asarray(values, xp.float64 if xp is np else None)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = G / V
    at_zero = xp.where(G == 0, 1.0, xp.sign(G) * xp.inf)
    return xp.where(V > 0, ratio, xp.where(V < 0, 2.0 - ratio, at_zero))


def select(method: str, returns=None, values=None, fraction: float = 0.25, rewards=None,
           next_values=None, terminals=None, gamma: float = 0.99, x: float = 0.96) -> np.ndarray:
    """Boolean mask of the state–action pairs to imitate.

    - ``border`` (BAIL, eq. 4): ``G_i > x·V(s_i)`` with x chosen so a fraction p is kept, i.e. the
      top ⌈p·m⌉ pairs by :func:`border_score` (G/V where V > 0).
    - ``td`` (BAIL-TD, eq. 5): ``r_i + γ·V(s'_i)·(1 − d_i) > x·V(s_i)``, written as
      ``> V − (1 − x)·|V|`` so that for V ≤ 0, too, it keeps the targets within (1 − x)·|V| below V
      (the same for V > 0).
    - ``highest``: the top ⌈p·m⌉ pairs by G. ``recent``: the last ⌈p·m⌉ pairs of the buffer.
    - ``all``: every pair (plain behavioural cloning).
    ``values`` should already be clipped (``Envelope.clipped_values``).
    """
    if method not in METHODS:
        raise ConfigError(f"unknown selection {method!r}; choose from {', '.join(METHODS)}")
    if not 0.0 < fraction <= 1.0:
        raise ConfigError(f"selection fraction must be in (0, 1], got {fraction}")
    if method == "border":
        return _top_k(border_score(returns, values), fraction, overwrite=True)
    if method == "td":
        V = np.asarray(values, np.float64)
        target = (np.asarray(rewards, np.float64)
                  + gamma * np.asarray(next_values, np.float64) * (1.0 - np.asarray(terminals, np.float64)))
        return target > V - (1.0 - x) * np.abs(V)
    if method == "highest":
        return _top_k(np.asarray(returns, np.float64), fraction)
    m = len(returns if returns is not None else values)
    mask = np.zeros(m, bool)
    if method == "recent":
        mask[m - math.ceil(fraction * m):] = True
    else:
        mask[:] = True
    return mask
