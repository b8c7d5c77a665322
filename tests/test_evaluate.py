"""Tests for bail.evaluate: batched roll-outs equal a plain one-env-at-a-time loop."""

import jax
import numpy as np
import pytest

import bail.evaluate
from bail.envs import make_env, normalized_score
from bail.evaluate import EvalResult, evaluate
from bail.nets import Policy, init_mlp, to_numpy

ENV = "Hopper-v5"


def reference_returns(policy, env_id, episodes, seed):
    """The plainest loop: one env at a time, the policy called on a batch of one observation."""
    returns, lengths = [], []
    for i in range(episodes):
        env = make_env(env_id)
        obs, _ = env.reset(seed=seed + i)
        total, steps, done = 0.0, 0, False
        while not done:
            action = np.asarray(policy(obs[None]))[0]
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            steps += 1
            done = terminated or truncated
        env.close()
        returns.append(total)
        lengths.append(steps)
    return np.array(returns), np.array(lengths)


def elementwise_policy(obs):
    """Row-independent to the last bit (no BLAS), so batched and single calls agree exactly."""
    return np.tanh(0.5 * obs[:, 2:5] - 0.1 * obs[:, 5:8])


def random_init_policy(seed=0):
    layers = to_numpy(init_mlp(jax.random.PRNGKey(seed), [11, 400, 300, 3], out_scale=3e-3))
    return Policy(layers, np.zeros(11, np.float32), np.ones(11, np.float32),
                  -np.ones(3, np.float32), np.ones(3, np.float32))


def test_matches_one_env_at_a_time_loop_exactly():
    result = evaluate(elementwise_policy, ENV, episodes=4, seed=3)
    ref_returns, ref_lengths = reference_returns(elementwise_policy, ENV, 4, 3)
    np.testing.assert_array_equal(result.returns, ref_returns)
    np.testing.assert_array_equal(result.lengths, ref_lengths)
    assert len(set(ref_lengths.tolist())) > 1  # episodes of different lengths: masking exercised


def test_matches_loop_for_mlp_policy():
    # A batched matmul may differ from a single-row one in the last bit, so compare closely.
    policy = random_init_policy()
    result = evaluate(policy, ENV, episodes=3, seed=0)
    ref_returns, ref_lengths = reference_returns(policy, ENV, 3, 0)
    np.testing.assert_array_equal(result.lengths, ref_lengths)
    np.testing.assert_allclose(result.returns, ref_returns, rtol=1e-4)


class CountingEnv:
    """A toy environment with hand-checkable returns: reset with seed s, an episode lasts s + 1
    steps and every step pays 100·a[0]. The policy below plays a[0] = s + 1, so episode s
    returns 100·(s + 1)²: 100, 400, 900 for seeds 0, 1, 2."""

    def reset(self, seed=None):
        self.seed, self.t = seed, 0
        return np.array([float(seed)]), {}

    def step(self, action):
        self.t += 1
        return np.array([float(self.seed)]), 100.0 * float(action[0]), self.t == self.seed + 1, False, {}

    def close(self):
        pass


def test_statistics_and_normalised_score(monkeypatch):
    monkeypatch.setattr(bail.evaluate, "make_env", lambda env_id: CountingEnv())
    result = evaluate(lambda obs: obs + 1.0, ENV, episodes=3, seed=0)
    assert isinstance(result, EvalResult)
    assert result.returns.tolist() == [100.0, 400.0, 900.0] and result.lengths.tolist() == [1, 2, 3]
    # By hand: mean 1400/3; population variance E[R²] − mean² = 980000/3 − 1960000/9 = 980000/9.
    assert result.mean == pytest.approx(466.6666666666667, rel=1e-12)
    assert result.std == pytest.approx(329.9831645537222, rel=1e-12)  # √980000 / 3 (ddof 0)
    # D4RL's Hopper references (d4rl/infos.py REF_MIN_SCORE / REF_MAX_SCORE): random −20.272305,
    # expert 3234.3. 100·(466.667 + 20.272305)/3254.572305 and 100·329.983/3254.572305:
    assert result.normalized_mean == pytest.approx(14.961688542564632, rel=1e-9)
    assert result.normalized_std == pytest.approx(10.139063865527552, rel=1e-9)


def test_normalised_score_is_0_for_random_and_100_for_expert_hopper():
    assert normalized_score("Hopper-v5", -20.272305) == pytest.approx(0.0, abs=1e-12)
    assert normalized_score("Hopper-v5", 3234.3) == pytest.approx(100.0)
    assert normalized_score("Hopper-v2", 1607.0138475) == pytest.approx(50.0)  # (lo + hi)/2 by hand


def test_seed_controls_episodes():
    a = evaluate(elementwise_policy, ENV, episodes=2, seed=0)
    b = evaluate(elementwise_policy, ENV, episodes=2, seed=0)
    c = evaluate(elementwise_policy, ENV, episodes=2, seed=1)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert a.returns[1] == c.returns[0]  # episode i uses seed + i


def test_env_without_d4rl_reference_has_no_normalised_score():
    result = evaluate(lambda obs: np.zeros((len(obs), 1)), "Pendulum-v1", episodes=2)
    assert result.lengths.tolist() == [200, 200]
    assert result.normalized_mean is None and result.normalized_std is None


def test_rejects_zero_episodes():
    with pytest.raises(ValueError):
        evaluate(elementwise_policy, ENV, episodes=0)
