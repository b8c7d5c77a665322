"""BAIL with a critic (paper §6, second avenue; bail.algos.critic): its losses against a NumPy
reference written from TD3 and TD3+BC, and a toy batch whose recorded best actions are off the
optimum, where the critic must move the policy past what BAIL imitates."""

import jax
import numpy as np
import pytest
from conftest import run_ok, run_user_error
from test_cli import FAST

from bail.agents.td3 import init_twin_critic, smoothed_target
from bail.algos.bail import SelectionConfig, select_pairs
from bail.algos.critic import CriticConfig, actor_loss, critic_program
from bail.data import Batch
from bail.envelope import EnvelopeConfig
from bail.imitation import BCConfig, train_bc
from bail.loop import run_program
from bail.nets import init_mlp, mlp_numpy, to_numpy


def np_policy(actor, s, low, high):
    return (high + low) / 2 + (high - low) / 2 * np.tanh(mlp_numpy(actor, s))


def np_q(critic, s, a):
    return mlp_numpy(critic, np.concatenate([s, a], axis=1))[:, 0]


def test_losses_match_the_formulas_of_td3_and_td3_bc():
    rng = np.random.default_rng(0)
    s, a, s2 = rng.normal(size=(7, 3)), rng.uniform(-2, 2, (7, 2)), rng.normal(size=(7, 3))
    r, done = rng.normal(size=7), (rng.random(7) < 0.3).astype(float)
    low, high = np.array([-2.0, -1.0]), np.array([2.0, 3.0])
    actor = init_mlp(jax.random.PRNGKey(1), [3, 8, 2])
    critics = init_twin_critic(jax.random.PRNGKey(2), 3, 2, (8, 8))
    na, (nq1, nq2) = to_numpy(actor), (to_numpy(c) for c in critics)
    # TD3+BC: λ = α / mean|Q1(s, π(s))|, L = −λ mean Q1(s, π(s)) + mean (π(s) − a)²
    pi = np_policy(na, s, low, high)
    q = np_q(nq1, s, pi)
    expected = -2.5 / np.mean(np.abs(q)) * q.mean() + np.mean((pi - a) ** 2)
    f32 = lambda x: np.asarray(x, np.float32)
    loss, (bc, mean_q) = actor_loss(actor, critics, f32(s), f32(a), f32(low), f32(high), 2.5)
    assert float(loss) == pytest.approx(expected, rel=1e-4)
    assert float(bc) == pytest.approx(np.mean((pi - a) ** 2), rel=1e-5) and float(mean_q) == pytest.approx(q.mean(), rel=1e-5)
    assert float(actor_loss(actor, critics, f32(s), f32(a), f32(low), f32(high), 0.0)[0]) == pytest.approx(
        np.mean((pi - a) ** 2), rel=1e-5)
    # TD3: y = r + γ (1 − d) min_j Q'_j(s', clip(π'(s') + ε, low, high))
    eps = rng.uniform(-1, 1, (7, 2))
    a2 = np.clip(np_policy(na, s2, low, high) + eps, low, high)
    y = r + 0.99 * (1 - done) * np.minimum(np_q(nq1, s2, a2), np_q(nq2, s2, a2))
    got = smoothed_target(critics, actor, f32(r), f32(s2), f32(done), f32(eps), f32(low), f32(high), 0.99)
    np.testing.assert_allclose(np.asarray(got), y, rtol=1e-4, atol=1e-5)


def test_the_critic_moves_the_policy_past_biased_best_actions():
    """One-step episodes, reward 8 + s₀ − ‖a − 0.8 s‖²: the behaviour's "good" actions are 0.8 s + 0.3
    (biased), the rest uniform. BAIL imitates what it selects; the critic sees the reward's shape."""
    m, rng = 4000, np.random.default_rng(0)
    s = rng.uniform(-1, 1, (m, 2))
    good = rng.random(m) < 0.3
    a = np.where(good[:, None], np.clip(0.8 * s + 0.3, -1, 1), rng.uniform(-1, 1, (m, 2)))
    r = 8.0 + s[:, 0] - np.sum((a - 0.8 * s) ** 2, axis=1)
    f32 = lambda x: x.astype(np.float32)
    batch = Batch(f32(s), f32(a), f32(r), f32(rng.uniform(-1, 1, (m, 2))), np.ones(m, bool), np.zeros(m, bool))
    low, high = -np.ones(2, np.float32), np.ones(2, np.float32)
    bc = BCConfig(hidden=(64, 64), batch_size=100)
    selection = SelectionConfig(envelope=EnvelopeConfig(hidden=(64, 64), batch_size=200, max_epochs=60, patience=10))
    mask = select_pairs(batch, "bail", selection, seed=0).mask
    held_out = np.random.default_rng(1).uniform(-1, 1, (2000, 2)).astype(np.float32)

    def error(policy):  # mean squared distance to the optimum a*(s) = 0.8 s
        return float(np.mean(np.sum((policy(held_out) - 0.8 * held_out) ** 2, axis=1)))

    bail = error(train_bc(batch.observations[mask], batch.actions[mask], low, high, 3000, 3000, 0, bc))
    program = critic_program(batch.observations, batch.actions, batch.rewards, batch.next_observations,
                             batch.terminals, mask, low, high, CriticConfig(alpha=10.0, hidden=(64, 64)), bc)
    critic = error(run_program(program, 2000, 2000, 0))
    assert critic < 0.75 * bail


def test_bail_critic_on_the_command_line(tiny_h5, tmp_path, capsys):
    out = run_ok(["train", "--dataset", str(tiny_h5), "--algo", "bail-critic", "--critic.hidden", "32", "32",
                  "--selection.envelope.max-epochs", "2", "--out", str(tmp_path / "r"), *FAST], capsys)
    assert "selected 750 of the batch's state-action pairs for imitation; the critic learned from all" in out
    header = (tmp_path / "r" / "metrics.csv").read_text().splitlines()[0]
    assert header.endswith("critic_loss,bc_loss,actor_q,selected")
    for bad in (["--critic.alpha", "-1"], ["--critic.policy-delay", "0"], ["--critic.tau", "2"]):
        run_user_error(["train", "--dataset", str(tiny_h5), "--algo", "bail-critic", "--out", str(tmp_path / "x"),
                        *bad, *FAST], capsys)
