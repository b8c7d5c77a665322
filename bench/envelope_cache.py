"""What the envelope cache (bail.cache) saves.

    python bench/envelope_cache.py           # paper_cpu's grid, and a fit then its reuse on the shipped batch
    python bench/envelope_cache.py --smoke   # the live part on a small random batch

The grid part reads only committed files: the cells of docs/results/paper_cpu/sweep.json that fit
an envelope, grouped by what the fit depends on there (batch, seed, the returns' settings — the
no-augment variant has other returns — and the fit's settings less clipping), and each cell's fit
seconds summed from its envelope.json. Every fit after the first of its group is one the cache
would have reused. The live part times a fit and its reuse (on an otherwise idle machine only).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from bail.cli import Parser

ROOT = Path(__file__).resolve().parents[1]


def grid(results: Path) -> None:
    from bail.algos.registry import algorithm
    from bail.envelope.cache import AFTER_FIT
    from bail.sweep.grid import sweep_from_spec

    sweep = sweep_from_spec(json.loads((results / "sweep.json").read_text()), results)
    groups: dict[str, list[float]] = {}
    for cell in sweep.train:
        if not algorithm(cell.config.algo).envelope:
            continue
        sel = asdict(cell.config.selection)  # type: ignore[attr-defined]
        fit = {k: v for k, v in sel["envelope"].items() if k not in AFTER_FIT}
        key = json.dumps([cell.batch, cell.seed, sel["gamma"], sel["horizon"], sel["augment"], fit], sort_keys=True)
        stored = json.loads((cell.out / "envelope.json").read_text())
        groups.setdefault(key, []).append(sum(h["seconds"] for h in stored["history"]))
    cells = sum(len(g) for g in groups.values())
    fitted = sum(sum(g) for g in groups.values())
    saved = sum(sum(g) - g[0] for g in groups.values())
    wall = sum(float((c.out / "timings.csv").read_text().splitlines()[-1].split(",")[1]) for c in sweep.train)
    print(f"{results.name}: {cells} cells fit an envelope, {len(groups)} distinct fits; fitting took "
          f"{fitted:.0f} s, of which the cache saves {saved:.0f} s ({saved / fitted:.0%} of the fitting, "
          f"{saved / wall:.1%} of the grid's {wall:.0f} s of training cells)")


def live(smoke: bool) -> None:
    os.environ["BAIL_CACHE"] = tempfile.mkdtemp(prefix="bail-cache-")
    from bail.data import load_batch, shipped_batch_path
    from bail.envelope import fit_envelope
    from bail.selection.pipeline import SelectionConfig, batch_returns

    if smoke:
        rng = np.random.default_rng(0)
        obs = rng.normal(size=(3000, 11)).astype(np.float32)
        G, name, kw = obs[:, 0] * 10 + rng.normal(size=3000), "a 3 000-point random batch", {"max_updates": 100}
    else:
        batch = load_batch(shipped_batch_path())
        obs, G, name, kw = batch.observations, batch_returns(batch, SelectionConfig()), "the shipped batch", {}
    seconds = []
    for _ in range(2):
        tic = time.perf_counter()
        fit_envelope(obs, G, seed=0, **kw)
        seconds.append(time.perf_counter() - tic)
    print(f"{name}: the fit {seconds[0]:.1f} s, its reuse from the cache {seconds[1]:.2f} s")


def main() -> None:
    p = Parser(prog="envelope_cache", description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="a small random batch for the live part")
    args = p.parse_args()
    grid(ROOT / "docs" / "results" / "paper_cpu")
    live(args.smoke)


if __name__ == "__main__":
    main()
