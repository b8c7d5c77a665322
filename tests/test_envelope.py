import math

import numpy as np
import pytest

from bail.envelope import clip_value, clip_window, envelope_loss, fit_envelope


def brute_clip(V, G, W):
    """Appendix B.3 read literally: walk windows of W points down from the highest V."""
    pts = sorted(zip(V, G), key=lambda p: p[0])
    m = len(pts)
    C = pts[-1][0]
    top = m
    while top > 0:
        window = pts[max(0, top - W):top]
        if any(v <= g for v, g in window):
            break
        C = window[0][0]
        top -= W
    return C


@pytest.mark.parametrize("seed", range(20))
def test_clip_value_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 400))
    V = rng.normal(size=m)
    G = V - np.abs(rng.normal(size=m))
    above = rng.random(m) < rng.choice([0.0, 0.01, 0.05, 0.3])
    G[above] = V[above] + rng.random(above.sum())
    W = int(rng.integers(1, 50))
    assert clip_value(V, G, W) == brute_clip(V, G, W)


def test_clip_window():
    assert clip_window(150_000) == 1500
    assert clip_window(5_000_000) == 10_000
    assert clip_window(50) == 1


def test_loss_penalises_points_above():
    import jax.numpy as jnp
    params = [{"w": jnp.zeros((1, 1)), "b": jnp.array([1.0])}]
    obs = jnp.zeros((2, 1))
    # V = 1 everywhere: G = 0 is below (weight 1), G = 2 is above (weight K).
    assert float(envelope_loss(params, obs, jnp.array([0.0, 2.0]), 10.0)) == pytest.approx((1 + 10) / 2)


def make_data(seed, m=3000):
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, size=(m, 3)).astype(np.float32)
    G = 10 * np.sin(2 * obs[:, 0]) + 5 * obs[:, 1] ** 2 - 5 * rng.random(m)
    return obs, G


def test_envelope_lies_above_returns():
    obs, G = make_data(0)
    env = fit_envelope(obs, G, seed=0, batch_size=100)
    V = env.values(obs)
    assert np.mean(V >= G) >= 0.99
    # an envelope, not a constant: it follows the returns' shape
    assert np.corrcoef(V, G)[0, 1] > 0.7
    assert env.clip is not None and env.clip == clip_value(V, G, clip_window(len(G)))
    assert np.all(env.clipped_values(obs) <= env.clip)


def test_early_stopping_restores_best_parameters():
    obs, G = make_data(1, m=1000)
    env = fit_envelope(obs, G, seed=1, batch_size=50, max_epochs=30, patience=2, lr=3e-2)
    losses = [h["val_loss"] for h in env.history]
    assert env.best_epoch == 1 + int(np.argmin(losses))
    # the returned parameters reproduce the best epoch's validation loss, not the last epoch's
    import jax.numpy as jnp
    rng = np.random.default_rng(1)
    from bail.envelope import _split
    _, val = _split(G, 0.2, rng)
    params = [{k: jnp.asarray(v) for k, v in layer.items()} for layer in env.layers]
    vl = float(envelope_loss(params, jnp.asarray(obs[val]), jnp.asarray(G[val], jnp.float32), 10_000.0))
    assert vl == pytest.approx(min(losses), rel=1e-5)
    if len(losses) > env.best_epoch:
        assert losses[-1] > min(losses)


def test_split_keeps_highest_return_in_training():
    from bail.envelope import _split
    for seed in range(20):
        G = np.random.default_rng(seed).normal(size=50)
        train, val = _split(G, 0.2, np.random.default_rng(seed))
        assert int(np.argmax(G)) in train
        assert sorted(np.r_[train, val]) == list(range(50)) and len(val) == 10


def test_fit_is_deterministic():
    obs, G = make_data(2, m=500)
    a = fit_envelope(obs, G, seed=3, batch_size=100, max_epochs=3)
    b = fit_envelope(obs, G, seed=3, batch_size=100, max_epochs=3)
    np.testing.assert_array_equal(a.values(obs), b.values(obs))
    assert math.isclose(a.clip, b.clip)


@pytest.mark.parametrize("n", [1, 2, 10, 1000, 70_000])
def test_host_permutation_is_jax_permutation_bit_for_bit(n):
    import jax

    from bail.envelope import permutation
    for seed in range(3):
        key = jax.random.PRNGKey(seed)
        np.testing.assert_array_equal(permutation(key, n), np.asarray(jax.random.permutation(key, n)))
