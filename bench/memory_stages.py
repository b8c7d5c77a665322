"""Resident memory of the BAIL pipeline stage by stage (the memory target of docs/performance.md).

    python bench/memory_stages.py [--m 4000000] [--updates 1000]

Writes the shipped Hopper batch tiled to m transitions into a temporary uncompressed HDF5 file
(in a separate interpreter), then, in this one, runs the stages as ``bail train`` does — load,
returns, envelope fit, selection, BC — and prints the RSS after each stage and the highest RSS
seen during it (sampled every 5 ms by a background thread).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from run import KEYS, in_subprocess, memory_status, peak_rss  # noqa: E402

from bail.cli import Parser  # noqa: E402


def rss_mib() -> float:
    return memory_status("VmRSS") / 2**20


class StagePeaks:
    """Samples the RSS in a daemon thread; ``mark(name)`` prints the stage's end and peak RSS."""

    def __init__(self):
        self.peak = rss_mib()
        threading.Thread(target=self._sample, daemon=True).start()

    def _sample(self):
        while True:
            self.peak = max(self.peak, rss_mib())
            time.sleep(0.005)

    def mark(self, name: str) -> None:
        now = rss_mib()
        print(f"{name:24} RSS {now:7.0f} MiB   peak during stage {max(self.peak, now):7.0f} MiB", flush=True)
        self.peak = now


def main() -> None:
    p = Parser(prog="memory_stages", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--m", type=int, default=4_000_000)
    p.add_argument("--updates", type=int, default=1000)
    p.add_argument("--fit-updates", type=int, default=40_000, help="the envelope fit's budget (default: bail's)")
    args = p.parse_args()
    if args.m < 1000 or args.updates < 1:
        p.error("--m must be at least 1000 and --updates positive")
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "batch.h5")
        in_subprocess(f"write_tiled_batch({args.m}, {path!r})")
        stages = StagePeaks()
        import jax.numpy as jnp

        from bail.data.io import load_batch
        from bail.envelope import fit_envelope
        from bail.imitation import bc_program
        from bail.loop import run_program
        from bail.memory import aligned_rows, release_freed_memory
        from bail.selection import select
        from bail.selection.pipeline import SelectionConfig, batch_returns
        jnp.zeros(1).block_until_ready()
        stages.mark("runtime (imports)")
        batch = load_batch(path)
        nbytes = sum(getattr(batch, k).nbytes for k in KEYS)
        stages.mark(f"load ({nbytes / 2**20:.0f} MiB batch)")
        G = batch_returns(batch, SelectionConfig())
        release_freed_memory()
        stages.mark("returns")
        envelope = fit_envelope(batch.observations, G, max_updates=args.fit_updates)
        stages.mark(f"envelope ({len(envelope.history)} epochs)")
        mask = select("border", returns=G, values=envelope.clipped(envelope.fitted_values))
        obs, act = aligned_rows(batch.observations, mask), aligned_rows(batch.actions, mask)
        del batch, G, envelope  # as `bail train` does: training needs only the selected rows
        release_freed_memory()
        stages.mark("selection")
        ones = np.ones(act.shape[1], np.float32)
        run_program(bc_program(obs, act, -ones, ones), args.updates, args.updates)
        stages.mark(f"BC ({args.updates} updates)")
        print(f"peak RSS {peak_rss() / 2**20:.0f} MiB = {peak_rss() / nbytes:.2f}× the batch")


if __name__ == "__main__":
    main()
