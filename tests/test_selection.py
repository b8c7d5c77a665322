import math

import numpy as np
import pytest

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
    ratio = G / V
    # brute force: every kept ratio is >= every dropped ratio
    if k < m:
        assert ratio[mask].min() >= ratio[~mask].max()


def test_border_shifts_nonpositive_values():
    V = np.array([-1.0, 0.0, 2.0, 3.0])
    G = np.array([-1.5, -0.1, 1.0, 2.9])
    with pytest.warns(UserWarning, match="shifting"):
        mask = select("border", returns=G, values=V, fraction=0.5)
    ratio = (G + 2) / (V + 2)  # shifted so that min V = 1
    assert set(np.flatnonzero(mask)) == set(np.argsort(-ratio)[:2])


def test_td_rule():
    r = np.array([1.0, 0.0, 1.0])
    V = np.array([10.0, 10.0, 1.0])
    Vn = np.array([10.0, 10.0, 5.0])
    d = np.array([0.0, 0.0, 1.0])
    mask = select("td", returns=None, values=V, rewards=r, next_values=Vn, terminals=d, gamma=0.99, x=0.96)
    expected = [r[i] + 0.99 * Vn[i] * (1 - d[i]) > 0.96 * V[i] for i in range(3)]
    assert mask.tolist() == expected == [True, True, True]
    assert not select("td", values=np.array([2.0]), rewards=np.array([1.0]), next_values=np.array([0.5]),
                      terminals=np.array([0.0]), x=0.96)[0]


def test_highest_recent_all():
    G = np.array([3.0, 1.0, 4.0, 1.5, 9.0, 2.0, 6.0, 5.0])
    assert np.flatnonzero(select("highest", returns=G, fraction=0.25)).tolist() == [4, 6]
    assert np.flatnonzero(select("recent", returns=G, fraction=0.25)).tolist() == [6, 7]
    assert select("all", returns=G).all()


def test_bad_method_and_fraction():
    with pytest.raises(ConfigError):
        select("best", returns=np.ones(3))
    with pytest.raises(ConfigError):
        select("highest", returns=np.ones(3), fraction=0.0)
