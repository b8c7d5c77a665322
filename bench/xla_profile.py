"""Profile of the steps that miss their targets (docs/performance.md), with JAX's profiler.

    python bench/xla_profile.py            # about 2 minutes on 2 cores; traces under /tmp/bail-profile

For each workload it records a trace (``jax.profiler.trace``) of compiled, warmed-up calls and
prints the XLA:CPU operations that took the most time, summed over all threads, plus the share
spent in matrix products. Workloads: 1 BC seed, 5 vmapped BC seeds, an envelope epoch on 1 M
samples. Python-level events (names starting with "$") and runtime bookkeeping are left out.
"""

from __future__ import annotations

import collections
import gzip
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
from run import bc_seeds_program, hopper_like  # noqa: E402

RUNTIME = ("PjitFunction", "PjRt", "Execute", "Allocate", "Handle inputs", "ParseArguments",
           "PythonRefManager", "CreateOutputs", "ThunkExecutor", "TfrtCpu")
MATMUL = ("dot", "gemm", "matmul", "ynn", "xnn", "conv")


def trace_ops(fn, name: str) -> tuple[float, collections.Counter]:
    """Wall seconds of one traced call of ``fn`` and the total µs per XLA operation name."""
    import jax
    out = Path("/tmp/bail-profile") / name
    start = time.perf_counter()
    with jax.profiler.trace(str(out), create_perfetto_trace=True):
        fn()
    wall = time.perf_counter() - start
    trace = sorted(out.glob("plugins/profile/*/perfetto_trace.json.gz"))[-1]
    data = json.load(gzip.open(trace))
    events = data["traceEvents"] if isinstance(data, dict) else data
    ops = collections.Counter()
    for e in events:
        if e.get("ph") == "X" and not e["name"].startswith("$") and not any(r in e["name"] for r in RUNTIME):
            ops[e["name"]] += e.get("dur", 0.0)
    return wall, ops


def show(title: str, wall: float, ops: collections.Counter, per: int) -> dict:
    total = sum(ops.values())
    matmul = sum(v for k, v in ops.items() if any(m in k.lower() for m in MATMUL))
    print(f"\n{title}: wall {wall:.3f} s; XLA op time {total / 1e6:.3f} s summed over threads; "
          f"matrix products {100 * matmul / max(total, 1):.0f} %")
    for k, v in ops.most_common(8):
        print(f"  {v / per:9.1f} µs per step  {100 * v / total:5.1f} %  {k}")
    return {"wall_s": wall, "op_s": total / 1e6, "matmul_share": matmul / max(total, 1),
            "top": [[k, v / 1e6] for k, v in ops.most_common(8)]}


def main() -> None:
    import jax

    from bail.cli import Parser
    from bail.envelope import fit_envelope
    p = Parser(prog="xla_profile", description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="tiny sizes, nothing written (tests/test_bench.py)")
    args = p.parse_args()
    n, m = (20, 3000) if args.smoke else (2000, 1_000_000)
    results = {}
    for seeds in (1, 5):
        f, state, keys, (x, y) = bc_seeds_program(seeds, n)
        jax.block_until_ready(f(state, keys, x, y))
        wall, ops = trace_ops(lambda: jax.block_until_ready(f(state, keys, x, y)), f"bc{seeds}")
        results[f"bc_{seeds}_seeds"] = show(f"BC, {seeds} seed(s), {n} updates", wall, ops, n)
    b = hopper_like(m)
    G = np.random.default_rng(1).normal(size=len(b))
    fit_envelope(b.observations, G, max_epochs=1, patience=99, clip=False)  # compile
    wall, ops = trace_ops(lambda: fit_envelope(b.observations, G, max_epochs=2, patience=99, clip=False),
                          "envelope")
    results["envelope_2_epochs_1M"] = show("Envelope fit, 2 epochs on 1 M samples (800 minibatches each)",
                                           wall, ops, 1600)
    if args.smoke:
        return
    out = HERE / "results" / "profile.json"
    out.write_text(json.dumps(results, indent=1))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
