"""Do bail's TD3+BC and IQL reach d3rlpy's returns? The fidelity check, from a sweep's runs.

    python experiments/fidelity.py SWEEP [--out FILE.md] [--figure FILE.png]

For every batch of the sweep with finished runs of both bail's ``td3bc`` and d3rlpy's
(``d3rlpy-td3bc``, written there by ``bench/d3rlpy_offline.py``), and likewise ``iql``: the number
of seeds of each, the mean ± std over seeds (ddof 1) of two figures of ``bail report`` — the
return at the last evaluation and each run's mean over the second half of training — and bail's
relative difference from d3rlpy, (m_bail − m_d3rlpy) / |m_d3rlpy|.

The two *agree* on a figure when that difference is within ±10 %, or when the two means are
closer than the larger of their seed stds (our threshold); with a single seed on either side
there is no spread and only the 10 % counts.

``--figure`` draws a panel per batch and algorithm: each side's mean learning curve over its
seeds with a ±1 std band.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from compare_selectors import figure_of

from bail.cli import Parser
from bail.errors import BailError
from bail.files import check_writable, write_text
from bail.plots import plot_curves
from bail.report import Run, read_runs

PAIRS = (("td3bc", "d3rlpy-td3bc"), ("iql", "d3rlpy-iql"))
WITHIN = 0.10


def spread(values: list[float]) -> tuple[float, float | None]:
    """Mean and std over seeds (ddof 1; None for one seed)."""
    return float(np.mean(values)), float(np.std(values, ddof=1)) if len(values) > 1 else None


def agree(ours: list[float], theirs: list[float]) -> tuple[float, bool]:
    """bail's relative difference from d3rlpy, and whether the two agree (module docstring)."""
    (m, s), (m_ref, s_ref) = spread(ours), spread(theirs)
    difference = (m - m_ref) / abs(m_ref)
    seeds = max(s, s_ref) if s is not None and s_ref is not None else None
    return difference, abs(difference) <= WITHIN or (seeds is not None and abs(m - m_ref) < seeds)


def cell(values: list[float]) -> str:
    m, s = spread(values)
    return f"{m:.1f}" + (f" ± {s:.1f}" if s is not None else "") + f" ({len(values)})"


def table(runs: list[Run]) -> tuple[str, dict[str, dict[str, list[Run]]]]:
    """The markdown table, and the runs it compares by batch and column (for the figure)."""
    grouped: dict[str, dict[str, list[Run]]] = {}
    for r in runs:
        grouped.setdefault(r.batch, {}).setdefault(r.algo, []).append(r)
    lines = ["| batch | algorithm | figure | bail (seeds) | d3rlpy (seeds) | bail vs d3rlpy | agree |",
             "|---|---|---|---|---|---|---|"]
    compared: dict[str, dict[str, list[Run]]] = {}
    for batch, columns in grouped.items():
        for ours, theirs in PAIRS:
            if ours not in columns or theirs not in columns:
                continue
            compared.setdefault(batch, {}).update({ours: columns[ours], theirs: columns[theirs]})
            for figure, name in (("last", "last evaluation"), ("late", "second-half mean")):
                x = [figure_of(r, figure) for r in columns[ours]]
                y = [figure_of(r, figure) for r in columns[theirs]]
                difference, same = agree(x, y)
                lines.append(f"| {batch} | {ours} | {name} | {cell(x)} | {cell(y)} | {100 * difference:+.1f} % | "
                             f"{'yes' if same else 'no'} |")
    return "\n".join(lines) + "\n", compared


def draw(compared: dict[str, dict[str, list[Run]]], path: Path) -> None:
    """A panel per batch and algorithm: bail's and d3rlpy's mean curves over seeds, ±1 std."""
    panels = {}
    for batch, columns in compared.items():
        for ours, theirs in PAIRS:
            if ours in columns:
                curves = {}
                for index, name in enumerate((ours, theirs)):
                    group = columns[name]
                    n = min(len(r.returns) for r in group)
                    y = np.stack([r.returns[:n] for r in group])
                    side = "bail" if index == 0 else "d3rlpy"
                    label = f"{side} {ours} ({len(group)} seed{'s' * (len(group) > 1)})"
                    curves[label] = (group[0].updates[:n], y.mean(0), y.std(0), index)
                panels[f"{batch}: {ours}"] = curves
    plot_curves(panels, {}, path, "bail against d3rlpy 2.8.1; mean ± std over seeds")


def main() -> None:
    p = Parser(prog="fidelity", description=__doc__.splitlines()[0])
    p.add_argument("sweep", type=Path)
    p.add_argument("--out", type=Path, help="write the table here (markdown) as well as printing it")
    p.add_argument("--figure", type=Path, help="draw the learning curves here (PNG)")
    args = p.parse_args()
    if not (args.sweep / "runs").is_dir():
        p.error(f"{args.sweep}: no runs/ folder (not a sweep directory)")
    try:
        for path in (args.out, args.figure):
            if path is not None:
                check_writable(path)
        text, compared = table(read_runs(args.sweep))
    except BailError as e:
        p.error(str(e))
    if not compared:
        p.error(f"{args.sweep}: no batch has finished runs of both bail's and d3rlpy's td3bc or iql")
    print(text, end="")
    if args.out:
        write_text(args.out, text)
    if args.figure:
        draw(compared, args.figure)


if __name__ == "__main__":
    main()
