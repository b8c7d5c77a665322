"""Run the sweep's cheap training cells first (bail sweep's own cells and worker, another order).

The sweep schedules a batch's costliest cells (BCQ, ~1 h each) first; to have BAIL/BC/Highest/
Recent results on both finished batches within this session, those cells run here first, in two
pinned worker processes, exactly as bail sweep would run them. Finished cells are skipped by a
later `bail sweep` (and by this script)."""
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from bail.experiments.grid import read_sweep
from bail.experiments.worker import pin_to_core, run_cell

ORDER = ["bail", "bc", "highest", "recent", "no-clip", "no-augment", "bail-td"]

if __name__ == "__main__":
    out = Path.home() / "bail-study"
    sweep = read_sweep(out / "code/experiments/paper_cpu.toml", out)
    ready = {c.batch for c in sweep.collect if c.path.exists()}
    cells = [t for t in sweep.train if t.needs in ready and t.variant in ORDER
             and not (t.out / "policy.safetensors").exists()]
    cells.sort(key=lambda t: (ORDER.index(t.variant), t.seed, t.batch))
    ctx = multiprocessing.get_context("spawn")
    cores = ctx.Queue()
    for c in sorted(os.sched_getaffinity(0))[:2]:
        cores.put(c)
    with ProcessPoolExecutor(2, mp_context=ctx, initializer=pin_to_core, initargs=(cores,)) as pool:
        futures = {pool.submit(run_cell, c): c for c in cells}
        for i, f in enumerate(as_completed(futures), 1):
            ok, summary, seconds = f.result()
            status = "" if ok else "FAILED: "
            print(f"[{i}/{len(cells)}] {futures[f].label}: {status}{summary} ({seconds:.0f} s)", flush=True)
