"""The envelope fit's budget counted in epochs (the authors' code) against updates.

    python bench/envelope_budget.py            # the toy batch
    python bench/envelope_budget.py --shipped  # and the shipped Hopper batch (180 k transitions)

Toy batch: S ~ U(-1, 1)^4, G = 50 + 30 sin(2 S_0) + 20 S_1² − |N(0, 8)|, 20 k points; the true
mean gap E|N(0, 8)| = 8·√(2/π) ≈ 6.38. Prints the fit's tightness (mean V − G, fraction of points
at or below V), where it stopped and its wall time (only meaningful on an otherwise idle machine).
"""

from __future__ import annotations

import math
import time

import numpy as np

from bail.cli import Parser
from bail.envelope import envelope_stats, fit_envelope

SCHEDULES = {"epochs (authors': 50, patience 4)": dict(max_epochs=50, patience=4),
             "updates (default: 40 000, patience 3 200)": {}}


def toy(m=20_000, seed=0):
    rng = np.random.default_rng(seed)
    S = rng.uniform(-1, 1, (m, 4)).astype(np.float32)
    return S, 50 + 30 * np.sin(2 * S[:, 0]) + 20 * S[:, 1] ** 2 - np.abs(rng.normal(0, 8, m))


def report(name, obs, G):
    for schedule, kw in SCHEDULES.items():
        tic = time.perf_counter()
        env = fit_envelope(obs, G, seed=0, **kw)
        s = envelope_stats(env.fitted_values, G, env.clip)
        last = env.history[-1]
        print(f"{name} | {schedule}: mean V − G {s['mean_gap']:.2f}, G ≤ V {s['fraction_at_or_below']:.4f}, "
              f"best at update {env.best_update} of {last['updates']} ({last['epoch']} epochs), "
              f"C = {env.clip:.2f}, {time.perf_counter() - tic:.0f} s", flush=True)


def main():
    p = Parser(prog="envelope_budget")
    p.add_argument("--shipped", action="store_true")
    p.add_argument("--m", type=int, default=20_000, help="points of the toy batch (default 20 000)")
    p.add_argument("--budget", type=int, help="the update-counted fit's max_updates (default: bail's)")
    p.add_argument("--epochs", type=int, default=50, help="the epoch-counted fit's max_epochs (default 50)")
    args = p.parse_args()
    SCHEDULES["epochs (authors': 50, patience 4)"]["max_epochs"] = args.epochs
    if args.budget:
        SCHEDULES["updates (default: 40 000, patience 3 200)"]["max_updates"] = args.budget
    print(f"toy: true mean gap {8 * math.sqrt(2 / math.pi):.2f}; a constant at max G gives", end=" ")
    S, G = toy(args.m)
    print(f"{np.mean(G.max() - G):.2f}")
    report(f"toy {args.m / 1000:g} k", S, G)
    if args.shipped:
        from bail.data import load_batch, shipped_batch_path
        from bail.selection.pipeline import SelectionConfig, batch_returns
        b = load_batch(shipped_batch_path())
        report("shipped 180 k", b.observations, batch_returns(b, SelectionConfig()))


if __name__ == "__main__":
    main()
