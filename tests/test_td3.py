"""Tests for bail.agents.td3 (twin critics, target smoothing, delayed actor) and TD3 collection."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_collected_batch_is_well_formed

from bail.agents import TD3, TD3Config, make_agent
from bail.agents.ddpg import actor_apply
from bail.agents.td3 import update_many
from bail.collect import CollectConfig, collect
from bail.nets import load_tensors

OBS_DIM = 11
LOW, HIGH = np.array([-1.0, -2.0, 0.0], np.float32), np.array([1.0, 0.5, 3.0], np.float32)
SMALL = TD3Config(actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=32)
KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


def random_transitions(rng, m):
    obs = rng.normal(size=(m, OBS_DIM)).astype(np.float32)
    act = rng.uniform(LOW, HIGH, size=(m, 3)).astype(np.float32)
    rew = (np.tanh(obs[:, 0]) + act[:, 0]).astype(np.float32)
    return obs, act, rew, rng.normal(size=(m, OBS_DIM)).astype(np.float32)


def small_agent(seed=0, m=200, terminal=False):
    agent = TD3(OBS_DIM, LOW, HIGH, capacity=400, seed=seed, config=SMALL)
    agent.add_episode(*random_transitions(np.random.default_rng(seed), m), np.full(m, terminal))
    return agent


def changed(a, b):
    return any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def snapshot(agent):
    return jax.tree.map(np.array, agent.state)


# --- updates ---------------------------------------------------------------------------------------

def test_actor_and_targets_move_only_every_second_update_across_calls():
    agent = small_agent()
    s0 = snapshot(agent)
    first = agent.update(1)  # update 1 of TD3.py's counter: critics only
    s1 = snapshot(agent)
    assert changed(s0.critic, s1.critic) and int(s1.step) == 1
    assert not changed(s0.actor, s1.actor) and not changed(s0.actor_target, s1.actor_target)
    assert not changed(s0.critic_target, s1.critic_target)
    assert np.isfinite(first["critic_loss"]) and np.isnan(first["actor_loss"])  # no actor update yet
    second = agent.update(1)  # update 2, in a new call: actor and both targets too
    s2 = snapshot(agent)
    for name in ("actor", "critic", "actor_target", "critic_target"):
        assert changed(getattr(s1, name), getattr(s2, name)), name
    assert np.isfinite(second["actor_loss"]) and int(s2.step) == 2


def test_update_reduces_critic_loss_on_a_fixed_buffer():
    agent = small_agent(terminal=True)  # all terminal: the target is the reward, a plain regression
    first = agent.update(20)["critic_loss"]
    agent.update(400)
    losses = agent.update(20)
    assert all(np.isfinite(v) for v in losses.values()) and losses["critic_loss"] < 0.5 * first


def test_update_does_not_recompile_for_new_episode_lengths():
    rng = np.random.default_rng(3)
    agent = small_agent(m=5)
    agent.update(5)
    compiled = update_many._cache_size()
    for m in (13, 57, 101):
        agent.add_episode(*random_transitions(rng, m), np.zeros(m, bool))
        agent.update(m)
    assert update_many._cache_size() == compiled


# --- acting ----------------------------------------------------------------------------------------

def test_deterministic_policy_matches_the_jax_actor_within_bounds():
    agent = small_agent()
    agent.update(30)
    obs = np.random.default_rng(6).normal(size=(50, OBS_DIM)).astype(np.float32) * 3
    got = agent.policy()(obs)
    assert got.shape == (50, 3) and np.all(got >= LOW) and np.all(got <= HIGH)
    expected = actor_apply(agent.state.actor, jnp.asarray(obs), jnp.asarray(LOW), jnp.asarray(HIGH))
    np.testing.assert_allclose(got, np.asarray(expected), atol=1e-5)
    np.testing.assert_array_equal(agent.act(obs), got)


def test_explore_adds_clipped_gaussian_noise_from_the_generator():
    agent = small_agent()
    obs = np.random.default_rng(7).normal(size=OBS_DIM).astype(np.float32)
    a, b = (agent.explore(obs, np.random.default_rng(11), 0.5) for _ in range(2))
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.float32 and np.all(a >= LOW) and np.all(a <= HIGH)
    expected = np.clip(agent.act(obs) + np.random.default_rng(11).normal(0.0, 0.5, size=3), LOW, HIGH)
    np.testing.assert_array_equal(a, expected.astype(np.float32))
    rng = np.random.default_rng(1)
    np.testing.assert_array_equal(agent.explore(obs, rng, 0.0), agent.act(obs))  # σ = 0: no draw
    assert rng.random() == np.random.default_rng(1).random()
    many = np.array([agent.explore(obs, np.random.default_rng(s), 2.0) for s in range(100)])
    assert np.all(many >= LOW) and np.all(many <= HIGH) and np.any(many == LOW) and np.any(many == HIGH)


# --- checkpoints ---------------------------------------------------------------------------------------

def test_state_arrays_round_trip_keeps_the_delay_phase():
    a = small_agent(seed=0)
    a.update(3)  # odd: the next update is an actor update
    b = TD3(OBS_DIM, LOW, HIGH, capacity=400, seed=5, config=SMALL)
    b.add_episode(*random_transitions(np.random.default_rng(0), 200), np.zeros(200, bool))
    b.load_state_arrays(a.state_arrays())
    obs = np.random.default_rng(9).normal(size=(4, OBS_DIM)).astype(np.float32)
    np.testing.assert_array_equal(b.act(obs), a.act(obs))
    losses = b.update(1)
    assert losses == a.update(1) and np.isfinite(losses["actor_loss"])  # update 4 moves the actor
    assert not changed(a.state, b.state)
    with pytest.raises(ValueError, match="does not match"):
        TD3(OBS_DIM, LOW, HIGH, capacity=10).load_state_arrays(a.state_arrays())


def test_make_agent_builds_td3_with_defaults():
    agent = make_agent("td3", OBS_DIM, LOW, HIGH, capacity=10, seed=0, chunk=5)
    assert isinstance(agent, TD3) and agent.config == TD3Config() and agent.start_steps == 25_000


# --- collection ----------------------------------------------------------------------------------------

TINY = CollectConfig(env_id="Hopper-v5", agent="td3", noise=0.3, steps=600, seed=0, start_steps=300,
                     eval_every=300, eval_episodes=1)


@pytest.fixture(scope="module")
def tiny_batch():
    return collect(TINY, progress=False)


def test_collect_td3_batch(tiny_batch):
    b = tiny_batch
    assert_collected_batch_is_well_formed(b, TINY.steps)
    assert np.mean(np.abs(b.actions[TINY.start_steps:]) == 1) > 0.0  # actor + N(0, 0.3²), clipped
    a = b.attrs
    assert (a["agent"], a["noise"], a["start_steps"], a["eval_steps"]) == ("td3", 0.3, 300, [300, 600])
    assert a["final_policy_mean"] == a["eval_returns"][-1] and a["final_policy_std"] == 0.0


def test_collect_resume_gives_identical_td3_batch(tiny_batch, tmp_path):
    ckpt = tmp_path / "td3.ckpt"
    collect(TINY, progress=False, checkpoint=ckpt, checkpoint_every=350)
    assert TINY.start_steps < int(load_tensors(ckpt)[1]["t"]) < TINY.steps
    resumed = collect(TINY, progress=False, checkpoint=ckpt, checkpoint_every=350, resume=True)
    for key in KEYS:
        assert getattr(resumed, key).tobytes() == getattr(tiny_batch, key).tobytes()
    assert resumed.attrs == tiny_batch.attrs
