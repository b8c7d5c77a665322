"""Does a longer budget change the ranking? The 300 k → 1 M check, from two sweeps' runs.

    python experiments/budget_check.py SHORT LONG [--out FILE.md]

SHORT and LONG are sweep directories (or their exports under docs/results) with runs of the same
methods on the same batches (``runs/<batch>/<variant>/s<seed>``, bail's and
``bench/d3rlpy_offline.py``'s alike), trained for fewer and for more updates. For every batch
and method present in both, and for both figures of ``bail report`` (the return at the last
evaluation; each run's mean over the second half of training): the mean ± std (ddof 0) over
the seeds it has at both budgets (the others wait for their long runs) and the method's rank by
that mean (1: the highest).

Then every pair of methods whose order differs between the budgets, with the difference of their
means at each budget ± its standard error from the seeds, √(s₁²/n₁ + s₂²/n₂) with the sample std
(ddof 1). A pair whose new order at the long budget is more than twice its standard error is a
change of the ranking; a swap within that is inside the seeds' noise. With a single seed of
either there is no error, and the swap is said to be unjudged.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
from compare_selectors import figure_of

from bail.cli import Parser
from bail.errors import BailError
from bail.files import check_writable, write_text
from bail.report import Run, read_runs

FIGURES = {"last": "Return at the last evaluation", "late": "Mean over the second half of training"}
NOISE = 2.0  # a swap is a change when the long budget's difference is more than 2 standard errors


def values(runs: list[Run], figure: str) -> dict[tuple[str, str], np.ndarray]:
    """(batch, method) → the figure (compare_selectors' ``figure_of``: ``"last"`` or ``"late"``)
    of each of its runs."""
    out: dict[tuple[str, str], list[float]] = {}
    for r in runs:
        out.setdefault((r.batch, r.algo), []).append(figure_of(r, figure))
    return {key: np.array(v) for key, v in out.items()}


def ranks(means: dict[str, float]) -> dict[str, int]:
    """Each method's rank by its mean, 1 for the highest (ties in the order given)."""
    order = sorted(means, key=lambda m: -means[m])
    return {m: order.index(m) + 1 for m in means}


def difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """mean(a) − mean(b) and its standard error from the seeds (NaN with a single seed of either)."""
    if min(len(a), len(b)) < 2:
        return float(a.mean() - b.mean()), float("nan")
    return float(a.mean() - b.mean()), float(np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b)))


def _plus_minus(d: float, e: float) -> str:
    """The difference ± its standard error; the difference alone where there is no error."""
    return f"{d:+.1f}" if np.isnan(e) else f"{d:+.1f} ± {e:.1f}"


def budget(runs: list[Run]) -> int:
    """The sweep's number of updates: the last evaluated update of its longest run."""
    return max(int(r.updates[-1]) for r in runs)


def section(batch: str, figure: str, methods: list[str], short: dict, long: dict, budgets: tuple[int, int]) -> str:
    """One batch's table for one figure, and the pairs whose order differs between the budgets."""
    before, after = ({m: v[(batch, m)] for m in methods} for v in (short, long))
    rank_before = ranks({m: float(x.mean()) for m, x in before.items()})
    rank_after = ranks({m: float(x.mean()) for m, x in after.items()})
    lines = [f"### {batch}: {FIGURES[figure].lower()}", "",
             f"| method | {budgets[0]:,} updates | rank | {budgets[1]:,} updates | rank |", "|---|---|---|---|---|"]
    for m in sorted(methods, key=lambda m: rank_after[m]):
        b, a = before[m], after[m]
        lines.append(f"| {m} | {b.mean():.1f} ± {b.std():.1f} ({len(b)}) | {rank_before[m]} | "
                     f"{a.mean():.1f} ± {a.std():.1f} ({len(a)}) | {rank_after[m]} |")
    swaps, changes = [], 0
    for up, down in itertools.combinations(methods, 2):
        if (rank_before[up] < rank_before[down]) == (rank_after[up] < rank_after[down]):
            continue
        if rank_after[up] > rank_after[down]:
            up, down = down, up  # up is above down at the long budget
        (d_before, e_before), (d_after, e_after) = (difference(x[up], x[down]) for x in (before, after))
        judged = "unjudged (one seed)" if np.isnan(e_after) else (
            "a change" if d_after > NOISE * e_after else "within the seeds' noise")
        changes += judged == "a change"
        swaps.append(f"- {up} above {down}: {_plus_minus(d_before, e_before)} at {budgets[0]:,}, "
                     f"{_plus_minus(d_after, e_after)} at {budgets[1]:,}: {judged}")
    verdict = ("The ranking is the same at both budgets." if not swaps else
               f"{len(swaps)} pair(s) in another order, {changes} of them beyond twice the seeds' standard error.")
    return "\n".join([*lines, "", verdict, *([""] + swaps if swaps else [])])


def main() -> None:
    """Write (or print) the tables of the short and the long sweep, batch by batch."""
    ap = Parser(prog="budget_check", description=__doc__.split("\n")[0])
    ap.add_argument("short", type=Path, help="the sweep (or export) of fewer updates")
    ap.add_argument("long", type=Path, help="the sweep (or export) of more updates")
    ap.add_argument("--out", type=Path, help="Markdown file to write (default: print)")
    args = ap.parse_args()
    try:
        if args.out is not None:
            check_writable(args.out)
        short_runs, long_runs = read_runs(args.short), read_runs(args.long)
    except BailError as e:
        ap.error(str(e))
    if not short_runs or not long_runs:
        empty = args.short if not short_runs else args.long
        ap.error(f"{empty}: no finished runs under runs/<batch>/<variant>/s<seed>")
    budgets = budget(short_runs), budget(long_runs)
    if budgets[0] >= budgets[1]:
        ap.error(f"{args.short} ran {budgets[0]:,} updates and {args.long} {budgets[1]:,}: "
                 "the first must be the shorter")
    # a run of fewer updates in the long sweep is one copied in and not extended yet
    left_out = sum(int(r.updates[-1]) < budgets[1] for r in long_runs)
    long_runs = [r for r in long_runs if int(r.updates[-1]) == budgets[1]]
    # the same seeds at both budgets, so that a method's change is not another seed's luck
    paired = {(r.batch, r.algo, r.seed) for r in short_runs} & {(r.batch, r.algo, r.seed) for r in long_runs}
    methods = {(r.batch, r.algo) for r in long_runs}
    unpaired = sum((r.batch, r.algo) in methods and (r.batch, r.algo, r.seed) not in paired for r in short_runs)
    short_runs, long_runs = ([r for r in x if (r.batch, r.algo, r.seed) in paired] for x in (short_runs, long_runs))
    both = {(r.batch, r.algo) for r in short_runs} & {(r.batch, r.algo) for r in long_runs}
    batches = sorted({b for b, _ in both})
    if not batches:
        ap.error(f"{args.short} and {args.long} have no batch and method in common")
    parts = [f"# From {budgets[0]:,} to {budgets[1]:,} updates", "",
             f"Generated by `experiments/budget_check.py {args.short} {args.long}`: mean ± std (ddof 0) over seeds, "
             "the number of runs, and each method's rank by its mean. A pair in another order at the long budget "
             f"is a change of the ranking when its new difference exceeds {NOISE:g} standard errors of the seeds."
             + " Only the seeds a method has at both budgets are compared."
             + (f" Left out: {left_out} run(s) of {args.long} with fewer updates (not extended yet)."
                if left_out else "")
             + (f" Left out: {unpaired} run(s) of {args.short} whose seed has no run of {args.long} yet."
                if unpaired else "")]
    for figure in FIGURES:
        parts += ["", f"## {FIGURES[figure]}"]
        short, long = values(short_runs, figure), values(long_runs, figure)
        for batch in batches:
            methods = sorted(m for b, m in both if b == batch)
            parts += ["", section(batch, figure, methods, short, long, budgets)]
    text = "\n".join(parts) + "\n"
    if args.out:
        write_text(args.out, text)
    else:
        print(text, end="")


if __name__ == "__main__":
    main()
