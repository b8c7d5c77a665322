"""Tests for bail.agents.sac (squashed-Gaussian SAC with automatic temperature) and SAC collection."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_collected_batch_is_well_formed, small_agents

import bail.collect
from bail.agents import SAC, SACConfig, make_agent
from bail.agents.sac import sample_action, update_many
from bail.cli import main
from bail.collect import CollectConfig, collect
from bail.data import load_batch
from bail.nets import load_tensors, mlp

OBS_DIM = 11
LOW, HIGH = np.array([-1.0, -2.0, 0.0], np.float32), np.array([1.0, 0.5, 3.0], np.float32)
SMALL = SACConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=32)
KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


def random_transitions(rng, m):
    obs = rng.normal(size=(m, OBS_DIM)).astype(np.float32)
    act = rng.uniform(LOW, HIGH, size=(m, 3)).astype(np.float32)
    rew = (np.tanh(obs[:, 0]) + act[:, 0]).astype(np.float32)
    return obs, act, rew, rng.normal(size=(m, OBS_DIM)).astype(np.float32), rng.random(m) < 0.1


def small_agent(seed=0, m=200, config=SMALL):
    agent = SAC(OBS_DIM, LOW, HIGH, capacity=400, seed=seed, config=config)
    agent.add_episode(*random_transitions(np.random.default_rng(seed), m))
    return agent


def leaves_differ(a, b):
    return [not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b))]


# --- updates ---------------------------------------------------------------------------------------

def test_updates_change_every_network_and_losses_are_finite():
    agent = small_agent()
    before = jax.tree.map(np.array, agent.state)
    losses = agent.update(30)
    assert set(losses) == {"critic_loss", "actor_loss", "alpha_loss", "alpha"}
    assert all(np.isfinite(v) for v in losses.values())
    for name in ("actor", "critic", "critic_target", "log_alpha"):
        assert all(leaves_differ(getattr(before, name), getattr(agent.state, name))), name
    assert losses["alpha"] == pytest.approx(agent.alpha)


def test_temperature_moves_towards_the_entropy_target():
    # A fresh policy (σ ≈ 1) has entropy far above −|A| = −3: α must fall. A target above the
    # largest entropy possible on these bounds (log of the box volume, log 15 ≈ 2.7) makes α rise.
    low_target, high_target = small_agent(), small_agent(config=SACConfig(
        actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=32, target_entropy=10.0))
    assert low_target.alpha == high_target.alpha == 1.0
    low_target.update(50)
    high_target.update(50)
    assert low_target.alpha < 0.99 and high_target.alpha > 1.01


LOW2, HIGH2 = np.array([-1.0, 0.0], np.float32), np.array([1.0, 2.0], np.float32)
TAU = SACConfig(actor_hidden=(16,), critic_hidden=(16, 16), batch_size=16, tau=0.3)


def two_dim_agent(config):
    agent = SAC(OBS_DIM, LOW2, HIGH2, capacity=100, seed=2, config=config)
    rng = np.random.default_rng(2)
    obs = rng.normal(size=(60, OBS_DIM)).astype(np.float32)
    act = rng.uniform(LOW2, HIGH2, size=(60, 2)).astype(np.float32)
    agent.add_episode(obs, act, act[:, 0] - obs[:, 1], rng.normal(size=(60, OBS_DIM)).astype(np.float32),
                      np.zeros(60, bool))
    return agent


def test_critic_targets_move_by_polyak_tau_at_every_update():
    # Haarnoja et al. 2018b, Algorithm 1: after every gradient step θ̄ ← τθ + (1 − τ)θ̄.
    agent = two_dim_agent(TAU)
    for _ in range(2):
        before = jax.tree.map(np.array, agent.state.critic_target)
        agent.update(1)
        expected = jax.tree.map(lambda old, new: 0.7 * old + 0.3 * np.asarray(new), before, agent.state.critic)
        for got, want in zip(jax.tree.leaves(agent.state.critic_target), jax.tree.leaves(expected)):
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)


def test_default_target_entropy_is_minus_the_action_dimension():
    # Table 1 of Haarnoja et al. 2018b: H̄ = −dim(A), here −2 (two action dimensions, 11-dim states).
    default, explicit = two_dim_agent(TAU), two_dim_agent(replace(TAU, target_entropy=-2.0))
    default.update(3)
    explicit.update(3)
    assert default.alpha != 1.0  # the temperature did move
    assert not any(leaves_differ(default.state, explicit.state))


def test_update_does_not_recompile_for_new_episode_lengths():
    rng = np.random.default_rng(3)
    agent = small_agent(m=5)
    agent.update(5)
    compiled = update_many._cache_size()
    for m in (13, 57, 101):
        agent.add_episode(*random_transitions(rng, m))
        agent.update(m)
    assert update_many._cache_size() == compiled


def test_empty_buffer_and_zero_updates():
    agent = SAC(OBS_DIM, LOW, HIGH, capacity=10, config=SMALL)
    assert all(np.isnan(v) for v in agent.update(0).values())
    with pytest.raises(ValueError, match="empty"):
        agent.update(1)


# --- the squashed Gaussian ---------------------------------------------------------------------------

def test_log_prob_is_the_change_of_variables_density():
    agent = small_agent()
    obs = jnp.asarray(np.random.default_rng(5).normal(size=(64, OBS_DIM)), jnp.float32)
    key = jax.random.PRNGKey(9)
    action, log_prob = sample_action(agent.state.actor, obs, key, jnp.asarray(LOW), jnp.asarray(HIGH), SMALL)
    # Recompute in float64 from the same ε: N(u; mean, σ) / Π half·(1 − tanh²u).
    out = np.asarray(mlp(agent.state.actor, obs))
    mean, log_std = out[:, :3].astype(np.float64), np.clip(out[:, 3:], -20, 2).astype(np.float64)
    eps = np.asarray(jax.random.normal(key, (64, 3)), np.float64)
    u = mean + np.exp(log_std) * eps
    half = (HIGH - LOW).astype(np.float64) / 2
    expected = (np.sum(-0.5 * eps**2 - log_std - 0.5 * np.log(2 * np.pi), axis=1)
                - np.sum(np.log(half * (1 - np.tanh(u) ** 2)), axis=1))
    np.testing.assert_allclose(np.asarray(log_prob), expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(action), (HIGH + LOW) / 2 + half * np.tanh(u), atol=1e-5)


def test_deterministic_policy_is_tanh_of_the_mean_within_bounds():
    agent = small_agent()
    agent.update(20)
    obs = np.random.default_rng(6).normal(size=(50, OBS_DIM)).astype(np.float32) * 3
    got = agent.policy()(obs)
    assert got.shape == (50, 3) and np.all(got >= LOW) and np.all(got <= HIGH)
    # by hand: the actor's outputs are (mean, log σ); the action is centre + half-range · tanh(mean)
    h = obs
    for layer in agent.state.actor[:-1]:
        h = np.maximum(h @ np.asarray(layer["w"]) + np.asarray(layer["b"]), 0)
    mean = (h @ np.asarray(agent.state.actor[-1]["w"]) + np.asarray(agent.state.actor[-1]["b"]))[:, :3]
    np.testing.assert_allclose(got, (HIGH + LOW) / 2 + (HIGH - LOW) / 2 * np.tanh(mean), atol=1e-5)
    np.testing.assert_array_equal(agent.act(obs), got)
    assert agent.policy().layers[-1]["w"].shape == (32, 3)  # the mean columns only


def test_explore_is_reproducible_within_bounds_and_ignores_noise():
    agent = small_agent()
    agent.update(10)
    obs = np.random.default_rng(7).normal(size=OBS_DIM).astype(np.float32)
    a = [agent.explore(obs, np.random.default_rng(11), noise) for noise in (0.1, 0.1, 0.0, 0.5)]
    assert a[0].dtype == np.float32 and a[0].shape == (3,)
    for other in a[1:]:
        np.testing.assert_array_equal(a[0], other)
    assert not np.array_equal(a[0], agent.explore(obs, np.random.default_rng(12), 0.1))
    many = np.array([agent.explore(obs, np.random.default_rng(s), 0.1) for s in range(200)])
    assert np.all(many >= LOW) and np.all(many <= HIGH)
    assert np.all(many.std(axis=0) > 0.05)  # a stochastic policy, not the deterministic action


def test_numpy_explore_samples_the_same_distribution_as_the_jax_actor():
    agent = small_agent()
    agent.update(20)
    obs = np.random.default_rng(8).normal(size=OBS_DIM).astype(np.float32)
    n = 20_000
    numpy_samples = agent.explore(np.tile(obs, (n, 1)), np.random.default_rng(0), 0.0)
    jax_samples, _ = sample_action(agent.state.actor, jnp.tile(jnp.asarray(obs), (n, 1)), jax.random.PRNGKey(0),
                                   jnp.asarray(LOW), jnp.asarray(HIGH), SMALL)
    jax_samples = np.asarray(jax_samples)
    np.testing.assert_allclose(numpy_samples.mean(0), jax_samples.mean(0), atol=0.03)
    np.testing.assert_allclose(numpy_samples.std(0), jax_samples.std(0), atol=0.03)


# --- checkpoints ---------------------------------------------------------------------------------------

def test_state_arrays_round_trip():
    a = small_agent(seed=0)
    a.update(15)
    b = SAC(OBS_DIM, LOW, HIGH, capacity=400, seed=5, config=SMALL)  # another seed: other weights, key
    b.add_episode(*random_transitions(np.random.default_rng(0), 200))
    b.load_state_arrays(a.state_arrays())
    obs = np.random.default_rng(9).normal(size=(4, OBS_DIM)).astype(np.float32)
    np.testing.assert_array_equal(b.act(obs), a.act(obs))
    np.testing.assert_array_equal(b.explore(obs[0], np.random.default_rng(1), 0.0),
                                  a.explore(obs[0], np.random.default_rng(1), 0.0))
    assert b.update(10) == a.update(10)  # optimiser moments, α and PRNG key came along too
    assert not any(leaves_differ(a.state, b.state))
    with pytest.raises(ValueError, match="does not match"):
        SAC(OBS_DIM, LOW, HIGH, capacity=10).load_state_arrays(a.state_arrays())


# --- collection ----------------------------------------------------------------------------------------

TINY = CollectConfig(env_id="Hopper-v5", agent="sac", noise=0.3, steps=600, seed=0, start_steps=300,
                     eval_every=300, eval_episodes=1)


@pytest.fixture(scope="module")
def tiny_batch():
    with small_agents():
        return collect(TINY, progress=False)


def test_collect_sac_batch(tiny_batch):
    b = tiny_batch
    assert_collected_batch_is_well_formed(b, TINY.steps)
    a = b.attrs
    assert (a["agent"], a["start_steps"], a["eval_steps"]) == ("sac", 300, [300, 600])
    assert a["final_policy_mean"] == a["eval_returns"][-1] and a["final_policy_std"] == 0.0
    assert all(np.isfinite(a["eval_returns"]))


def test_collect_resume_gives_identical_sac_batch(tiny_batch, tmp_path, monkeypatch):
    # One checkpoint, at the first episode end after 350 steps (past the random phase); the
    # finished run leaves it behind, and resuming from it must replay the rest exactly.
    ckpt = tmp_path / "sac.ckpt"
    with small_agents():
        full = collect(TINY, progress=False, checkpoint=ckpt, checkpoint_every=350)
    t_saved = int(load_tensors(ckpt)[1]["t"])
    assert TINY.start_steps < t_saved < TINY.steps

    steps = []
    real_make_env = bail.collect.make_env

    def counting_make_env(env_id):
        env = real_make_env(env_id)
        step = env.step
        env.step = lambda a: (steps.append(1), step(a))[1]
        return env

    monkeypatch.setattr(bail.collect, "make_env", counting_make_env)
    with small_agents():
        resumed = collect(TINY, progress=False, checkpoint=ckpt, checkpoint_every=350, resume=True)
    assert len(steps) == TINY.steps - t_saved  # it really continued from the checkpoint
    for key in KEYS:
        assert getattr(resumed, key).tobytes() == getattr(full, key).tobytes() == getattr(tiny_batch, key).tobytes()
    assert resumed.attrs == full.attrs == tiny_batch.attrs


def test_cli_collect_sac_uses_the_agents_start_steps_by_default(tmp_path):
    out = tmp_path / "sac.h5"
    with small_agents():
        assert main(["collect", "--agent", "sac", "--steps", "600", "--seed", "1", "--out", str(out), "--quiet"]) == 0
    batch = load_batch(out)
    assert batch.attrs["start_steps"] == SAC.start_steps == 10_000
    assert np.all(batch.actions >= -1) and np.all(batch.actions <= 1)
    assert main(["collect", "--agent", "sac", "--start-steps", "-1", "--out", str(tmp_path / "x.h5")]) == 2


def test_make_agent_builds_sac_with_the_papers_networks():
    # Haarnoja et al. 2018b, Table 1: two hidden layers of 256 for the actor (mean and log σ per
    # action dimension: 2·3 outputs) and for each critic [s, a] → 256 → 256 → 1; α starts at 1.
    agent = make_agent("sac", OBS_DIM, LOW, HIGH, capacity=10, seed=0, chunk=5)
    assert isinstance(agent, SAC) and agent.replay.chunk == 5 and agent.alpha == 1.0
    shapes = lambda params: [layer["w"].shape for layer in params]
    assert shapes(agent.state.actor) == [(11, 256), (256, 256), (256, 6)]
    for critic in agent.state.critic:
        assert shapes(critic) == [(14, 256), (256, 256), (256, 1)]
