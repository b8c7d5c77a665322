"""Tests for bail.algos.bcq: BCQ's losses, target, exported NumPy policy and training program."""

from dataclasses import replace
from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bail.algos.bcq import (
    BCQConfig,
    BCQPolicy,
    bcq_program,
    critic_target,
    decode,
    perturb,
)
from bail.errors import CheckpointError
from bail.loop import TrainState, run_program
from bail.nets import Policy, init_mlp, load_tensors, save_tensors

TINY = BCQConfig(vae_hidden=(32, 32), actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=32)
LOW, HIGH = np.array([-1.0, 0.0], np.float32), np.array([3.0, 1.0], np.float32)  # asymmetric bounds


def toy_batch(seed=0, m=400, obs_dim=3):
    """Transitions whose actions are a smooth function of the state, inside [LOW, HIGH]."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(m, obs_dim)).astype(np.float32)
    act = ((HIGH + LOW) / 2 + (HIGH - LOW) / 2 * 0.8 * np.tanh(obs[:, :2])).astype(np.float32)
    rew = rng.normal(size=m).astype(np.float32)
    next_obs = rng.normal(size=(m, obs_dim)).astype(np.float32)
    return obs, act, rew, next_obs, rng.random(m) < 0.1


@cache
def tiny_program():
    """One shared program, so that its ``run`` compiles once for every test that trains it."""
    return bcq_program(*toy_batch(), LOW, HIGH, TINY)


def tiny_policy(seed=0, n_candidates=10):
    """An exported policy on freshly initialised weights (nothing to compile)."""
    program = tiny_program()
    policy = program.export(program.init(jax.random.PRNGKey(0)))
    return replace(policy, seed=seed, n_candidates=n_candidates)


# --- plain reference implementations ---------------------------------------------------------------

def forward(layers, x):
    """One input vector through a ReLU MLP (linear last layer), one layer at a time."""
    for i, layer in enumerate(layers):
        x = np.asarray(layer["w"], np.float64).T @ x + np.asarray(layer["b"], np.float64)
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return x


def candidate(decoder, actor, s, z, low, high, phi):
    """ξ(s, G(s, z)) for one state and one latent, with the bounds' centre and half-range."""
    centre, half = (high + low) / 2, (high - low) / 2
    a = centre + half * np.tanh(forward(decoder, np.concatenate([s, z])))
    a = a + phi * half * np.tanh(forward(actor, np.concatenate([s, a])))
    return np.minimum(np.maximum(a, low), high)


# --- networks and losses -----------------------------------------------------------------------------

def test_vae_loss_drops_on_a_toy_batch():
    losses = []
    run_program(tiny_program(), updates=600, eval_every=100, seed=0,
                on_eval=lambda u, p, loss, s: losses.append(loss["vae_loss"]))
    assert len(losses) == 6 and all(np.isfinite(losses))
    assert losses[-1] < 0.5 * losses[0]


def test_perturbation_stays_within_phi_half_range_and_the_bounds():
    rng = np.random.default_rng(1)
    obs = jnp.asarray(rng.normal(size=(500, 3)), jnp.float32)
    act = rng.uniform(LOW, HIGH, (500, 2)).astype(np.float32)
    act[:50] = LOW  # the edges, where the clip matters
    act[50:100] = HIGH
    # Large weights saturate tanh, so the perturbation reaches its full ±Φ·half-range.
    actor = jax.tree.map(lambda p: 30 * p, init_mlp(jax.random.PRNGKey(2), [5, 16, 16, 2]))
    out = np.asarray(perturb(actor, obs, jnp.asarray(act), jnp.asarray(LOW), jnp.asarray(HIGH), 0.05))
    limit = 0.05 * (HIGH - LOW) / 2
    assert np.all(np.abs(out - act) <= limit + 1e-6)
    assert np.all(out >= LOW) and np.all(out <= HIGH)
    assert np.all(np.abs(out - act)[100:].max(0) > 0.9 * limit)  # not trivially small

    decoder = jax.tree.map(lambda p: 30 * p, init_mlp(jax.random.PRNGKey(3), [7, 16, 2]))
    decoded = np.asarray(decode(decoder, obs, jnp.ones((500, 4)), jnp.asarray(LOW), jnp.asarray(HIGH)))
    assert np.all(decoded >= LOW) and np.all(decoded <= HIGH)

    policy = tiny_policy()
    policy.actor = [{k: 30 * v for k, v in layer.items()} for layer in policy.actor]
    acts = policy(rng.normal(size=(200, 3)).astype(np.float32))
    assert acts.shape == (200, 2) and np.all(acts >= LOW) and np.all(acts <= HIGH)


def test_critic_target_matches_a_brute_force_loop():
    config = BCQConfig(lmbda=0.75, gamma=0.9, phi=0.2)
    obs_dim, act_dim, latent, batch, n = 2, 2, 3, 4, 5
    keys = jax.random.split(jax.random.PRNGKey(4), 4)
    decoder = init_mlp(keys[0], [obs_dim + latent, 8, 8, act_dim])
    actor = init_mlp(keys[1], [obs_dim + act_dim, 8, 6, act_dim])
    q1, q2 = (init_mlp(k, [obs_dim + act_dim, 8, 6, 1]) for k in keys[2:])
    critic = jax.tree.map(lambda a, b: jnp.stack([a, b]), q1, q2)
    rng = np.random.default_rng(5)
    next_obs = rng.normal(size=(batch, obs_dim)).astype(np.float32)
    rewards = rng.normal(size=batch).astype(np.float32)
    terminals = np.array([0, 1, 0, 0], np.float32)
    z = np.clip(rng.normal(size=(batch, n, latent)), -0.5, 0.5).astype(np.float32)

    y = critic_target(decoder, actor, critic, jnp.asarray(next_obs), jnp.asarray(rewards),
                      jnp.asarray(terminals), jnp.asarray(z), jnp.asarray(LOW), jnp.asarray(HIGH), config)

    expected = []
    for i in range(batch):
        best = -np.inf
        for j in range(n):
            a = candidate(decoder, actor, next_obs[i], z[i, j], LOW, HIGH, config.phi)
            v1 = forward(q1, np.concatenate([next_obs[i], a]))[0]
            v2 = forward(q2, np.concatenate([next_obs[i], a]))[0]
            best = max(best, 0.75 * min(v1, v2) + 0.25 * max(v1, v2))
        expected.append(rewards[i] + 0.9 * (1 - terminals[i]) * best)
    np.testing.assert_allclose(np.asarray(y), expected, rtol=1e-5, atol=1e-5)


# --- exported policy ---------------------------------------------------------------------------------

def test_policy_picks_the_argmax_q1_candidate():
    policy = tiny_policy(seed=11, n_candidates=7)
    obs = np.random.default_rng(6).normal(size=(9, 3)).astype(np.float32)
    actions = policy(obs)

    rng = np.random.default_rng(11)
    z = np.clip(rng.standard_normal((9 * 7, policy.latent_dim), dtype=np.float32), -0.5, 0.5)
    expected, chosen = [], []
    for i in range(9):
        cands = [candidate(policy.decoder, policy.actor, obs[i], z[i * 7 + j], LOW, HIGH, policy.phi)
                 for j in range(7)]
        qs = [forward(policy.critic, np.concatenate([obs[i], a]))[0] for a in cands]
        chosen.append(int(np.argmax(qs)))
        expected.append(cands[chosen[-1]])
    np.testing.assert_allclose(actions, expected, atol=1e-5)
    assert len(set(chosen)) > 1  # the choice depends on Q1, not on a fixed position
    assert policy(obs[0]).shape == (2,)


def test_save_load_round_trip_gives_identical_actions(tmp_path):
    obs = np.random.default_rng(7).normal(size=(12, 3)).astype(np.float32)
    policy = tiny_policy(seed=3)
    first, second = policy(obs), policy(obs)
    policy.save(tmp_path / "p.safetensors", {"env_id": "Toy-v0"})
    loaded = BCQPolicy.load(tmp_path / "p.safetensors")
    np.testing.assert_array_equal(loaded(obs), first)
    np.testing.assert_array_equal(loaded(obs), second)
    np.testing.assert_array_equal(tiny_policy(seed=3)(obs), first)  # each export restarts the stream
    assert (loaded.phi, loaded.latent_clip, loaded.n_candidates, loaded.seed) == (0.05, 0.5, 10, 3)
    _, metadata = load_tensors(tmp_path / "p.safetensors")
    assert metadata == {"env_id": "Toy-v0", "policy": "bcq"}


def damage_drop_tensor(t):
    del t["act_high"]


def damage_drop_layer_weight(t):
    del t["decoder/1/w"]


def damage_reshape_critic(t):
    t["critic/0/w"] = np.zeros((3, 32), np.float32)


def damage_actor_output(t):
    t["actor/2/w"], t["actor/2/b"] = np.zeros((32, 5), np.float32), np.zeros(5, np.float32)


def damage_setting(t):
    t["n_candidates"] = np.array([1, 2], np.int64)


@pytest.mark.parametrize("damage, message", [
    (damage_drop_tensor, "missing tensor"), (damage_drop_layer_weight, "missing layers"),
    (damage_reshape_critic, "inconsistent shapes"), (damage_actor_output, "inconsistent shapes"),
    (damage_setting, "one value")])
def test_damaged_checkpoint_raises_checkpoint_error(tmp_path, damage, message):
    path = tmp_path / "p.safetensors"
    tiny_policy().save(path)
    tensors, metadata = load_tensors(path)
    damage(tensors)
    save_tensors(path, tensors, metadata)
    with pytest.raises(CheckpointError, match=message):
        BCQPolicy.load(path)


def test_truncated_or_foreign_checkpoint_raises_checkpoint_error(tmp_path):
    path = tmp_path / "p.safetensors"
    tiny_policy().save(path)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="not a valid safetensors"):
        BCQPolicy.load(path)
    bc = tmp_path / "bc.safetensors"
    Policy(init_mlp(jax.random.PRNGKey(0), [3, 4, 2]), np.zeros(3), np.ones(3), LOW, HIGH).save(bc)
    with pytest.raises(CheckpointError, match="not a BCQ policy"):
        BCQPolicy.load(bc)
    with pytest.raises(CheckpointError, match="does not exist"):
        BCQPolicy.load(tmp_path / "missing.safetensors")


# --- training program ---------------------------------------------------------------------------------

def test_resume_from_saved_state_is_bitwise_identical():
    states = {}
    full = run_program(tiny_program(), updates=300, eval_every=100, seed=1,
                       on_eval=lambda u, p, loss, s: states.__setitem__(u, TrainState.from_tensors(s.tensors())))
    resumed = run_program(tiny_program(), updates=300, eval_every=100, seed=1, resume=states[100])
    for net in ("decoder", "actor", "critic"):
        for a, b in zip(getattr(full, net), getattr(resumed, net)):
            np.testing.assert_array_equal(a["w"], b["w"])
            np.testing.assert_array_equal(a["b"], b["b"])


def test_bcq_prefers_the_better_in_data_action_on_a_bandit():
    # One-step episodes: the behaviour plays ±0.5 at random; reward 1 when the sign matches s[0].
    rng = np.random.default_rng(8)
    m = 2000
    obs = rng.normal(size=(m, 2)).astype(np.float32)
    act = rng.choice([-0.5, 0.5], size=(m, 1)).astype(np.float32)
    rew = (np.sign(act[:, 0]) == np.sign(obs[:, 0])).astype(np.float32)
    config = BCQConfig(vae_hidden=(64, 64), actor_hidden=(64, 64), critic_hidden=(64, 64))
    program = bcq_program(obs, act, rew, obs, np.ones(m, bool), -np.ones(1), np.ones(1), config)
    policy = run_program(program, updates=1000, eval_every=1000, seed=0)

    test = rng.normal(size=(400, 2)).astype(np.float32)
    test = test[np.abs(test[:, 0]) > 0.25]
    chosen = policy(test)[:, 0]
    assert np.mean(np.sign(chosen) == np.sign(test[:, 0])) > 0.95  # the behaviour gets 0.5
    assert np.median(np.abs(chosen)) > 0.35  # near the in-data ±0.5, not their average 0
