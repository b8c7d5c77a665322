import numpy as np

from bail.imitation import BCConfig, bc_program
from bail.loop import run_program

SMALL = BCConfig(hidden=(64, 64))  # these tests are about the loop and the loss, not the width


def train_bc(obs, act, low, high, updates, eval_every, seed, on_eval=None, resume=None):
    return run_program(bc_program(obs, act, low, high, SMALL), updates, eval_every, seed, on_eval, resume)


def linear_task(seed=0, m=2000):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(m, 4)).astype(np.float32)
    W = rng.normal(size=(4, 2)) / 4
    return obs, (2.0 * np.tanh(obs @ W) + 1.0).astype(np.float32)  # bounds [-1, 3]


def test_bc_fits_and_reports_every_n_updates():
    obs, act = linear_task()
    calls = []
    policy = train_bc(obs, act, np.full(2, -1.0), np.full(2, 3.0), updates=2500, eval_every=1000,
                      seed=0, on_eval=lambda u, p, loss, state: calls.append((u, loss["bc_loss"])))
    assert [u for u, _ in calls] == [1000, 2000, 2500]
    assert calls[-1][1] < calls[0][1]
    pred = policy(obs)
    assert np.all(pred >= -1.0) and np.all(pred <= 3.0)
    assert np.mean((pred - act) ** 2) < 0.02 * np.var(act)


def test_bc_is_deterministic_per_seed():
    obs, act = linear_task(1, m=300)
    a = train_bc(obs, act, -np.ones(2), 3 * np.ones(2), updates=50, eval_every=50, seed=4)
    b = train_bc(obs, act, -np.ones(2), 3 * np.ones(2), updates=50, eval_every=50, seed=4)
    c = train_bc(obs, act, -np.ones(2), 3 * np.ones(2), updates=50, eval_every=50, seed=5)
    np.testing.assert_array_equal(a(obs), b(obs))
    assert not np.array_equal(a(obs), c(obs))


def test_resume_from_saved_state_is_bitwise_identical():
    from bail.loop import TrainState
    obs, act = linear_task(3, m=300)
    lo, hi = -np.ones(2), 3 * np.ones(2)
    states = {}
    full = train_bc(obs, act, lo, hi, updates=90, eval_every=30, seed=1,
                    on_eval=lambda u, p, loss, s: states.__setitem__(u, TrainState.from_tensors(s.tensors())))
    resumed = train_bc(obs, act, lo, hi, updates=90, eval_every=30, seed=1, resume=states[30])
    for a, b in zip(full.layers, resumed.layers):
        np.testing.assert_array_equal(a["w"], b["w"])
