"""Milliseconds per update of bail's TD3+BC and IQL against d3rlpy's, on the same batch and cores
(the project's bar: ≥ 2× faster on one pinned core).

    taskset -c 0 python bench/peer_speed.py --d3rlpy-python ~/d3rlpy-venv/bin/python [--dataset B.h5]

bail's update is its registered program's jitted ``run`` of ``--updates`` updates (one
``lax.scan``, the data on the device), timed after a first call that compiles it, best of
``--repeat``. d3rlpy's is ``bench/d3rlpy_reference.py --algo NAME`` in the given interpreter
(torch on one thread, d3rlpy's reproduction settings from ``bench/d3rlpy_offline.py``): its
``fit`` of n + 500 steps less its fit of 500, over n, which includes d3rlpy's minibatch sampling
as bail's includes its own. The child inherits this process's cores, so ``taskset`` pins both.
Prints a line per algorithm; without ``--d3rlpy-python`` only bail's figures.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

from bail.cli import Parser

HERE = Path(__file__).resolve().parent


def bail_update_seconds(name: str, prepared: tuple, updates: int, repeat: int) -> float:
    """Seconds per update of the registered algorithm ``name``'s program on the batch
    (``prepared``: :func:`bail.data.prepare_batch`'s batch, env id and action bounds)."""
    import jax

    from bail.algos.registry import algorithm

    spec = algorithm(name)
    batch, _, low, high = prepared
    program = spec.program(spec.defaults(), batch, low, high, None)
    run = jax.jit(program.run, static_argnames="n")
    state, key = program.init(jax.random.key(0)), jax.random.key(1)
    state, _ = run(state, key, *program.data, n=updates)  # compiles
    jax.block_until_ready(state)
    best = float("inf")
    for i in range(repeat):
        tic = time.perf_counter()
        state, _ = run(state, jax.random.fold_in(key, i), *program.data, n=updates)
        jax.block_until_ready(state)
        best = min(best, time.perf_counter() - tic)
    return best / updates


def d3rlpy_update_seconds(python: str, name: str, dataset: str, updates: int) -> dict:
    """d3rlpy's figure for ``name``, as bench/d3rlpy_reference.py prints it."""
    out = subprocess.run([python, str(HERE / "d3rlpy_reference.py"), "--algo", name, "--dataset", dataset,
                          "--updates", str(updates)], capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"peer_speed: d3rlpy's {name} failed: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = Parser(prog="peer_speed", description=__doc__.splitlines()[0])
    p.add_argument("--d3rlpy-python", help="interpreter with d3rlpy installed (default: bail's figures only)")
    p.add_argument("--dataset", help="batch file (default: the shipped batch)")
    p.add_argument("--algos", nargs="+", default=["td3bc", "iql"], choices=["td3bc", "iql"])
    p.add_argument("--updates", type=int, default=2000, help="updates per timed stretch")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()
    from bail.data import prepare_batch, shipped_batch_path
    from bail.errors import BailError
    from bail.host import cores

    dataset = args.dataset or str(shipped_batch_path())
    try:
        prepared = prepare_batch(dataset, None)
    except BailError as e:
        p.error(str(e))  # before any timing
    print(f"{Path(dataset).name}, {cores()} core(s), {args.updates} updates a stretch")
    for name in args.algos:
        ours = bail_update_seconds(name, prepared, args.updates, args.repeat)
        line = f"{name:>6}: bail {ours * 1e3:.2f} ms an update"
        if args.d3rlpy_python:
            theirs = d3rlpy_update_seconds(args.d3rlpy_python, name, dataset, args.updates)
            line += (f", d3rlpy {theirs['d3rlpy']} {theirs['update_s'] * 1e3:.2f} ms "
                     f"({theirs['update_s'] / ours:.2f}× bail's)")
        print(line, flush=True)


if __name__ == "__main__":
    main()
