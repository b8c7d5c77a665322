"""Tests for bail.agents.ddpg (device replay, jitted updates) and bail.collect (batch recording)."""

import json
import os
import platform
from dataclasses import replace

import numpy as np
import pytest
from conftest import small_agents

from bail.agents import DDPG, DDPGConfig, make_agent
from bail.agents.base import ReplayBuffer, _write_chunk
from bail.agents.ddpg import update_many
from bail.collect import CollectConfig, collect, final_policy_stats
from bail.data.io import load_batch, save_batch
from bail.errors import ConfigError

OBS_DIM, LOW, HIGH = 11, -np.ones(3, np.float32), np.ones(3, np.float32)


def random_transitions(rng, m):
    obs = rng.normal(size=(m, OBS_DIM)).astype(np.float32)
    act = rng.uniform(-1, 1, size=(m, 3)).astype(np.float32)
    rew = (np.tanh(obs[:, 0]) + act[:, 0]).astype(np.float32)
    next_obs = rng.normal(size=(m, OBS_DIM)).astype(np.float32)
    return obs, act, rew, next_obs


# --- replay buffer ------------------------------------------------------------------------------

def test_replay_holds_episodes_in_order_including_ones_longer_than_a_chunk():
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(OBS_DIM, 3, capacity=60, chunk=8)
    episodes = [random_transitions(rng, m) + (rng.random(m) < 0.3,) for m in (5, 20, 8, 1)]
    for ep in episodes:
        buffer.add(*ep)
    assert buffer.size == 34
    for name, column in zip(buffer.data._fields, zip(*episodes)):
        expected = np.concatenate(column).astype(np.float32)
        np.testing.assert_array_equal(np.asarray(getattr(buffer.data, name))[:34], expected)
    with pytest.raises(ValueError, match="full"):
        buffer.add(*random_transitions(rng, 27), np.zeros(27, bool))


def test_replay_insert_compiles_once_for_any_episode_length():
    rng = np.random.default_rng(1)
    buffer = ReplayBuffer(OBS_DIM, 3, capacity=200, chunk=16)
    buffer.add(*random_transitions(rng, 3), np.zeros(3, bool))
    before = _write_chunk._cache_size()
    for m in (7, 16, 1, 12):
        buffer.add(*random_transitions(rng, m), np.zeros(m, bool))
    assert _write_chunk._cache_size() == before


# --- DDPG updates ---------------------------------------------------------------------------------

def test_update_reduces_critic_loss_on_a_fixed_buffer():
    rng = np.random.default_rng(2)
    agent = DDPG(OBS_DIM, LOW, HIGH, capacity=200, seed=0, config=DDPGConfig(actor_hidden=(64, 64),
                                                                             critic_hidden=(64, 64)))
    # All terminal: the critic target is the reward itself, a plain regression problem.
    agent.add_episode(*random_transitions(rng, 200), np.ones(200, bool))
    first = agent.update(20)["critic_loss"]
    for _ in range(2):
        agent.update(200)
    last = agent.update(20)["critic_loss"]
    assert np.isfinite(first) and last < 0.5 * first


def test_update_does_not_recompile_for_new_episode_lengths_and_refreshes_policy():
    rng = np.random.default_rng(3)
    agent = make_agent("ddpg", OBS_DIM, LOW, HIGH, capacity=310, seed=0)
    obs = rng.normal(size=(4, OBS_DIM)).astype(np.float32)
    before = agent.act(obs)
    agent.add_episode(*random_transitions(rng, 5), np.zeros(5, bool))
    agent.update(5)
    compiled = update_many._cache_size()
    for m in (13, 57, 101):  # new episode lengths and buffer sizes
        agent.add_episode(*random_transitions(rng, m), np.zeros(m, bool))
        losses = agent.update(m)
        assert set(losses) == {"critic_loss", "actor_loss"}
    assert update_many._cache_size() == compiled
    after = agent.act(obs)
    assert after.shape == (4, 3) and np.all(np.abs(after) <= 1)
    assert not np.array_equal(before, after)  # acting uses the freshly exported actor
    np.testing.assert_array_equal(agent.policy()(obs), after)


def test_same_seed_same_updates():
    rng = np.random.default_rng(4)
    data = random_transitions(rng, 50) + (np.zeros(50, bool),)
    obs = rng.normal(size=(3, OBS_DIM))
    actions = []
    for _ in range(2):
        agent = DDPG(OBS_DIM, LOW, HIGH, capacity=50, seed=7)
        agent.add_episode(*data)
        agent.update(30)
        actions.append(agent.act(obs))
    np.testing.assert_array_equal(*actions)


def test_unknown_agent_is_a_config_error():
    with pytest.raises(ConfigError):
        make_agent("ppo", OBS_DIM, LOW, HIGH, capacity=10)


# --- collection -----------------------------------------------------------------------------------

TINY = CollectConfig(env_id="Hopper-v5", agent="ddpg", noise=0.5, steps=800, seed=0,
                     start_steps=300, eval_every=500, eval_episodes=2)


@pytest.fixture(scope="module")
def tiny_batch():
    with small_agents():
        return collect(TINY, progress=False)


def test_collect_buffer_order_and_flags(tiny_batch):
    b = tiny_batch
    assert len(b) == TINY.steps
    assert b.observations.dtype == np.float32 and b.terminals.dtype == bool
    ends = b.terminals | b.timeouts
    assert ends[-1]  # the run stopped mid-episode or at an episode end: flagged either way
    assert not np.any(b.terminals & b.timeouts)
    inside = ~ends[:-1]
    np.testing.assert_array_equal(b.next_observations[:-1][inside], b.observations[1:][inside])
    # Every episode boundary is flagged, and only there does the next state jump.
    assert np.all(np.any(b.next_observations[:-1][ends[:-1]] != b.observations[1:][ends[:-1]], axis=1))
    np.testing.assert_array_equal(b.episode_ends(), ends)
    assert np.all(np.abs(b.actions) <= 1)
    # Random phase: uniform actions; afterwards actor + N(0, 0.5²) clipped, so some sit at ±1.
    assert np.mean(np.abs(b.actions[TINY.start_steps:]) == 1) > 0.05


def test_collect_attrs(tiny_batch, tmp_path):
    a = tiny_batch.attrs
    assert "ddpg_output_init" not in a  # the default is recorded as the collections before it were
    for key, value in dict(env_id="Hopper-v5", agent="ddpg", noise=0.5, seed=0, steps=800,
                           start_steps=300).items():
        assert a[key] == value
    assert a["eval_steps"] == [500, 800]
    assert len(a["eval_returns"]) == 2 and all(isinstance(r, float) for r in a["eval_returns"])
    # The last 10 % of 800 steps holds only the evaluation at 800.
    assert a["final_policy_mean"] == a["eval_returns"][-1] and a["final_policy_std"] == 0.0
    assert isinstance(a["version"], str)
    json.dumps(a)  # the attributes a batch's JSON is written from
    # the machine it ran on, as the process saw it: its architecture and the cores it may use
    assert a["host"]["machine"] == platform.machine() and a["host"]["cores"] == len(os.sched_getaffinity(0))
    for suffix in (".h5", ".npz"):
        save_batch(tiny_batch, tmp_path / f"b{suffix}")
        assert load_batch(tmp_path / f"b{suffix}").attrs["host"] == a["host"]


def test_final_policy_stats_uses_the_last_tenth():
    steps = list(range(5000, 100_001, 5000))
    returns = [float(s) for s in steps]
    mean, std = final_policy_stats(steps, returns, 100_000)
    window = [90_000.0, 95_000.0, 100_000.0]
    assert mean == pytest.approx(np.mean(window)) and std == pytest.approx(np.std(window))


def test_collect_rejects_bad_config():
    with pytest.raises(ConfigError):
        CollectConfig(steps=0)


def test_torch_output_init_draws_the_last_layers_as_pytorch_does():
    # PyTorch's nn.Linear default: weights and biases uniform(±1/√fan_in); fan_in 300 for both last layers
    small, torch_like = (DDPG(OBS_DIM, LOW, HIGH, capacity=10, config=DDPGConfig(out_init=init)) for init in (3e-3, None))
    bound = 1 / np.sqrt(300)
    for params in (torch_like.state.actor[-1], torch_like.state.critic[-1]):
        w = np.abs(np.asarray(params["w"]))
        assert w.max() <= bound and w.max() > 0.9 * bound  # ~300·act_dim draws reach near the bound
    for params in (small.state.actor[-1], small.state.critic[-1]):
        assert np.abs(np.asarray(params["w"])).max() <= 3e-3


def test_collect_records_a_torch_output_init_and_refuses_it_for_other_agents():
    with small_agents():
        batch = collect(replace(TINY, steps=400, ddpg_output_init="torch"), progress=False)
    assert batch.attrs["ddpg_output_init"] == "torch"
    with pytest.raises(ConfigError, match="setting of the ddpg agent"):
        CollectConfig(agent="sac", ddpg_output_init="torch")
    with pytest.raises(ConfigError, match="ddpg_output_init must be one of"):
        CollectConfig(ddpg_output_init="big")
