"""The peers' own pieces against hand computations and brute-force references written from
their papers: TD3+BC's λ and actor loss (Fujimoto & Gu 2021, as the authors' TD3_BC.py computes them), %BC's episode cut."""

import json
import math

import jax.numpy as jnp
import numpy as np
from conftest import hopper_like_batch, run_ok

from bail.agents.td3 import init_twin_critic
from bail.algos.pbc import best_episodes
from bail.algos.td3bc import actor_loss, q_weight, td3bc_program
from bail.data import Batch
from bail.nets import init_mlp, mlp


def test_lambda_is_alpha_over_the_mean_absolute_q_by_hand():
    q = jnp.array([2.0, -4.0, 6.0, 0.0])  # mean |Q| = 3
    assert math.isclose(float(q_weight(q, 2.5)), 2.5 / 3, rel_tol=1e-6)


def test_actor_loss_written_out_state_by_state():
    import jax
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    actor = init_mlp(k1, [3, 8, 2])
    critic = init_twin_critic(k2, 3, 2, (8,))
    rng = np.random.default_rng(0)
    obs, imit_obs = rng.normal(size=(5, 3)).astype(np.float32), rng.normal(size=(4, 3)).astype(np.float32)
    imit_act = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
    low, high = -np.ones(2, np.float32), np.ones(2, np.float32)
    loss, (bc, q_mean) = actor_loss(actor, critic, obs, imit_obs, imit_act, low, high, 2.5)

    def pi(s):  # tanh to the bounds [-1, 1], one state at a time
        return np.tanh(np.asarray(mlp(actor, jnp.asarray(s[None])))[0])
    q1 = [float(np.asarray(mlp(critic[0], jnp.asarray(np.r_[s, pi(s)][None])))[0, 0]) for s in obs]
    lam = 2.5 / (sum(abs(q) for q in q1) / len(q1))
    bc_ref = sum(((pi(s) - a) ** 2).sum() for s, a in zip(imit_obs, imit_act)) / (4 * 2)
    assert math.isclose(float(bc), bc_ref, rel_tol=1e-5)
    assert math.isclose(float(loss), -lam * sum(q1) / len(q1) + bc_ref, rel_tol=1e-4)


def test_td3bc_normalises_states_by_the_batch_mean_and_std():
    b = hopper_like_batch(m=600)
    b.observations[:] = b.observations * 3 + 7
    program = td3bc_program(b.observations, b.actions, b.rewards, b.next_observations, b.terminals,
                            -np.ones(3), np.ones(3))
    x = np.asarray(program.data[0])
    np.testing.assert_allclose(x.mean(0), 0, atol=1e-4)
    np.testing.assert_allclose(x.std(0), b.observations.std(0) / (b.observations.std(0) + 1e-3), rtol=1e-4)
    policy = program.export(program.init(__import__("jax").random.PRNGKey(0)))
    np.testing.assert_allclose(policy.obs_mean, b.observations.mean(0), rtol=1e-5)


def episodes_by_hand(rewards, ends, fraction):
    """Split at the ends, score each episode by its summed reward, keep the best ⌈x·E⌉ (earlier first on ties)."""
    episodes, start = [], 0
    for i, end in enumerate(ends):
        if end:
            episodes.append(list(range(start, i + 1)))
            start = i + 1
    if start < len(rewards):
        episodes.append(list(range(start, len(rewards))))
    scored = sorted(enumerate(episodes), key=lambda e: (-sum(rewards[j] for j in e[1]), e[0]))
    keep = math.ceil(fraction * len(episodes))
    return sorted(j for _, e in scored[:keep] for j in e)


def test_pbc_keeps_the_transitions_of_the_best_episodes():
    rng = np.random.default_rng(3)
    m = 40
    obs = rng.normal(size=(m + 1, 2)).astype(np.float32)
    ends = np.zeros(m, bool)
    ends[[4, 9, 12, 20, 27, 33]] = True  # 7 episodes, the last one unflagged
    rewards = rng.normal(size=m).astype(np.float32)
    next_obs = obs[1:].copy()
    b = Batch(obs[:-1], np.zeros((m, 1), np.float32), rewards, next_obs, ends.copy(), np.zeros(m, bool), {})
    for fraction in (0.1, 0.3, 0.5, 1.0):
        assert np.flatnonzero(best_episodes(b, fraction)).tolist() == episodes_by_hand(rewards, ends, fraction)


def test_pbc_trains_on_a_tenth_of_the_episodes(tiny_h5, tmp_path, capsys):
    # 3000 transitions in six 500-step episodes: ⌈0.1 · 6⌉ = 1 episode, 500 pairs
    out = run_ok(["train", "--dataset", str(tiny_h5), "--algo", "pbc", "--out", str(tmp_path / "r"), "--updates",
                  "20", "--eval-every", "20", "--episodes", "1", "--quiet", "--bc.hidden", "32"], capsys)
    assert "selected 500 of the batch's state-action pairs" in out


def test_expectile_loss_weights_the_two_signs_by_tau_by_hand():
    from bail.algos.iql import expectile_loss
    u = jnp.array([2.0, -2.0, 0.5, 0.0])
    # τ = 0.7: 0.7·4, 0.3·4, 0.7·0.25, 0
    np.testing.assert_allclose(np.asarray(expectile_loss(u, 0.7)), [2.8, 1.2, 0.175, 0.0], rtol=1e-6)


def test_advantage_weights_are_exp_beta_a_clipped_at_100_by_hand():
    from bail.algos.iql import advantage_weights
    q, v = jnp.array([1.0, 0.0, 3.0, -1.0]), jnp.array([0.5, 0.0, 1.0, 0.0])
    # β = 3: exp(1.5), exp(0) = 1, exp(6) = 403.4 → 100, exp(−3)
    np.testing.assert_allclose(np.asarray(advantage_weights(q, v, 3.0, 100.0)),
                               [math.exp(1.5), 1.0, 100.0, math.exp(-3.0)], rtol=1e-6)


def test_gaussian_log_prob_by_hand():
    from bail.algos.iql import gaussian_log_prob
    a, mu, log_std = jnp.array([[1.0, 0.0]]), jnp.array([[0.0, 0.0]]), jnp.array([0.0, math.log(2.0)])
    # −½·1 − 0 − ½ log 2π, then −0 − log 2 − ½ log 2π
    expected = -0.5 - math.log(2.0) - math.log(2 * math.pi)
    assert math.isclose(float(gaussian_log_prob(a, mu, log_std)[0]), expected, rel_tol=1e-6)


def test_iql_reward_scale_is_1000_over_the_episode_return_spread():
    from bail.algos.iql import reward_scale
    m = 9
    obs = np.zeros((m + 1, 1), np.float32)
    ends = np.zeros(m, bool)
    ends[[2, 5, 8]] = True  # three 3-step episodes
    rewards = np.array([1, 1, 1, 5, 5, 5, 0, 0, 2], np.float32)  # returns 3, 15, 2
    b = Batch(obs[:-1], np.zeros((m, 1), np.float32), rewards, obs[1:], ends, np.zeros(m, bool), {})
    assert math.isclose(reward_scale(b), 1000 / (15 - 2))


def test_the_averaged_actor_is_evaluated_exported_and_resumed_bit_for_bit(tiny_h5, tmp_path, capsys, monkeypatch):
    import bail.evaluations
    import bail.train
    from bail.cli import main
    from bail.nets import load_tensors

    def args(out, *extra):
        return ["train", "--dataset", str(tiny_h5), "--algo", "bail-td3bc", "--td3bc.hidden", "16", "16",
                "--td3bc.averaged-actor", "--selection.envelope.hidden", "16", "--selection.envelope.max-updates",
                "40", "--updates", "40", "--eval-every", "20", "--episodes", "1", "--quiet", "--out", str(out), *extra]
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    out = run_ok(args(ref), capsys)
    header, *rows = (ref / "metrics.csv").read_text().splitlines()
    # both policies' last, second-half mean (here the one evaluation after update 20) and drop from the best
    cols = [dict(zip(header.split(","), r.split(","))) for r in rows]
    for name, prefix in (("live policy (policy.safetensors)", ""), ("averaged policy (policy_averaged.safetensors)",
                                                                     "averaged_")):
        r1, r2 = (float(c[prefix + "return_mean"]) for c in cols)
        assert (f"{name}: last {r2:.1f}, second-half mean {r2:.1f}, drop from its best evaluation "
                f"{max(r1, r2) - r2:.1f}") in out
    assert header.startswith("update,return_mean,return_std,normalized_mean,normalized_std,averaged_return_mean,"
                             "averaged_return_std,averaged_normalized_mean,averaged_normalized_std,")
    # killed after its first evaluation, resumed: the same bits, the averaged export included
    real, calls = bail.evaluations.evaluate, []

    def evaluate_then_die(*a, **k):
        calls.append(1)
        if len(calls) == 3:  # the second evaluation's live policy
            raise KeyboardInterrupt
        return real(*a, **k)
    monkeypatch.setattr(bail.evaluations, "evaluate", evaluate_then_die)
    assert main(args(killed)) == 130
    monkeypatch.setattr(bail.evaluations, "evaluate", real)
    run_ok(["train", "--resume", "--out", str(killed), "--quiet"], capsys)
    assert (killed / "metrics.csv").read_bytes() == (ref / "metrics.csv").read_bytes()
    for name in ("policy.safetensors", "policy_averaged.safetensors"):
        a, b = load_tensors(ref / name)[0], load_tensors(killed / name)[0]
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    # its export loads in bail evaluate and replays the averaged actor's last evaluation
    last = dict(zip(header.split(","), rows[-1].split(",")))
    out = run_ok(["evaluate", "--policy", str(ref / "policy_averaged.safetensors")], capsys)
    assert f"return {float(last['averaged_return_mean']):.1f} ± {float(last['averaged_return_std']):.1f}" in out


def test_with_tau_one_the_averaged_actor_is_the_live_one(tiny_h5, tmp_path, capsys):
    # θ' ← τ θ + (1 − τ) θ' with τ = 1 copies the actor at every actor step
    from bail.nets import load_tensors

    run = tmp_path / "r"
    run_ok(["train", "--dataset", str(tiny_h5), "--algo", "td3bc", "--td3bc.hidden", "16", "16", "--td3bc.tau", "1",
            "--td3bc.averaged-actor", "--updates", "20", "--eval-every", "20", "--episodes", "1", "--quiet",
            "--out", str(run)], capsys)
    live, averaged = load_tensors(run / "policy.safetensors")[0], load_tensors(run / "policy_averaged.safetensors")[0]
    assert live.keys() == averaged.keys() and all(np.array_equal(live[k], averaged[k]) for k in live)


def test_the_actor_can_have_hidden_layers_of_its_own(tiny_h5, tmp_path, capsys):
    from bail.nets import load_tensors

    run = tmp_path / "r"
    run_ok(["train", "--dataset", str(tiny_h5), "--algo", "bail-td3bc", "--td3bc.hidden", "16", "16",
            "--td3bc.actor-hidden", "8", "4", "--selection.envelope.hidden", "16",
            "--selection.envelope.max-updates", "20", "--updates", "20", "--eval-every", "20", "--episodes", "1",
            "--quiet", "--out", str(run)], capsys)
    policy = load_tensors(run / "policy.safetensors")[0]
    assert [policy[f"policy/{i}/w"].shape for i in range(3)] == [(11, 8), (8, 4), (4, 3)]  # Hopper: 11 → 3
    state = load_tensors(run / "state.safetensors")[0]
    assert any(v.shape == (16, 16) for v in state.values())  # the critics keep hidden's sizes
    assert json.loads((run / "config.json").read_text())["td3bc"]["actor_hidden"] == [8, 4]
    out = run_ok(["evaluate", "--policy", str(run / "policy.safetensors"), "--episodes", "1"], capsys)
    assert "return" in out
