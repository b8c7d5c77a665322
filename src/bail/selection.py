"""Selection of the best actions: eq. (4), eq. (5) and the naive baselines of §5.1 (DESIGN 4.4)."""

from __future__ import annotations

import math
import warnings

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


def select(method: str, returns=None, values=None, fraction: float = 0.25, rewards=None,
           next_values=None, terminals=None, gamma: float = 0.99, x: float = 0.96) -> np.ndarray:
    """Boolean mask of the state–action pairs to imitate.

    - ``border`` (BAIL, eq. 4): ``G_i > x·V(s_i)`` with x chosen so a fraction p is kept, i.e. the
      top ⌈p·m⌉ pairs by G/V. If some V ≤ 0, G and V are shifted by the same constant so that
      min V = 1 before taking the ratio (with a warning).
    - ``td`` (BAIL-TD, eq. 5): ``r_i + γ·V(s'_i)·(1 − d_i) > x·V(s_i)``.
    - ``highest``: the top ⌈p·m⌉ pairs by G. ``recent``: the last ⌈p·m⌉ pairs of the buffer.
    - ``all``: every pair (plain behavioural cloning).
    ``values`` should already be clipped (``Envelope.clipped_values``).
    """
    if method not in METHODS:
        raise ConfigError(f"unknown selection {method!r}; choose from {', '.join(METHODS)}")
    if not 0.0 < fraction <= 1.0:
        raise ConfigError(f"selection fraction must be in (0, 1], got {fraction}")
    if method == "border":
        G = np.asarray(returns, np.float64)
        V = np.asarray(values, np.float64)
        if V.min() <= 0:
            shift = 1.0 - V.min()
            warnings.warn(f"some V(s) <= 0: shifting G and V by {shift:.4g} before taking G/V")
            ratio = G + shift
            ratio /= V + shift
        else:
            ratio = G / V
        return _top_k(ratio, fraction, overwrite=True)
    if method == "td":
        target = (np.asarray(rewards, np.float64)
                  + gamma * np.asarray(next_values, np.float64) * (1.0 - np.asarray(terminals, np.float64)))
        return target > x * np.asarray(values, np.float64)
    if method == "highest":
        return _top_k(np.asarray(returns, np.float64), fraction)
    m = len(returns if returns is not None else values)
    mask = np.zeros(m, bool)
    if method == "recent":
        mask[m - math.ceil(fraction * m):] = True
    else:
        mask[:] = True
    return mask
