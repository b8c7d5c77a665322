"""bail-weighted (paper §6, third avenue): the weights, their β, the weighted sampler, end to end."""

import json
import math

import jax
import numpy as np
import pytest
from conftest import closeness, run_ok, run_user_error
from test_cli import FAST

from bail.errors import ConfigError
from bail.imitation import BCConfig, bc_program, draw_rows, sampling_counts
from bail.loop import run_program
from bail.selection import (
    beta_for_fraction,
    border_score,
    effective_fraction,
    imitation_weights,
)
from bail.selection.pipeline import SelectionConfig, pair_weights


def brute_weight(g, v, beta):
    """w = exp((G/V − 1)/β) capped at 1 (the weight of a pair on the envelope), with G/V read as
    the closeness 1 − (V − G)/|V| of eq. (4) (conftest.closeness), one pair at a time."""
    s = closeness(g, v)
    if s == -math.inf:
        return 0.0
    return 1.0 if s >= 1 else math.exp((s - 1) / beta)


def brute_ess_fraction(w, m):
    return sum(w) ** 2 / sum(x * x for x in w) / m


def random_pairs(seed, m=None):
    rng = np.random.default_rng(seed)
    m = m or int(rng.integers(2, 200))
    V = rng.normal(50, 30, m)
    V[rng.random(m) < 0.05] = 0.0  # V = 0: scores ±∞ or 1
    G = V - np.abs(rng.normal(0, 20, m))
    above = rng.random(m) < 0.05
    G[above] = V[above] + rng.random(above.sum())
    return G, V


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("beta", [0.01, 0.3, 5.0])
def test_weights_match_brute_force(seed, beta):
    G, V = random_pairs(seed)
    w = imitation_weights(border_score(G, V), beta)
    np.testing.assert_allclose(w, [brute_weight(g, v, beta) for g, v in zip(G, V)], rtol=1e-12, atol=0)
    assert effective_fraction(w) == pytest.approx(brute_ess_fraction(list(w), len(w)), rel=1e-12)


def test_weights_hand_computed():
    # V = 100: G = 100 on the envelope (1), G = 90 a 10 % gap (e^-1 at β = 0.1), G = 120 above (capped, 1);
    # V = 0 with G = -1 weighs 0; V = -50, G = -55: gap 5/50 = 10 % (e^-1)
    G = np.array([100.0, 90.0, 120.0, -1.0, -55.0])
    V = np.array([100.0, 100.0, 100.0, 0.0, -50.0])
    np.testing.assert_allclose(imitation_weights(border_score(G, V), 0.1), [1, math.e ** -1, 1, 0, math.e ** -1])
    np.testing.assert_array_equal(imitation_weights(border_score(G, V), math.inf), [1, 1, 1, 0, 1])
    # ESS of weights 1 on k of m pairs is k/m: BAIL's hard selection of p has effective fraction p
    assert effective_fraction(np.r_[np.ones(25), np.zeros(75)]) == 0.25


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("target", [0.1, 0.25, 0.6])
def test_beta_gives_the_target_effective_fraction(seed, target):
    G, V = random_pairs(seed, m=300)
    score = border_score(G, V)
    beta = beta_for_fraction(score, target)
    w = [brute_weight(g, v, beta) for g, v in zip(G, V)]
    assert brute_ess_fraction(w, len(w)) == pytest.approx(target, rel=1e-6)
    # the fraction grows with β (brute force on a grid), so the β is the only one
    grid = np.geomspace(1e-4, 1e3, 60)
    fr = [brute_ess_fraction([brute_weight(g, v, b) for g, v in zip(G, V)], len(G)) for b in grid]
    assert all(a <= b + 1e-12 for a, b in zip(fr, fr[1:]))


def test_beta_limits():
    score = np.array([1.0, 0.5, 0.2, -math.inf])
    assert beta_for_fraction(score, 1.0) == math.inf  # 3 finite scores: at most 3/4 effective
    assert beta_for_fraction(score, 0.75) == math.inf  # the upper limit, reached as β → ∞
    assert beta_for_fraction(score, 0.7) < math.inf
    assert beta_for_fraction(score, 0.1) == 1e-12  # below the one pair on the envelope: the limit β → 0
    with pytest.raises(ConfigError, match=r"weight_fraction must be in \(0, 1\]"):  # checked once, by the config
        SelectionConfig(weight_fraction=0.0)
    with pytest.raises(ConfigError, match="positive"):
        imitation_weights(score, 0.0)


@pytest.mark.parametrize("pool", [1.0, 0.5])
def test_pair_weights_pool_normalised(pool):
    G, V = random_pairs(3, m=400)
    score = border_score(G, V)
    w, beta = pair_weights(score, SelectionConfig(weight_pool=pool, weight_fraction=0.2))
    order = sorted(range(len(score)), key=lambda i: -score[i])  # top ⌈pool·m⌉ by score, stable
    in_pool = set(order[:math.ceil(pool * len(score))])
    raw = [brute_weight(G[i], V[i], beta) if i in in_pool else 0.0 for i in range(len(G))]
    np.testing.assert_allclose(w, np.array(raw) / sum(raw), rtol=1e-10, atol=1e-300)
    assert brute_ess_fraction(raw, len(G)) == pytest.approx(0.2, rel=1e-6)
    w2, beta2 = pair_weights(score, SelectionConfig(weight_beta=0.7))
    assert beta2 == 0.7 and np.isclose(w2.sum(), 1.0)
    for bad in (dict(weight_beta=0.0), dict(weight_beta=-1.0), dict(weight_fraction=0.0), dict(weight_pool=0.0)):
        with pytest.raises(ConfigError):
            pair_weights(score, SelectionConfig(**bad))


def test_sampling_counts_and_draws():
    w = np.array([0.5, 0.0, 0.25, 0.125, 0.125, 1e-12])
    counts = sampling_counts(w, bits=10)  # ⌊w/Σw · 1024⌋, by hand: Σw = 1 + 1e-12
    assert counts.tolist() == [511, 0, 255, 127, 127, 0]
    cdf = jax.numpy.asarray(np.cumsum(counts), jax.numpy.int32)
    idx = np.asarray(draw_rows(jax.random.PRNGKey(0), cdf, 200_000))
    freq = np.bincount(idx, minlength=len(w)) / len(idx)
    np.testing.assert_allclose(freq, counts / counts.sum(), atol=0.005)  # ~5 standard errors
    assert freq[1] == 0 and freq[5] == 0


def test_weighted_bc_fits_the_weighted_mean_action():
    # one state, two actions: the minimiser of the weighted BC loss Σ w_i (π(s) − a_i)² / Σw is the
    # weighted mean action 0.75·0.5 + 0.25·(−0.5) = 0.25 (uniform BC would give 0)
    obs = np.ones((2, 2), np.float32)
    act = np.array([[0.5], [-0.5]], np.float32)
    prog = bc_program(obs, act, np.array([-1.0]), np.array([1.0]), BCConfig(hidden=(16,), batch_size=256),
                      weights=np.array([3.0, 1.0]))
    policy = run_program(prog, 1000, 1000, seed=0)
    np.testing.assert_allclose(policy(obs[:1]), [[0.25]], atol=0.03)


def test_train_bail_weighted_end_to_end(tiny_h5, tmp_path, capsys, fast_envelope):
    run = tmp_path / "w"
    out = run_ok(["train", *fast_envelope, "--dataset", str(tiny_h5), "--algo", "bail-weighted", "--out", str(run), *FAST], capsys)
    assert "final evaluation after 200 updates" in out
    env = json.loads((run / "envelope.json").read_text())
    assert env["effective_fraction"] == pytest.approx(0.25, rel=1e-6) and env["weight_beta"] > 0
    config = json.loads((run / "config.json").read_text())
    assert config["selection"]["weight_beta"] is None and config["selection"]["weight_fraction"] is None
    run_ok(["train", *fast_envelope, "--dataset", str(tiny_h5), "--algo", "bail-weighted", "--out", str(tmp_path / "b"),
            "--weight-beta", "0.5", *FAST], capsys)
    assert json.loads((tmp_path / "b" / "envelope.json").read_text())["weight_beta"] == 0.5
    for bad in (["--weight-beta", "0"], ["--weight-beta", "-1"], ["--weight-beta", "x"], ["--weight-fraction", "0"],
                ["--weight-fraction", "1.5"]):
        run_user_error(["train", *fast_envelope, "--dataset", str(tiny_h5), "--algo", "bail-weighted", *bad, *FAST], capsys)
