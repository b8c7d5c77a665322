"""Tests for bail.agents.td3 (twin critics, target smoothing, delayed actor) and TD3 collection."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_collected_batch_is_well_formed, small_agents

from bail.agents import TD3, TD3Config, make_agent
from bail.agents.ddpg import actor_apply
from bail.agents.td3 import update_many
from bail.collect import CollectConfig, collect
from bail.nets import load_tensors, soft_update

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


def test_soft_update_on_hand_made_params():
    target = [{"w": jnp.array([[1.0, 2.0]]), "b": jnp.array([0.0])}]
    online = [{"w": jnp.array([[3.0, -2.0]]), "b": jnp.array([10.0])}]
    out = soft_update(target, online, 0.25)  # 0.75·target + 0.25·online, by hand:
    np.testing.assert_allclose(np.asarray(out[0]["w"]), [[1.5, 1.0]])
    np.testing.assert_allclose(np.asarray(out[0]["b"]), [2.5])


DELAYED = TD3Config(actor_hidden=(8,), critic_hidden=(8, 8), batch_size=16, policy_delay=3, tau=0.3)


def test_policy_delay_3_and_polyak_tau_over_seven_updates():
    # TD3 (Fujimoto et al. 2018, Algorithm 1): critics every update; actor and targets every d-th,
    # targets as θ' ← τθ + (1 − τ)θ'. With d = 3, updates 3 and 6 of 1..7 move the actor.
    agent = TD3(OBS_DIM, LOW, HIGH, capacity=400, seed=1, config=DELAYED)
    agent.add_episode(*random_transitions(np.random.default_rng(1), 100), np.zeros(100, bool))
    actor_steps = []
    for t in range(1, 8):
        before = snapshot(agent)
        losses = agent.update(1)
        after = snapshot(agent)
        assert changed(before.critic, after.critic) and int(after.step) == t
        if changed(before.actor, after.actor):
            actor_steps.append(t)
            assert np.isfinite(losses["actor_loss"])
            for target, online in (("actor_target", "actor"), ("critic_target", "critic")):
                expected = jax.tree.map(lambda old, new: 0.7 * old + 0.3 * new,
                                        getattr(before, target), getattr(after, online))
                for got, want in zip(jax.tree.leaves(getattr(after, target)), jax.tree.leaves(expected)):
                    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
        else:
            assert np.isnan(losses["actor_loss"])
            assert not changed(before.actor_target, after.actor_target)
            assert not changed(before.critic_target, after.critic_target)
    assert actor_steps == [3, 6]


def abs_critic(scale=1.0, zero_output=False):
    """A hand-made critic [s, a] → 6 → 6 → 1 with Q(s, a) = scale · Σ_k |a_k − centre_k| / half_k:
    units 2k and 2k+1 are ReLU(±(a_k − centre_k)/half_k), the second layer is the identity."""
    centre, half = (HIGH + LOW) / 2, (HIGH - LOW) / 2
    w1, b1 = np.zeros((OBS_DIM + 3, 6), np.float32), np.zeros(6, np.float32)
    for k in range(3):
        w1[OBS_DIM + k, 2 * k], b1[2 * k] = 1 / half[k], -centre[k] / half[k]
        w1[OBS_DIM + k, 2 * k + 1], b1[2 * k + 1] = -1 / half[k], centre[k] / half[k]
    w3 = np.full((6, 1), 0.0 if zero_output else scale, np.float32)
    return [{"w": jnp.asarray(w1), "b": jnp.asarray(b1)}, {"w": jnp.eye(6), "b": jnp.zeros(6)},
            {"w": jnp.asarray(w3), "b": jnp.zeros(1)}]


# σ so large that every draw of σ·ε is clipped to ±c.
NOISY = TD3Config(actor_hidden=(8,), critic_hidden=(6, 6), batch_size=32, policy_noise=1e6, noise_clip=0.3)


@pytest.mark.parametrize("target_scales", [(1.0, 2.0), (2.0, 1.0), (1.0, 1.0)])
def test_target_smoothing_noise_is_clipped_to_c_times_the_half_range(target_scales):
    # Critic target y = r + γ min_j Q'_j(s', clip(μ'(s') + clip(σε, ±c)·half, low, high)).
    # With μ'(s') = centre (zero output layer) and |σε| > c, a' − centre = ±c·half per dimension,
    # so the hand-made Q' = Σ_k |a'_k − centre_k|/half_k = 3c, and min over (Q, 2Q) is Q.
    # r = 1, no terminals: y = 1 + 0.99 · 0.9 = 1.891; the online critic outputs 0, so the
    # reported critic loss (two critics, before the step) is 2 · 1.891² = 7.151762.
    # (Unclipped noise would give Q' = 3 and y = 3.97; max instead of min y = 2.782.)
    agent = TD3(OBS_DIM, LOW, HIGH, capacity=64, seed=0, config=NOISY)
    rng = np.random.default_rng(0)
    obs, act, _, next_obs = random_transitions(rng, 50)
    agent.add_episode(obs, act, np.ones(50, np.float32), next_obs, np.zeros(50, bool))
    actor_target = [dict(layer) for layer in agent.state.actor_target]
    actor_target[-1] = {"w": jnp.zeros_like(actor_target[-1]["w"]), "b": jnp.zeros_like(actor_target[-1]["b"])}
    agent.state = agent.state._replace(
        critic=(abs_critic(zero_output=True), abs_critic(zero_output=True)),
        critic_target=tuple(abs_critic(scale) for scale in target_scales), actor_target=actor_target)
    assert agent.update(1)["critic_loss"] == pytest.approx(7.151762, rel=1e-5)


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


def test_make_agent_builds_td3_with_the_reference_networks():
    # Fujimoto's TD3.py: actor s → 256 → 256 → |A|, each critic [s, a] → 256 → 256 → 1;
    # main.py: start_timesteps = 25e3.
    agent = make_agent("td3", OBS_DIM, LOW, HIGH, capacity=10, seed=0, chunk=5)
    assert isinstance(agent, TD3) and agent.start_steps == 25_000 and agent.replay.chunk == 5
    shapes = lambda params: [layer["w"].shape for layer in params]
    assert shapes(agent.state.actor) == [(11, 256), (256, 256), (256, 3)]
    for critic in agent.state.critic:
        assert shapes(critic) == [(14, 256), (256, 256), (256, 1)]
    assert agent.replay.data.obs.shape == (15, 11)  # capacity + one chunk of padding


# --- collection ----------------------------------------------------------------------------------------

TINY = CollectConfig(env_id="Hopper-v5", agent="td3", noise=0.3, steps=600, seed=0, start_steps=300,
                     eval_every=300, eval_episodes=1)


@pytest.fixture(scope="module")
def tiny_batch():
    with small_agents():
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
    with small_agents():
        collect(TINY, progress=False, checkpoint=ckpt, checkpoint_every=350)
        assert TINY.start_steps < int(load_tensors(ckpt)[1]["t"]) < TINY.steps
        resumed = collect(TINY, progress=False, checkpoint=ckpt, checkpoint_every=350, resume=True)
    for key in KEYS:
        assert getattr(resumed, key).tobytes() == getattr(tiny_batch, key).tobytes()
    assert resumed.attrs == tiny_batch.attrs
