"""End to end on a toy batch whose best actions are known: static BAIL must imitate them, plain BC
the average behaviour.

One-step episodes (every transition terminal), so G_i = r_i. States s ~ U(−1, 1)², the best
action a*(s) = 0.8·s; 30 % of the batch plays a*(s), the rest uniform random actions, and the
reward 8 + s₀ − ‖a − a*(s)‖² is highest for a*(s) (with a state-dependent offset, so that the
envelope, not a single return threshold, must tell good actions from lucky states). BC's
regression target is E[a | s] = 0.3·a*(s), off by 0.7·a*(s): a mean squared error of
0.49 · E‖0.8 s‖² = 0.49 · 2 · 0.64/3 ≈ 0.21 by hand. BAIL keeps the top 25 % by G/V, mostly
pairs with a ≈ a*(s), and should land far closer.
"""

import numpy as np

from bail.data import Batch
from bail.envelope import EnvelopeConfig
from bail.imitation import BCConfig, bc_program
from bail.loop import run_program
from bail.selection.pipeline import SelectionConfig, select_pairs

LOW, HIGH = -np.ones(2, np.float32), np.ones(2, np.float32)
BC = BCConfig(hidden=(64, 64), batch_size=100)
SELECTION = SelectionConfig(envelope=EnvelopeConfig(hidden=(64, 64), batch_size=200, max_epochs=60, patience=10))


def best_action(s):
    return 0.8 * s


def toy_batch(m=4000, seed=0):
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1, 1, (m, 2))
    good = rng.random(m) < 0.3
    a = np.where(good[:, None], best_action(s), rng.uniform(-1, 1, (m, 2)))
    r = 8.0 + s[:, 0] - np.sum((a - best_action(s)) ** 2, axis=1)
    f32 = lambda x: x.astype(np.float32)
    return Batch(f32(s), f32(a), f32(r), f32(rng.uniform(-1, 1, (m, 2))), np.ones(m, bool), np.zeros(m, bool)), good


def test_static_bail_imitates_the_best_actions_and_bc_does_not():
    batch, good = toy_batch()
    held_out = np.random.default_rng(1).uniform(-1, 1, (2000, 2)).astype(np.float32)
    mse = {}
    for algo in ("bail", "bc"):
        mask = select_pairs(batch, "border", SELECTION, seed=0).mask if algo == "bail" else np.ones(len(batch), bool)
        policy = run_program(bc_program(batch.observations[mask], batch.actions[mask], LOW, HIGH, BC), 3000, 3000)
        mse[algo] = float(np.mean(np.sum((policy(held_out) - best_action(held_out)) ** 2, axis=1)))
        if algo == "bail":
            assert mask.sum() == 1000  # ⌈0.25 · 4000⌉
            assert good[mask].mean() > 0.7  # mostly best actions (30 % of the batch)
        else:
            assert mask.all()
    assert mse["bc"] > 0.15  # at least about the hand-computed bias 0.21 of imitating everything
    assert mse["bail"] < 0.02 and mse["bail"] < 0.1 * mse["bc"]
