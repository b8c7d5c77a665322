import numpy as np
import pytest

from bail.data.batch import Batch
from bail.errors import ConfigError
from bail.returns import mc_returns
from bail.selection.pipeline import SelectionConfig, batch_returns


def random_buffer(rng, n_episodes=12, max_len=40, obs_dim=3):
    """Episodes of random length, each ending by terminal, timeout, no flag (obs jump) or the buffer
    end (a partial last episode, unflagged)."""
    obs, nxt, rew, term, tout = [], [], [], [], []
    for ep in range(n_episodes):
        length = int(rng.integers(1, max_len))
        states = rng.normal(size=(length + 1, obs_dim)) + 10 * ep
        kind = rng.choice(["terminal", "timeout", "none"])
        obs.append(states[:-1]); nxt.append(states[1:])
        rew.append(rng.normal(size=length))
        t = np.zeros(length, bool); o = np.zeros(length, bool)
        if ep < n_episodes - 1:
            t[-1] = kind == "terminal"; o[-1] = kind == "timeout"
        term.append(t); tout.append(o)
    cat = np.concatenate
    return Batch(cat(obs).astype(np.float32), np.zeros((sum(map(len, rew)), 1), np.float32),
                 cat(rew).astype(np.float32), cat(nxt).astype(np.float32), cat(term), cat(tout))


def brute_force(batch, gamma, horizon, augment):
    """The plainest double loop over the definition of each mode."""
    r = batch.rewards.astype(np.float64)
    ends = batch.episode_ends()
    term = batch.terminals
    timeout = ends & ~term
    m = len(r)
    G = np.zeros(m)
    nearest: dict[int, int] = {}
    for i in range(m):
        s = i
        while s > 0 and not ends[s - 1]:
            s -= 1
        e = i
        while not ends[e]:
            e += 1
        t, k = i, 0
        while True:
            G[i] += gamma ** k * r[t]
            k += 1
            if augment != "none" and k == horizon:
                break
            if augment == "none":
                if t == e:
                    break
                t += 1
            elif augment == "concat":
                if term[t] or t == m - 1:
                    break
                t += 1
            else:  # wrap
                if t == e:
                    if not timeout[e] or e == m - 1 and not batch.timeouts[e]:
                        break
                    if e not in nearest:  # the episode's state nearest its final next state
                        d = [np.sum((batch.observations[q].astype(np.float64)
                                     - batch.next_observations[e]) ** 2) for q in range(s, e + 1)]
                        nearest[e] = s + int(np.argmin(d))
                    t = nearest[e]
                else:
                    t += 1
    return G


def call(batch, augment, gamma, horizon):
    ends = batch.episode_ends()
    timeouts = ends & ~batch.terminals
    if augment == "wrap":
        # The buffer's unflagged last index is an end but not a timeout: no wrapping there.
        timeouts[-1] = batch.timeouts[-1] and not batch.terminals[-1]
    return mc_returns(batch.rewards, batch.terminals, timeouts, gamma=gamma, horizon=horizon,
                      augment=augment, observations=batch.observations,
                      next_observations=batch.next_observations)


@pytest.mark.parametrize("augment", ["none", "concat", "wrap"])
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("horizon", [1, 7, 1000])
def test_matches_brute_force(augment, seed, horizon):
    rng = np.random.default_rng(seed)
    batch = random_buffer(rng)
    G = call(batch, augment, 0.99, horizon)
    assert G.dtype == np.float64
    np.testing.assert_allclose(G, brute_force(batch, 0.99, horizon, augment), rtol=0, atol=1e-9)


def test_concat_continues_over_timeout_but_not_terminal():
    r = np.ones(6)
    term = np.array([0, 0, 1, 0, 0, 0], bool)
    tout = np.array([0, 1, 0, 0, 0, 0], bool)
    G = mc_returns(r, term, tout, gamma=0.5, horizon=1000)
    np.testing.assert_allclose(G[:3], [1.75, 1.5, 1.0])  # the timeout at 1 continues to 2
    np.testing.assert_allclose(G[3:], [1.75, 1.5, 1.0])  # the buffer end stops the sum
    np.testing.assert_allclose(mc_returns(r, term, tout, gamma=0.5, augment="none")[:3], [1.5, 1.0, 1.0])


def test_wrap_is_exactly_horizon_terms():
    # One timeout episode whose final state equals its first: it cycles over the whole episode.
    obs = np.array([[0.0], [1.0], [2.0]])
    nxt = np.array([[1.0], [2.0], [0.0]])
    r = np.array([1.0, 2.0, 3.0])
    G = mc_returns(r, np.zeros(3, bool), np.array([0, 0, 1], bool), gamma=0.9, horizon=5,
                   augment="wrap", observations=obs, next_observations=nxt)
    w = 0.9 ** np.arange(5)
    np.testing.assert_allclose(G, [w @ [1, 2, 3, 1, 2], w @ [2, 3, 1, 2, 3], w @ [3, 1, 2, 3, 1]])


def test_bad_arguments():
    with pytest.raises(ConfigError):
        mc_returns(np.ones(3), np.zeros(3), np.zeros(3), augment="bogus")
    with pytest.raises(ConfigError):
        mc_returns(np.ones(3), np.zeros(3), np.zeros(3), augment="wrap")


def inferred_boundary_batch(last_flagged_timeout=False):
    """Three episodes, γ = 0.5, rewards 1..6, 1-dim states:
    [0, 1] ends with a terminal flag; [2, 3] ends with no flag, only next_observations[3] (= 10)
    differs from observations[4] (= 20); [4, 5] is the buffer's unflagged end (or, if asked, a
    flagged timeout). The last next_observation of each of the last two episodes is the episode's
    first state, so 'wrap' re-enters at its start."""
    obs = np.array([[0.0], [1.0], [10.0], [11.0], [20.0], [21.0]], np.float32)
    nxt = np.array([[1.0], [2.0], [11.0], [10.0], [21.0], [20.0]], np.float32)
    term = np.array([0, 1, 0, 0, 0, 0], bool)
    tout = np.array([0, 0, 0, 0, 0, last_flagged_timeout], bool)
    return Batch(obs, np.zeros((6, 1), np.float32), np.arange(1, 7, dtype=np.float32), nxt, term, tout)


@pytest.mark.parametrize("augment, horizon, expected", [
    # eq. (1) per episode: [1 + 2/2, 2 | 3 + 4/2, 4 | 5 + 6/2, 6]
    ("none", 1000, [2.0, 2.0, 5.0, 4.0, 8.0, 6.0]),
    # §4.1: the next episode is concatenated across the inferred boundary (never across the
    # terminal): G3 = 4 + (5 + 3)/2 = 8, G2 = 3 + 8/2 = 7.
    ("concat", 1000, [2.0, 2.0, 7.0, 8.0, 8.0, 6.0]),
    # ... the same sums cut at H = 2 terms: G2 = 3 + 2, G3 = 4 + 5/2.
    ("concat", 2, [2.0, 2.0, 5.0, 6.5, 8.0, 6.0]),
    # 'wrap' treats the inferred boundary as a timeout and cycles over [2, 3] for H = 4 terms:
    # G2 = 3 + 4/2 + 3/4 + 4/8 = 6.25, G3 = 4 + 3/2 + 4/4 + 3/8 = 6.875; the unflagged buffer end
    # is not a timeout, so [4, 5] keeps its plain return.
    ("wrap", 4, [2.0, 2.0, 6.25, 6.875, 8.0, 6.0]),
])
def test_batch_returns_with_inferred_boundaries(augment, horizon, expected):
    batch = inferred_boundary_batch()
    assert not batch.timeouts.any()
    G = batch_returns(batch, SelectionConfig(gamma=0.5, horizon=horizon, augment=augment))
    np.testing.assert_allclose(G, expected, rtol=0, atol=1e-12)


def test_batch_returns_wraps_a_flagged_last_timeout_but_not_an_unflagged_end():
    # With a timeout flag on the last transition, [4, 5] cycles too:
    # G4 = 5 + 6/2 + 5/4 + 6/8 = 10, G5 = 6 + 5/2 + 6/4 + 5/8 = 10.625.
    cfg = SelectionConfig(gamma=0.5, horizon=4, augment="wrap")
    G = batch_returns(inferred_boundary_batch(last_flagged_timeout=True), cfg)
    np.testing.assert_allclose(G, [2.0, 2.0, 6.25, 6.875, 10.0, 10.625], rtol=0, atol=1e-12)
