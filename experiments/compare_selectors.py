"""Does a variant beat the paper's BAIL? The recommendation rule, computed from a sweep's runs.

    python experiments/compare_selectors.py SWEEP [--reference bail-paper] [--out FILE.md]

For every batch of the sweep and every variant (``runs/<batch>/<variant>/s<seed>``, bail's and
``bench/d3rlpy_offline.py``'s alike), the mean over seeds of two figures of ``bail report``: the
return at the last evaluation (the paper's Table 1) and each run's mean over the second half of
training (steadier). Beside each, its relative difference from the reference variant on the same
batch, (x − x_ref) / |x_ref|, then the mean of those differences over the batches and the worst.

A variant is *recommended* over the reference by a figure when, on every batch of the sweep (those
its ``sweep.json`` names, or else those with runs), both have runs, its mean difference is at least
+10 %, no batch's is below −10 % (the recommendation rule, our thresholds) and the 95 % bootstrap
interval of the mean difference over batches and seeds (``bail.report.relative_difference``) lies
above 0; and it is recommended when it is by both figures (the last section). A variant is
*incomplete* while it or the reference lacks runs on a batch, or lacks a seed its ``sweep.json``
gives it there (the variant's own ``seeds``, else the sweep's), so that no verdict rests on part of
a cell's seeds. A run that also evaluates another policy (``--td3bc.averaged-actor``) gives that
policy a row of its own, ``<variant>:averaged``, on the same seeds and evaluation episodes.
The verdict is given for each figure, then on both: a user cannot pick a checkpoint offline, so
the policy at the last evaluation must be as good as the steadier figure says.

A curve that still rises or falls at the end is not a converged result. The third table gives,
for every variant and batch, how much the seeds' mean curve still changes over the second half
of training (``bail.report.second_half_trend``: the rise of the least-squares line through its
evaluations there, ``bail report``'s "Trend at the end of training", equal to the mean of the
runs' rises) as a fraction of its second-half mean, ± the line's standard error (evaluations
taken as independent). Where the rise
is 10 % or more in size (our threshold, the rule's own margin) and more than twice its standard
error (with fewer than three evaluations there, no error: the rise alone), for the variant or the
reference, the verdict says "at this budget" and names the batches: there it may change with
more updates.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bail.cli import Parser
from bail.errors import BailError
from bail.files import check_writable, write_text
from bail.report import Run, read_runs, relative_difference, second_half, second_half_trend
from bail.sweep.grid import sweep_from_spec

GAIN, LOSS = 0.10, -0.10  # at least +10 % on average, no batch below −10 %
SETTLED = 0.10  # ours: a curve has flattened when its second half rises or falls by less than 10 %


def figure_of(run: Run, figure: str) -> float:
    """``"last"``: the return at the run's last evaluation; ``"late"``: its second-half mean."""
    return float(run.returns[-1]) if figure == "last" else second_half(run.updates, run.returns)[0]


def values(runs: list[Run], figure: str) -> dict[tuple[str, str], np.ndarray]:
    """(batch, variant) → the figure (:func:`figure_of`) of each of its runs."""
    out: dict[tuple[str, str], list[float]] = {}
    for r in runs:
        out.setdefault((r.batch, r.algo), []).append(figure_of(r, figure))
    return {key: np.array(v) for key, v in out.items()}


def missing_seeds(runs: list[Run], seeds: dict[str, set[int]] | None) -> set[tuple[str, str]]:
    """The (batch, variant) cells with runs that lack a seed ``seeds`` (:func:`sweep_grid`) gives
    the variant; none where no seeds are required."""
    if seeds is None:
        return set()
    have: dict[tuple[str, str], set[int]] = {}
    for r in runs:
        have.setdefault((r.batch, r.algo), set()).add(r.seed)
    return {(b, v) for (b, v), s in have.items() if not seeds.get(v.split(":")[0], seeds[""]) <= s}


def trends(runs: list[Run]) -> dict[tuple[str, str], tuple[float, float]]:
    """(batch, variant) → the rise of the seeds' mean curve over the second half of training and
    its standard error, both as fractions of the curve's second-half mean (0 where that is 0)."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        groups.setdefault((r.batch, r.algo), []).append(r)
    out = {}
    for key, group in groups.items():
        n = min(len(r.returns) for r in group)
        updates, curve = group[0].updates[:n], np.mean([r.returns[:n] for r in group], axis=0)
        mean, (rise, error) = second_half(updates, curve)[0], second_half_trend(updates, curve)
        out[key] = (0.0, 0.0) if mean == 0 else (rise / abs(mean), error / abs(mean))
    return out


def unsettled(trend: dict[tuple[str, str], tuple[float, float]], batches: list[str], variant: str,
              reference: str) -> list[str]:
    """The batches where the variant's or the reference's mean curve still changes: a rise of at
    least ``SETTLED`` of its mean in size, and more than twice its standard error where it has one."""
    def changing(b: str, v: str) -> bool:
        rise, error = trend.get((b, v), (0.0, 0.0))
        return abs(rise) >= SETTLED and not abs(rise) <= 2 * error  # a NaN error: the rise alone
    return [b for b in batches if changing(b, variant) or changing(b, reference)]


def verdict(pairs: list[tuple[np.ndarray, np.ndarray] | None]) -> tuple[tuple[float, float, float] | None,
                                                                       float | None, str]:
    """A variant's (runs, reference runs) figures per batch → its mean relative difference over
    the batches with the 95 % interval (:func:`bail.report.relative_difference`), the worst
    batch's difference, and the rule's verdict: ``recommended``, ``not recommended``, or
    ``incomplete`` if a batch lacks either's runs (or a seed) or the reference's mean is 0."""
    if not pairs or any(p is None or p[1].mean() == 0 for p in pairs):
        return None, None, "incomplete"
    xs, ys = zip(*pairs)  # type: ignore[misc]
    interval = relative_difference(xs, ys)
    worst = min((x.mean() - y.mean()) / abs(y.mean()) for x, y in zip(xs, ys))
    ok = interval[0] >= GAIN and worst >= LOSS and interval[1] > 0
    return interval, float(worst), "recommended" if ok else "not recommended"


def pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:+.1f} %"


def sweep_grid(sweep: Path) -> tuple[list[str], dict[str, set[int]] | None]:
    """The batch names the sweep's ``sweep.json`` defines, read from its batch keys alone, so that
    a sweep naming an algorithm bail no longer has (beyond's ``bail-critic``) still gives them; and
    the seeds each variant is to have on every batch, by variant name, with ``""`` for the sweep's
    own seeds (a variant it does not name, such as a d3rlpy run's, is held to those). Without a
    ``sweep.json``: no batches and no seeds required (None)."""
    path = sweep / "sweep.json"
    if not path.is_file():
        return [], None
    try:
        spec = json.loads(path.read_text())
        batches = {k: spec[k] for k in ("name", "seeds", "batches") if k in spec} if isinstance(spec, dict) else spec
        names = list(sweep_from_spec(batches, sweep).batch_sources)
    except ValueError as e:  # JSONDecodeError
        raise BailError(f"{path}: not readable ({e})") from None
    seeds = {"": set(spec.get("seeds", [0]))}
    variants = spec.get("variants")
    for name, v in (variants.items() if isinstance(variants, dict) else ()):
        if isinstance(v, dict) and isinstance(v.get("seeds"), list):
            seeds[name] = set(v["seeds"])
    return names, seeds


def table(runs: list[Run], batches: list[str], figure: str, reference: str,
          seeds: dict[str, set[int]] | None = None) -> tuple[str, dict[str, tuple[str, bool]]]:
    """The markdown table of one figure, a row per variant and a column per batch, and each
    variant's verdict with whether a curve it rests on still changes (:func:`unsettled`). A cell
    short of the seeds ``seeds`` requires (:func:`missing_seeds`) is shown with its number of runs,
    and keeps its variant (every variant, where it is the reference's) from a verdict."""
    m, trend, short = values(runs, figure), trends(runs), missing_seeds(runs, seeds)
    variants = [reference] + sorted({v for _, v in m} - {reference})
    rows = ["| variant | " + " | ".join(batches) + " | mean [95 % interval] | worst | verdict |",
            "|---" * (len(batches) + 4) + "|"]
    verdicts = {}
    for v in variants:
        cells, pairs = [], []
        for b in batches:
            if (b, v) not in m:
                cells.append("—")
                pairs.append(None)
                continue
            x, ref = m[b, v], m.get((b, reference))
            d = None if ref is None or ref.mean() == 0 else (x.mean() - ref.mean()) / abs(ref.mean())
            pairs.append(None if ref is None or {(b, v), (b, reference)} & short else (x, ref))
            cells.append(f"{x.mean():.1f} ({len(x)})" + ("" if v == reference else f" {pct(d)}"))
        interval, worst, say = verdict(pairs) if v != reference else (None, None, "reference")
        changing = unsettled(trend, batches, v, reference) if say not in ("incomplete", "reference") else []
        verdicts[v] = (say, bool(changing))
        if changing:
            say += f" at this budget (still changing on {', '.join(changing)})"
        mean = "—" if interval is None else f"{pct(interval[0])} [{pct(interval[1])}, {pct(interval[2])}]"
        rows.append(f"| {v} | " + " | ".join(cells) + f" | {mean} | {pct(worst)} | {say} |")
    return "\n".join(rows), verdicts


def both_table(last: dict[str, tuple[str, bool]], late: dict[str, tuple[str, bool]]) -> str:
    """The verdict on both figures (:func:`table`'s verdicts): recommended only where both
    figures' verdicts recommend, "at this budget" where either's curves still change."""
    rows = ["| variant | last evaluation | second half | verdict |", "|---|---|---|---|"]
    for v, (a, changing_a) in last.items():
        if a == "reference":
            continue
        b, changing_b = late[v]
        both = "incomplete" if "incomplete" in (a, b) else \
            "recommended" if a == b == "recommended" else "not recommended"
        rows.append(f"| {v} | {a} | {b} | {both}{' at this budget' if changing_a or changing_b else ''} |")
    return "\n".join(rows)


def trend_table(runs: list[Run], batches: list[str], reference: str) -> str:
    """The markdown table of :func:`trends`: a row per variant, a column per batch."""
    trend = trends(runs)
    variants = [reference] + sorted({v for _, v in trend} - {reference})
    rows = ["| variant | " + " | ".join(batches) + " |", "|---" * (len(batches) + 1) + "|"]
    for v in variants:
        cells = [f"{pct(trend[b, v][0])} ± {'—' if np.isnan(trend[b, v][1]) else f'{100 * trend[b, v][1]:.1f}'}"
                 if (b, v) in trend else "—" for b in batches]
        rows.append(f"| {v} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main() -> None:
    ap = Parser(prog="compare_selectors", description=__doc__.split("\n")[0])
    ap.add_argument("sweep", type=Path)
    ap.add_argument("--reference", default="bail-paper", help="the variant the others are measured against")
    ap.add_argument("--out", type=Path, help="also write the tables to this markdown file")
    args = ap.parse_args()
    sweep = args.sweep.expanduser()
    try:
        if args.out is not None:
            check_writable(args.out)
        runs = read_runs(sweep, others=True)
        named, seeds = sweep_grid(sweep)
        batches = sorted(set(named) | {r.batch for r in runs})
    except BailError as e:
        ap.error(str(e))
    if not runs:
        ap.error(f"{args.sweep}: no finished runs under runs/<batch>/<variant>/s<seed>")
    if args.reference not in {r.algo for r in runs}:
        ap.error(f"{args.sweep}: no finished runs of the reference variant {args.reference!r}")
    (last, last_says), (late, late_says) = (table(runs, batches, figure, args.reference, seeds)
                                            for figure in ("last", "late"))
    text = (f"# Against {args.reference}: mean over seeds (runs), and the difference from {args.reference}\n\n"
            "## Return at the last evaluation\n\n" + last + "\n\n"
            "## Mean over the second half of training\n\n" + late + "\n\n"
            "## Rise over the second half, as a fraction of its mean (± standard error)\n\n"
            + trend_table(runs, batches, args.reference) + "\n\n"
            "## Both figures\n\n" + both_table(last_says, late_says) + "\n")
    print(text, end="")
    if args.out:
        write_text(args.out, text)


if __name__ == "__main__":
    main()
