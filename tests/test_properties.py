"""Property-based checks (hypothesis) of returns, clipping and selection against plain loops."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from test_envelope import brute_clip
from test_returns import brute_force

from bail.data.batch import Batch
from bail.envelope import clip_value
from bail.returns import mc_returns
from bail.selection import select

finite = st.floats(-100, 100, allow_nan=False, width=32)


@st.composite
def buffers(draw):
    m = draw(st.integers(1, 60))
    rewards = np.array(draw(st.lists(finite, min_size=m, max_size=m)), np.float32)
    terminals = np.array(draw(st.lists(st.booleans(), min_size=m, max_size=m)))
    timeouts = np.array(draw(st.lists(st.booleans(), min_size=m, max_size=m))) & ~terminals
    obs = np.array(draw(st.lists(st.integers(0, 3), min_size=m + 1, max_size=m + 1)), np.float32)[:, None]
    # next_observations continue the stream inside an episode: ends come from the flags only
    nxt = obs[1:].copy()
    return Batch(obs[:-1], np.zeros((m, 1), np.float32), rewards, nxt, terminals, timeouts)


@settings(max_examples=150, deadline=None)
@given(buffers(), st.sampled_from(["none", "concat", "wrap"]), st.integers(1, 80),
       st.floats(0.5, 0.999))
def test_mc_returns_property(batch, augment, horizon, gamma):
    ends = batch.episode_ends()
    timeouts = ends & ~batch.terminals
    timeouts[-1] = batch.timeouts[-1] and not batch.terminals[-1]
    G = mc_returns(batch.rewards, batch.terminals, timeouts, gamma=gamma, horizon=horizon, augment=augment,
                   observations=batch.observations, next_observations=batch.next_observations)
    np.testing.assert_allclose(G, brute_force(batch, gamma, horizon, augment), rtol=1e-9, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(-20, 20), st.integers(-20, 20)), min_size=1, max_size=120),
       st.integers(1, 30))
def test_clip_value_property(points, window):
    V = np.array([p[0] for p in points], float)
    G = np.array([p[1] for p in points], float)
    assert clip_value(V, G, window) == brute_clip(V, G, window)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.1, 100), st.floats(-50, 100)), min_size=1, max_size=200),
       st.floats(0.01, 1.0))
def test_border_property(points, fraction):
    V = np.array([p[0] for p in points])
    G = np.array([p[1] for p in points])
    mask = select("border", returns=G, values=V, fraction=fraction)
    k = math.ceil(fraction * len(V))
    assert mask.sum() == k
    ratio = G / V
    if k < len(V):
        assert ratio[mask].min() >= ratio[~mask].max()
