import math

import numpy as np
import pytest

from bail.envelope import clip_value, clip_window, envelope_loss, fit_envelope


def brute_clip(V, G, W):
    """Appendix B.3 read literally. With the points in ascending order of V, V "begins to deviate
    from the Monte Carlo return at s_i if V(s_j) > G_j for i <= j < i + W"; the deviation meant is
    the one on the right of Figure 1, which runs to the highest V, and it begins where the
    envelope last met the returns (a point with G >= V just before s_i). C = V(s_i) there;
    with no such point nothing deviates and C = max V."""
    pts = sorted(zip(V, G), key=lambda p: p[0])
    m = len(pts)
    C = pts[-1][0]
    for i in range(1, m):
        begins = pts[i - 1][0] <= pts[i - 1][1] and i + W <= m and all(v > g for v, g in pts[i:i + W])
        runs_to_the_top = all(v > g for v, g in pts[i:])
        if begins and runs_to_the_top:
            C = pts[i][0]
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


def test_clip_value_hand_computed():
    V = np.arange(1.0, 21.0)  # 20 points, already in ascending order
    G = V - 1
    # the envelope never meets the returns: nothing deviates, C = max V (not min V)
    V_lin = np.linspace(1, 100, 1000)
    assert clip_value(V_lin, V_lin - 1, 10) == 100.0
    # last contact at V = 6 (G = 6): the 14 points above it all lie under V, a run of >= W = 10
    G[5] = 6.0
    assert clip_value(V, G, 10) == 7.0
    # shuffled input gives the same answer
    perm = np.random.default_rng(0).permutation(20)
    assert clip_value(V[perm], G[perm], 10) == 7.0
    # a contact at V = 15 leaves a run of 5 < W: no deviation, C = max V
    G[14] = 15.5
    assert clip_value(V, G, 10) == 20.0
    assert clip_value(V, G, 5) == 16.0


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
    # C is the V of the first point of the final run of points under the envelope (appendix B.3)
    assert env.clip == brute_clip(V, G, clip_window(len(G)))
    assert np.all(env.clipped_values(obs) == np.minimum(V, env.clip))


def test_early_stopping_restores_best_parameters():
    obs, G = make_data(1, m=1000)
    env = fit_envelope(obs, G, seed=1, batch_size=50, max_epochs=30, patience=2, lr=3e-2)
    losses = [h["val_loss"] for h in env.history]
    assert env.best_epoch == 1 + int(np.argmin(losses))
    # the returned parameters reproduce the best epoch's validation loss, not the last epoch's
    import jax.numpy as jnp
    rng = np.random.default_rng(1)
    from bail.envelope.fit import _split
    _, val = _split(G, 0.2, rng)
    params = [{k: jnp.asarray(v) for k, v in layer.items()} for layer in env.layers]
    vl = float(envelope_loss(params, jnp.asarray(obs[val]), jnp.asarray(G[val], jnp.float32), 10_000.0))
    assert vl == pytest.approx(min(losses), rel=1e-5)
    if len(losses) > env.best_epoch:
        assert losses[-1] > min(losses)


def test_split_keeps_highest_return_in_training():
    from bail.envelope.fit import _split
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


def test_envelope_stats_hand_computed():
    from bail.envelope import envelope_stats
    V = np.array([1.0, 2.0, -1.0, 5.0])
    G = np.array([1.5, 1.0, -2.0, 3.0])  # one point above V; gaps -0.5, 1, 1, 2
    assert envelope_stats(V, G, None) == {"fraction_above": 0.25, "fraction_at_or_below": 0.75,
                                          "mean_gap": 0.875, "nonpositive_values": 1}
    assert envelope_stats(V, G, 0.0)["nonpositive_values"] == 4


def test_fit_schedule_hand_computed():
    from bail.envelope import EnvelopeConfig, fit_schedule
    cfg = EnvelopeConfig()
    # 1 M points: 800 k training points / 1000 = 800 updates an epoch; 50 epochs, patience 4, every epoch
    assert fit_schedule(cfg, 800) == (40_000, 3_200, 1)
    # 20 k points: 16 updates an epoch, validated every 800 // 16 = 50 epochs (800 updates)
    assert fit_schedule(cfg, 16) == (40_000, 3_200, 50)
    assert fit_schedule(cfg, 2) == (40_000, 3_200, 400)
    assert fit_schedule(cfg, 3000) == (40_000, 3_200, 1)  # epochs longer than val_every: every epoch
    assert fit_schedule(EnvelopeConfig(val_every=100), 30) == (40_000, 3_200, 3)
    # the authors' epoch counting, at any size
    assert fit_schedule(EnvelopeConfig(max_epochs=50, patience=4), 16) == (800, 64, 1)
    assert fit_schedule(EnvelopeConfig(max_epochs=7), 16) == (112, 64, 1)
    from bail.errors import ConfigError
    for bad in ({"max_updates": 0}, {"patience_updates": -1}, {"val_every": 0}, {"max_epochs": 0, "patience": 2}):
        with pytest.raises(ConfigError):
            fit_schedule(EnvelopeConfig(**bad), 16)


def stops_here(history, budget, patience, epoch_updates):
    """The stopping rule from its definition, one check at a time: index of the check the fit
    stops after (the budget is spent, or `patience` updates have passed since the best check)."""
    best_loss, best_update = math.inf, 0
    for i, h in enumerate(history):
        if h["val_loss"] < best_loss:
            best_loss, best_update = h["val_loss"], h["updates"]
        elif h["updates"] - best_update >= patience:
            return i
        if h["updates"] >= budget:
            return i
    return None


@pytest.mark.parametrize("kw", [dict(max_updates=300, patience_updates=60, val_every=20),
                                dict(max_updates=150, patience_updates=1000, val_every=45),
                                dict(max_epochs=12, patience=2)])
def test_fit_counts_its_budget_and_patience_in_updates(kw):
    obs, G = make_data(4, m=500)  # 400 training points, minibatch 40: 10 updates an epoch
    env = fit_envelope(obs, G, seed=0, batch_size=40, lr=3e-2, **kw)
    E = 10
    every = max(1, kw.get("val_every", 800) // E) * E if "max_epochs" not in kw else E
    budget = kw["max_updates"] if "max_updates" in kw else kw["max_epochs"] * E
    patience = kw["patience_updates"] if "patience_updates" in kw else kw["patience"] * E
    ups = [h["updates"] for h in env.history]
    assert ups == [min(every * (i + 1), -(-budget // E) * E) for i in range(len(ups))]
    assert [h["epoch"] for h in env.history] == [u // E for u in ups]
    assert stops_here(env.history, budget, patience, E) == len(ups) - 1
    losses = [h["val_loss"] for h in env.history]
    assert env.best_update == ups[int(np.argmin(losses))] and env.best_epoch == env.best_update // E
    assert env.val_loss == min(losses)


def test_update_counting_is_the_epoch_counting_where_an_epoch_is_val_every_updates():
    # the 1 M-point case in miniature: 10 updates an epoch = val_every, so 50 epochs with a
    # patience of 4 are 500 and 40 updates, and both fits are the same bit for bit
    obs, G = make_data(5, m=500)
    a = fit_envelope(obs, G, seed=2, batch_size=40, lr=3e-2, max_updates=500, patience_updates=40, val_every=10)
    b = fit_envelope(obs, G, seed=2, batch_size=40, lr=3e-2, max_epochs=50, patience=4)
    np.testing.assert_array_equal(a.fitted_values, b.fitted_values)
    assert a.history == [dict(h, seconds=a.history[i]["seconds"]) for i, h in enumerate(b.history)]


def brute_combine(values, rule, val_losses):
    """The ensemble rules from their definitions, point by point."""
    n, m = len(values), len(values[0])
    if rule == "best":
        best = min(range(n), key=lambda k: (val_losses[k], k))
        return [values[best][i] for i in range(m)]
    if rule == "min":
        return [min(values[k][i] for k in range(n)) for i in range(m)]
    return [sum(values[k][i] for k in range(n)) / n for i in range(m)]


@pytest.mark.parametrize("rule", ["mean", "min", "best"])
@pytest.mark.parametrize("seed", range(5))
def test_combine_matches_brute_force(rule, seed):
    from bail.envelope import combine
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 6)), int(rng.integers(1, 50))
    values = rng.normal(size=(n, m))
    losses = rng.choice([0.5, 1.0, 2.0], size=n)  # ties: the first member with the lowest loss
    np.testing.assert_allclose(combine(values, rule, losses), brute_combine(values.tolist(), rule, losses.tolist()),
                               rtol=1e-12)


SMALL = dict(hidden=(32, 32), batch_size=50, lr=1e-2, max_updates=120, patience_updates=1000, val_every=24)


@pytest.mark.parametrize("rule", ["mean", "min", "best"])
def test_ensemble_is_its_members_fitted_apart_and_combined(rule, monkeypatch):
    import bail.envelope.fit
    from bail.envelope import EnvelopeEnsemble
    from bail.seeds import envelope_streams
    obs, G = make_data(6, m=300)
    ens = fit_envelope(obs, G, seed=4, ensemble=3, ensemble_rule=rule, **SMALL)
    assert isinstance(ens, EnvelopeEnsemble) and len(ens.members) == 3
    for k, member in enumerate(ens.members):
        # member k alone: the single-network program with member k's streams
        monkeypatch.setattr(bail.envelope.fit, "envelope_streams", lambda seed, member, k=k: envelope_streams(seed, k))
        alone = fit_envelope(obs, G, seed=4, **SMALL)
        np.testing.assert_allclose(member.fitted_values, alone.fitted_values, atol=2e-3)  # vmap rounding
        np.testing.assert_allclose([h["val_loss"] for h in member.history],
                                   [h["val_loss"] for h in alone.history], rtol=1e-3)
        assert member.best_update == alone.best_update
    monkeypatch.undo()
    # member 0 is the plain fit of the seed; the members differ (initialisation and split)
    np.testing.assert_allclose(ens.members[0].fitted_values, fit_envelope(obs, G, seed=4, **SMALL).fitted_values,
                               atol=2e-3)
    assert not np.allclose(ens.members[0].fitted_values, ens.members[1].fitted_values)
    V = brute_combine([m.fitted_values.tolist() for m in ens.members], rule, [m.val_loss for m in ens.members])
    np.testing.assert_allclose(ens.fitted_values, V, rtol=1e-12)
    np.testing.assert_allclose(ens.values(obs), V, rtol=1e-12)
    # clipping applies to the combined V
    assert ens.clip == brute_clip(ens.fitted_values, G, clip_window(len(G)))
    assert np.all(ens.clipped_values(obs) == np.minimum(ens.values(obs), ens.clip))
    assert ens.chosen == (int(np.argmin([m.val_loss for m in ens.members])) if rule == "best" else None)


def test_ensemble_members_stop_on_their_own():
    obs, G = make_data(7, m=500)
    ens = fit_envelope(obs, G, seed=0, ensemble=4, batch_size=40, lr=3e-2, max_updates=600,
                       patience_updates=30, val_every=10)
    for m in ens.members:
        assert stops_here(m.history, 600, 30, 10) == len(m.history) - 1
        assert m.best_update == m.history[int(np.argmin([h["val_loss"] for h in m.history]))]["updates"]


@pytest.mark.parametrize("bad", [dict(ensemble=0), dict(ensemble=-2), dict(ensemble_rule="median")])
def test_bad_ensemble_settings_are_config_errors(bad):
    from bail.errors import ConfigError
    obs, G = make_data(0, m=100)
    with pytest.raises(ConfigError):
        fit_envelope(obs, G, **bad)


@pytest.mark.parametrize("n", [1, 7, 2400, 70_000])
def test_batched_epoch_shuffles_equal_one_jax_permutation_per_epoch(n):
    """The fit draws several epochs' shuffles in one dispatch and sorts them in NumPy; they must
    be, bit for bit, the sequence `key, sub = split(key); jax.random.permutation(sub, n)`."""
    import jax

    from bail.envelope.fit import _permute, _shuffle_keys
    key = jax.random.PRNGKey(3)
    expected = []
    k = key
    for _ in range(3):
        k, sub = jax.random.split(k)
        expected.append(np.asarray(jax.random.permutation(sub, n)))
    next_key, sort_keys = _shuffle_keys(key, 3, n)
    np.testing.assert_array_equal(np.asarray(next_key), np.asarray(k))
    for want, keys in zip(expected, np.asarray(sort_keys)):
        np.testing.assert_array_equal(_permute(keys), want)
