"""Where in the buffer the selected pairs come from: the share of each quarter of a batch.

    python experiments/selection_origin.py BATCH.h5... [--seeds 0 1 2] [--runs SWEEP/runs] [--out FILE.md]

A behaviour agent improves while it collects, so the last quarter of a 1 M-step buffer holds the
transitions of its best policies, and "Recent data" (the last p of the buffer, paper §5) imitates
exactly those. BAIL (eq. 4), BAIL-TD (eq. 5), Highest returns and BAIL's two ablations (no
clipping, no augmentation) select by return instead; this script selects as ``bail train`` does
(``select_pairs`` with each variant's settings of ``experiments/paper_cpu.toml``, one envelope fit
per seed) and prints, per rule and seed, the fraction of the selected pairs that lie
in each quarter of the buffer (and the fraction of the whole batch selected), beside each
quarter's mean return G (eq. 1, with augmentation).

With ``--runs`` the clipping value C of each refit is printed beside the C in the matching run's
``envelope.json``, as a check that the selection analysed is the one that run imitated. Run it
pinned to one core (``taskset -c 0``) as the sweep's workers are: XLA:CPU rounds differently on
two cores, and early stopping can turn that into another fit (HalfCheetah, seed 0: C = 108.7 on
two cores, 133.5 pinned, the run's value).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from bail.cli import Parser
from bail.data import load_batch
from bail.errors import BailError
from bail.selection.pipeline import SelectionConfig, batch_returns, select_pairs

DEFAULT = SelectionConfig()
RULES = {  # the sweep's variant name → (selection rule, selection settings), as experiments/paper_cpu.toml
    "bail": ("border", DEFAULT), "bail-td": ("td", DEFAULT), "highest": ("highest", DEFAULT),
    "no-clip": ("border", replace(DEFAULT, envelope=replace(DEFAULT.envelope, clip=False))),
    "no-augment": ("border", replace(DEFAULT, augment="none")),
}


def quarter_shares(mask: np.ndarray) -> list[float]:
    """The fraction of the selected rows (mask) in each quarter of the rows, in buffer order."""
    quarters = np.array_split(mask, 4)
    return [q.sum() / mask.sum() for q in quarters]


def main() -> None:
    """Print (and with --out write) one markdown table over the given batches."""
    ap = Parser(prog="selection_origin", description=__doc__.split("\n")[0])
    ap.add_argument("batches", nargs="+", type=Path)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--rules", nargs="+", choices=list(RULES), default=list(RULES))
    ap.add_argument("--runs", type=Path, help="the sweep's runs/ directory, for the C check")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    missing = [str(p) for p in args.batches if not p.is_file()]
    if missing:
        ap.error(f"no such batch file: {', '.join(missing)}")
    lines = ["| batch | rule | seed | C (refit / run) | selected | Q1 | Q2 | Q3 | Q4 (last) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for path in args.batches:
        try:
            batch = load_batch(path)
        except BailError as e:
            ap.error(str(e))
        name = path.stem
        G = batch_returns(batch, DEFAULT)
        mean_G = [f"G {q.mean():.1f}" for q in np.array_split(G, 4)]
        lines.append(f"| {name} | (mean G of the quarter) | | | | " + " | ".join(mean_G) + " |")
        for rule in args.rules:
            by, cfg = RULES[rule]
            for seed in args.seeds if rule != "highest" else [0]:
                sel = select_pairs(batch, by, cfg, seed=seed)
                clip = "–"
                if sel.envelope is not None:
                    clip = "off" if sel.envelope.clip is None else f"{sel.envelope.clip:.1f}"
                    run_env = args.runs / name / rule / f"s{seed}" / "envelope.json" if args.runs else None
                    if run_env is not None and run_env.is_file() and sel.envelope.clip is not None:
                        clip += f" / {json.loads(run_env.read_text())['clip']:.1f}"
                shares = " | ".join(f"{100 * s:.1f} %" for s in quarter_shares(sel.mask))
                seed_cell = seed if sel.envelope is not None else "–"
                lines.append(f"| {name} | {rule} | {seed_cell} | {clip} | {100 * sel.mask.mean():.1f} % | {shares} |")
                print(lines[-1], flush=True)
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out:
        args.out.write_text(table)


if __name__ == "__main__":
    main()
