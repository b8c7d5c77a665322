"""Run chosen cells of the paper_cpu sweep, in order, on one pinned core (bail sweep's own cells and
worker; finished cells are skipped here and by a later `bail sweep`).

    python cell_queue.py CORE ITEM...   ITEM = collect:<batch> | <batch-prefix>/<variant>[/s<seed>]

Started with the frozen code (PYTHONPATH=~/bail-study/code/src). Two queues on two cores must not
name the same cell."""
import os
import sys
from pathlib import Path

from bail.experiments.grid import read_sweep
from bail.experiments.worker import run_cell

if __name__ == "__main__":
    core, items = int(sys.argv[1]), sys.argv[2:]
    os.sched_setaffinity(0, {core})
    out = Path.home() / "bail-study"
    sweep = read_sweep(out / "code/experiments/paper_cpu.toml", out)
    for item in items:
        if item.startswith("collect:"):
            cells = [c for c in sweep.collect if c.batch.startswith(item[8:]) and not c.path.exists()]
        else:
            prefix, variant, *seed = item.split("/")
            cells = [t for t in sweep.train if t.batch.startswith(prefix) and t.variant == variant
                     and (not seed or f"s{t.seed}" == seed[0])
                     and not (t.out / "policy.safetensors").exists()]
        for c in cells:
            ok, summary, seconds = run_cell(c)
            print(f"core {core} {c.label}: {'' if ok else 'FAILED: '}{summary} ({seconds:.0f} s)", flush=True)
