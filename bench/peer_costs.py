"""The cost of each training cell of a sweep file, measured on short runs: the estimate each
sweep file writes in its header.

    taskset -c 0 python bench/peer_costs.py                      # experiments/peers.toml, shipped batch
    python bench/peer_costs.py --sweep S.toml --dataset B.h5 --short 200 --long 400 --episodes 1

For every column of the sweep, two runs of its configuration on the batch, ``--short`` and
``--long`` updates with one evaluation at the end, give the seconds per update (their difference
over the extra updates) and the fixed seconds (loading, selection, compiling). A column that fits
an envelope runs the short run once more before them, which fits it into a temporary cache that
the two timed runs reuse; its fixed seconds are that first run's. An evaluation's seconds (of the
last policy: a policy that falls early evaluates faster) are timed apart. A cell of the sweep's
budget is then estimated as the first short run plus the remaining updates and evaluations. Run
it pinned to one core on an otherwise idle machine: the sweep's local workers are pinned likewise.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from bail.cli import Parser

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    p = Parser(prog="peer_costs", description=__doc__.splitlines()[0])
    p.add_argument("--sweep", default=str(ROOT / "experiments" / "peers.toml"))
    p.add_argument("--dataset", help="batch file (default: the shipped batch)")
    p.add_argument("--short", type=int, default=2000)
    p.add_argument("--long", type=int, default=6000)
    p.add_argument("--episodes", type=int, help="evaluation episodes (default: the sweep's)")
    args = p.parse_args()
    os.environ["BAIL_CACHE"] = tempfile.mkdtemp(prefix="bail-cache-")
    from bail.algos.registry import algorithm
    from bail.data import shipped_batch_path
    from bail.evaluate import evaluate
    from bail.host import cores
    from bail.sweep.grid import read_sweep
    from bail.train import train

    tmp = Path(tempfile.mkdtemp(prefix="bail-costs-"))
    sweep = read_sweep(args.sweep, tmp / "sweep")
    first = next(iter(sweep.batch_sources))
    cells = {c.variant: c.config for c in sweep.train if c.batch == first and c.seed == sweep.train[0].seed}
    dataset = args.dataset or str(shipped_batch_path())
    budget = next(iter(cells.values())).updates
    every = next(iter(cells.values())).eval_every
    episodes = args.episodes or next(iter(cells.values())).eval_episodes
    print(f"{sweep.name}: cells of {budget} updates, an evaluation every {every} on {episodes} episodes; "
          f"measured on {Path(dataset).name} with {cores()} core(s)")
    total = 0.0
    for variant, config in cells.items():
        # an envelope-fitting column runs the short run twice: the first fits (and fills the
        # cache), the other two reuse the fit, so that their difference is the updates' alone
        lengths = (args.short, args.short, args.long) if algorithm(config.algo).envelope else (args.short, args.long)
        seconds, policy = [], None
        for i, updates in enumerate(lengths):
            cfg = replace(config, dataset=dataset, updates=updates, eval_every=updates,
                          eval_episodes=episodes)
            tic = time.perf_counter()
            policy = train(cfg, tmp / f"{variant}-{i}", progress=False).policy
            seconds.append(time.perf_counter() - tic)
        tic = time.perf_counter()
        evaluate(policy, str(config.env_id), episodes=episodes, seed=0)
        evaluation = time.perf_counter() - tic
        per_update = (seconds[-1] - seconds[-2]) / (args.long - args.short)
        cell = seconds[0] + (budget - args.short) * per_update + (-(-budget // every) - 1) * evaluation
        total += cell
        print(f"{variant:>12}: {per_update * 1e3:.3f} ms an update, {seconds[0]:.1f} s for the first "
              f"{args.short} with its evaluation, {evaluation:.1f} s an evaluation → a cell ≈ {cell:.0f} s")
    seeds = len({c.seed for c in sweep.train})
    print(f"one batch, {len(cells)} columns × {seeds} seeds ≈ {total * seeds:.0f} core-seconds")


if __name__ == "__main__":
    main()
