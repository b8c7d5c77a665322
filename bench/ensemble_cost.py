"""Cost of an envelope ensemble: N = 5 vmapped envelopes against N = 1.

    python bench/ensemble_cost.py [--m 200000] [--updates 4000]

Fits on a synthetic Hopper-shaped batch with a fixed budget (no early stop) and prints the wall
seconds per update of each, after a compiling fit, and their ratio. Only meaningful on an
otherwise idle machine.
"""

from __future__ import annotations

import time

import numpy as np

from bail.cli import Parser
from bail.envelope import fit_envelope


def main():
    p = Parser(prog="ensemble_cost")
    p.add_argument("--m", type=int, default=200_000)
    p.add_argument("--updates", type=int, default=4_000)
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 5])
    args = p.parse_args()
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(args.m, 11)).astype(np.float32)
    G = 100 + 50 * np.tanh(obs[:, 0]) - np.abs(rng.normal(0, 20, args.m))
    kw = dict(max_updates=args.updates, patience_updates=10 * args.updates, clip=False)
    seconds = {}
    for n in args.sizes:
        fit_envelope(obs, G, ensemble=n, **dict(kw, max_updates=min(args.updates, 1600)))  # compile
        tic = time.perf_counter()
        env = fit_envelope(obs, G, ensemble=n, **kw)
        seconds[n] = time.perf_counter() - tic
        done = (env.members[0] if n > 1 else env).history[-1]["updates"]
        print(f"N = {n}: {seconds[n]:.1f} s for {done} updates ({1e3 * seconds[n] / done:.2f} ms an update, "
              f"fit and values included)", flush=True)
    if 1 in seconds:
        for n in seconds:
            print(f"N = {n} / N = 1: {seconds[n] / seconds[1]:.2f}×")


if __name__ == "__main__":
    main()
