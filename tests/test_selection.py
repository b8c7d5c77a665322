import math

import numpy as np
import pytest
from conftest import closeness

from bail.errors import ConfigError
from bail.selection import select


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("fraction", [0.01, 0.25, 0.5, 1.0])
def test_border_keeps_top_fraction_by_ratio(seed, fraction):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 500))
    V = rng.uniform(1, 10, m)
    G = V * rng.uniform(0, 1, m)
    mask = select("border", returns=G, values=V, fraction=fraction)
    k = math.ceil(fraction * m)
    assert mask.sum() == k
    # eq. (4) read literally: some x keeps exactly these points, G_i > x·V_i
    ratio = G / V
    if k < m:
        x = (ratio[mask].min() + ratio[~mask].max()) / 2
        np.testing.assert_array_equal(mask, G > x * V)


def test_border_hand_computed():
    # ratios G/V: 0.5, 0.9, 0.8, 0.95, 0.2, 0.85 -> the top 2 (p = 1/3) are rows 3 and 1
    V = np.array([2.0, 10.0, 5.0, 20.0, 1.0, 4.0])
    G = np.array([1.0, 9.0, 4.0, 19.0, 0.2, 3.4])
    assert np.flatnonzero(select("border", returns=G, values=V, fraction=1 / 3)).tolist() == [1, 3]


def test_border_nonpositive_values_by_relative_gap():
    # gaps V - G relative to |V|: row 0: 0.5/10 = 0.05, row 1: 10/10 = 1, row 2: 1/5 = 0.2,
    # row 3 (V = 0, G < 0): infinite, row 4 (V = 0, G > 0): above the envelope, row 5: 0.5/5 = 0.1
    V = np.array([-10.0, -10.0, 5.0, 0.0, 0.0, 5.0])
    G = np.array([-10.5, -20.0, 4.0, -1.0, 0.1, 4.5])
    assert np.flatnonzero(select("border", returns=G, values=V, fraction=0.5)).tolist() == [0, 4, 5]
    assert np.flatnonzero(select("border", returns=G, values=V, fraction=4 / 6)).tolist() == [0, 2, 4, 5]


@pytest.mark.parametrize("seed", range(10))
def test_border_matches_brute_force_with_negative_values(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(2, 300))
    V = rng.normal(0, 5, m)
    V[rng.random(m) < 0.05] = 0.0
    G = V - np.abs(rng.normal(0, 2, m))
    fraction = float(rng.uniform(0.05, 1.0))
    mask = select("border", returns=G, values=V, fraction=fraction)
    score = [closeness(g, v) for g, v in zip(G, V)]
    k = math.ceil(fraction * m)
    expected = sorted(range(m), key=lambda i: (-score[i], i))[:k]  # ties: the earlier point
    assert sorted(np.flatnonzero(mask).tolist()) == sorted(expected)
    # with every V > 0 the order is the paper's G/V, untouched by the V <= 0 rule
    by_ratio = sorted(np.flatnonzero(V > 0), key=lambda i: -G[i] / V[i])
    kept = [i for i in by_ratio if mask[i]]
    assert kept == by_ratio[:len(kept)]


def test_td_rule():
    # eq. (5): r + γ·V(s')·(1 − d) > x·V(s), γ = 0.99, x = 0.96, worked by hand:
    # row 0: 1 + 0.99·10 = 10.9 > 9.6 keep; row 1: 0 + 0.99·9 = 8.91 < 9.6 drop;
    # row 2: terminal, 1.0 > 0.96 keep; row 3: terminal, 0.9 < 0.96 drop;
    # row 4: V = -10, target -10.2 within (1 − x)·10 = 0.4 below V keep; row 5: -10.5 drop
    r = np.array([1.0, 0.0, 1.0, 0.9, -0.3, -0.6])
    V = np.array([10.0, 10.0, 1.0, 1.0, -10.0, -10.0])
    Vn = np.array([10.0, 9.0, 5.0, 5.0, -10.0, -10.0])
    d = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0])
    mask = select("td", values=V, rewards=r, next_values=Vn, terminals=d, gamma=0.99, x=0.96)
    assert mask.tolist() == [True, False, True, False, True, False]


def test_highest_recent():
    G = np.array([3.0, 1.0, 4.0, 1.5, 9.0, 2.0, 6.0, 5.0])
    assert np.flatnonzero(select("highest", returns=G, fraction=0.25)).tolist() == [4, 6]
    assert np.flatnonzero(select("recent", returns=G, fraction=0.25)).tolist() == [6, 7]


def test_bad_method_and_fraction():
    with pytest.raises(ConfigError):
        select("best", returns=np.ones(3))
    with pytest.raises(ConfigError):
        select("highest", returns=np.ones(3), fraction=0.0)


def test_select_pairs_selects_with_the_clipped_envelope(monkeypatch):
    """Step 3 of Algorithm 1 uses min(V, C) (appendix B.3). One-step episodes make G = r; the
    envelope is replaced by one with known values V and clipping value C = 10."""
    import bail.selection.pipeline as algo
    from bail.data import Batch
    from bail.envelope import Envelope

    G = np.array([5.0, 9.0, 3.0, 8.0, 1.0, 7.0, 2.0, 6.0])
    V = np.array([10.0, 30.0, 4.0, 10.0, 2.0, 7.5, 2.5, 20.0])
    obs = np.zeros((8, 2), np.float32)
    batch = Batch(obs, np.zeros((8, 1), np.float32), G.astype(np.float32), obs, np.ones(8, bool), np.zeros(8, bool), {})

    def fake_fit(observations, returns, **kwargs):
        return Envelope([], np.zeros(2), np.ones(2), 10.0, [], 1, 1, 0.0, fitted_values=V)

    monkeypatch.setattr(algo, "fit_envelope", fake_fit)
    sel = algo.select_pairs(batch, "border")
    np.testing.assert_array_equal(sel.returns, G)
    # G / min(V, 10) = .5 .9 .75 .8 .5 .933 .8 .6: the top 2 are rows 5 and 1
    # (unclipped, G / V would pick rows 5 and 3)
    assert np.flatnonzero(sel.mask).tolist() == [1, 5]
