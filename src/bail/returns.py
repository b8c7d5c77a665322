"""Monte-Carlo returns, paper eq. (1), with the §4.1 infinite-horizon augmentation (docs/design.md §4.2)."""

from __future__ import annotations

import numpy as np

from bail.errors import ConfigError

AUGMENT_MODES = ("concat", "wrap", "none")


def _discounted_sums(rewards: np.ndarray, stop: np.ndarray, gamma: float,
                     tail: np.ndarray | None = None) -> np.ndarray:
    """Reverse scan ``S_i = r_i + γ·S_{i+1}``, with ``S_{i+1}`` replaced by ``tail[i]`` (0 if None)
    wherever ``stop[i]`` is set. Returns float64."""
    out = np.empty(len(rewards), np.float64)
    acc = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        if stop[i]:
            acc = 0.0 if tail is None else tail[i]
        acc = rewards[i] + gamma * acc
        out[i] = acc
    return out


def mc_returns(rewards, terminals, timeouts, gamma: float = 0.99, horizon: int = 1000,
               augment: str = "concat", observations=None, next_observations=None) -> np.ndarray:
    """Monte-Carlo returns ``G_i = Σ_{t=i}^{T_i} γ^{t−i} r_t`` (eq. 1) in O(m), as float64.

    An index ends its episode if it is terminal, a timeout or the last index; callers pass
    inferred boundaries (``Batch.episode_ends() & ~terminals``) as timeouts. Modes:

    - ``"none"``: plain per-episode returns.
    - ``"concat"`` (paper §4.1): an episode cut by a timeout continues into the next episode of
      the buffer; every sum is cut at ``horizon`` terms and never crosses a true terminal or the
      end of the buffer.
    - ``"wrap"`` (the authors' later code): after a timeout the sum re-enters the same episode at
      the observation nearest (Euclidean) to the episode's final ``next_observation`` and cycles
      from there to the episode end, for exactly ``horizon`` terms. Needs ``observations`` and
      ``next_observations``. Episodes that end by a terminal, or the buffer's unflagged last
      episode, get their plain return cut at ``horizon`` terms.
    """
    if augment not in AUGMENT_MODES:
        raise ConfigError(f"unknown augment mode {augment!r}; choose from {', '.join(AUGMENT_MODES)}")
    if horizon < 1:
        raise ConfigError(f"horizon must be >= 1, got {horizon}")
    r = np.asarray(rewards, np.float64)
    term = np.asarray(terminals, bool)
    ends = term | np.asarray(timeouts, bool)
    if len(r):
        ends[-1] = True
    if augment == "none":
        return _discounted_sums(r, ends, gamma)
    # Both augmented modes are "infinite" sums S truncated at H terms: G_i = S_i − γ^H·S_{j(i)},
    # where j(i) is the index the sum would be at after H steps.
    if augment == "concat":
        return _concat_returns(r, term, gamma, horizon)
    if observations is None or next_observations is None:
        raise ConfigError("augment='wrap' needs observations and next_observations")
    obs = np.asarray(observations, np.float64)
    nxt = np.asarray(next_observations, np.float64)
    wraps = ~term & np.asarray(timeouts, bool)
    out = np.empty(len(r), np.float64)
    for s0, e in zip(np.flatnonzero(np.r_[True, ends[:-1]]), np.flatnonzero(ends)):
        out[s0:e + 1] = _wrapped_episode_returns(r[s0:e + 1], obs[s0:e + 1], nxt[e], wraps[e], gamma, horizon)
    return out


def _concat_returns(r: np.ndarray, term: np.ndarray, gamma: float, horizon: int) -> np.ndarray:
    """``"concat"`` returns: the sums S run across timeouts and stop only at terminals and at the
    end of the buffer; G_i = S_i − γ^H·S_{i+H} wherever i + H is still in i's stretch. Float64."""
    m = len(r)
    stops = term.copy()
    if m:
        stops[-1] = True
    s = _discounted_sums(r, stops, gamma)
    # The segment (between stops) holding i ends at seg_end[i]; the cut applies if i+H is in it.
    idx = np.arange(m)
    seg_end = np.minimum.accumulate(np.where(stops, idx, m)[::-1])[::-1]
    later = idx + horizon
    inside = later <= seg_end
    out = s.copy()
    out[inside] -= gamma ** horizon * s[later[inside]]
    return out


def _wrapped_episode_returns(rr: np.ndarray, obs: np.ndarray, final_next: np.ndarray, wraps: bool,
                             gamma: float, horizon: int) -> np.ndarray:
    """``"wrap"`` returns of one episode with rewards ``rr`` and observations ``obs``, as float64.

    If ``wraps`` (it ended by a timeout), the sum re-enters the episode at the observation nearest
    ``final_next`` and cycles from there to the end; otherwise nothing follows the episode's end.
    Either way each return is cut at ``horizon`` terms.
    """
    n = len(rr)
    later = np.arange(n) + horizon
    stop = np.zeros(n, bool)
    stop[-1] = True
    tail = np.zeros(n)
    if wraps:
        # Re-enter at j and cycle over rr[j:]: entering the cycle is worth C_j = S_cycle/(1 − γ^L).
        j = int(np.argmin(np.sum((obs - final_next) ** 2, axis=1)))
        cycle = rr[j:]
        tail[-1] = np.sum(cycle * gamma ** np.arange(len(cycle))) / (1.0 - gamma ** len(cycle))
        pos = np.where(later < n, later, j + (later - j) % len(cycle))
    else:
        pos = np.minimum(later, n)  # index n stands for "after the episode", worth 0
    inf = _discounted_sums(rr, stop, gamma, tail)  # the untruncated (wrapped) return
    return inf - gamma ** horizon * np.r_[inf, 0.0][pos]
