"""Several seeds of one configuration as one vmapped program: milliseconds per update per seed.

    python bench/seeds.py                                   # the shipped batch; bc bail td3bc iql bcq
    python bench/seeds.py --dataset B.h5 --updates 20 --sizes 1 2 --algos bc

For each algorithm, its training program at its default settings is vmapped over N seeds' states
and keys (``jax.vmap`` of ``Program.init`` and ``Program.run``, the data shared), compiled by a
first stretch, then one stretch of ``--updates`` updates is timed. bail's program is its
imitation step on a 25 % selection drawn at random (an update's cost does not depend on which
pairs it imitates; the envelope fit is not part of the loop). Prints the device and, per
algorithm and N, the milliseconds per update per seed and the speed-up per seed over the first N
(N = 1 by default).
"""

from __future__ import annotations

import time

import numpy as np

from bail.cli import Parser

ALGOS = ("bc", "bail", "td3bc", "iql", "bcq")


def program_of(name: str, batch):
    """The training program of algorithm ``name`` at its defaults on ``batch``."""
    from bail.algos.registry import algorithm
    from bail.selection.pipeline import Selection

    spec = algorithm(name)
    config = spec.defaults()
    selection = None
    if spec.select is not None:
        mask = np.zeros(len(batch), bool)
        mask[np.random.default_rng(0).permutation(len(batch))[: -(-len(batch) // 4)]] = True
        selection = Selection(mask, "random")
    return spec.program(config, batch, batch.actions.min(0), batch.actions.max(0), selection)


def ms_per_update_per_seed(program, seeds: int, updates: int) -> float:
    """Milliseconds per update and seed of one timed stretch of ``updates`` updates of ``seeds``
    vmapped seeds (after a first stretch that compiles)."""
    import jax
    import jax.numpy as jnp

    from bail.seeds import training_keys

    keys = [training_keys(s) for s in range(seeds)]
    state = jax.vmap(program.init)(jnp.stack([k[0] for k in keys]))
    run_keys = jnp.stack([k[1] for k in keys])
    run = jax.jit(jax.vmap(lambda st, k, *data: program.run(st, k, *data, n=updates),
                           in_axes=(0, 0, *(None for _ in program.data))))
    state, _ = run(state, run_keys, *program.data)
    jax.block_until_ready(state)
    tic = time.perf_counter()
    state, _ = run(state, run_keys, *program.data)
    jax.block_until_ready(state)
    return 1000 * (time.perf_counter() - tic) / updates / seeds


def main() -> None:
    p = Parser(prog="seeds", description=__doc__.splitlines()[0])
    p.add_argument("--dataset", help="batch file (default: the shipped batch)")
    p.add_argument("--updates", type=int, default=1000, help="updates in the timed stretch")
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 2, 4, 8, 16], help="numbers of seeds")
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    args = p.parse_args()
    import jax

    from bail.data import load_batch, shipped_batch_path
    from bail.host import cores

    batch = load_batch(args.dataset or shipped_batch_path())
    device = jax.devices()[0]
    print(f"device: {device.platform} ({device.device_kind}); {cores()} CPU cores; jax {jax.__version__}; "
          f"{len(batch)} transitions; {args.updates} updates timed")
    print("| algorithm | seeds | ms per update per seed | speed-up per seed |")
    print("|---|---|---|---|")
    for name in args.algos:
        program = program_of(name, batch)
        first = None
        for n in args.sizes:
            ms = ms_per_update_per_seed(program, n, args.updates)
            first = first or ms
            print(f"| {name} | {n} | {ms:.3f} | {first / ms:.2f}× |", flush=True)


if __name__ == "__main__":
    main()
