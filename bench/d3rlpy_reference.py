"""d3rlpy's seconds per update: its BC (400×300, batch 100, Adam 1e-3) on random data of the
shipped batch's shape, or its TD3+BC or IQL (d3rlpy's reproduction settings, as in
bench/d3rlpy_offline.py) on a batch file.

    python bench/d3rlpy_reference.py [--algo bc|td3bc|iql] [--dataset B.h5] [--updates N]

Prints one JSON line: {"d3rlpy": version, "algo": name, "update_s": seconds}, the fit of N + 500
steps less the fit of 500, over N, with torch on one thread. Needs d3rlpy in its own virtual
environment (`pip install torch==2.13.0 d3rlpy "gymnasium[mujoco]" h5py`); it is not a dependency
of bail.
"""

import json
import time
from pathlib import Path

import d3rlpy
import numpy as np
from d3rlpy.logging import NoopAdapterFactory
from d3rlpy_offline import Parser, load, make, positive


def random_bc(m=100_000):
    """d3rlpy's BC with bail's BC network, and random data of the shipped batch's shape."""
    rng = np.random.default_rng(0)
    terminals = np.zeros(m)
    terminals[999::1000] = 1
    dataset = d3rlpy.dataset.MDPDataset(rng.normal(size=(m, 11)).astype(np.float32),
                                        rng.uniform(-1, 1, (m, 3)).astype(np.float32),
                                        rng.normal(size=m).astype(np.float32), terminals)
    bc = d3rlpy.algos.BCConfig(batch_size=100, learning_rate=1e-3,
                               encoder_factory=d3rlpy.models.VectorEncoderFactory(hidden_units=[400, 300])
                               ).create(device="cpu")
    return bc, dataset


def main():
    p = Parser(description=__doc__.splitlines()[0])
    p.add_argument("--algo", choices=["bc", "td3bc", "iql"], default="bc")
    p.add_argument("--dataset", type=Path, help="batch file (td3bc and iql)")
    p.add_argument("--updates", type=positive, default=3000)
    args = p.parse_args()
    if args.algo == "bc":
        model, dataset = random_bc()
    elif args.dataset is None:
        p.error(f"--algo {args.algo} needs --dataset")
    else:
        model, dataset = make(args.algo, args.updates + 500), load(args.dataset)

    def fit(steps):
        t = time.perf_counter()
        model.fit(dataset, n_steps=steps, n_steps_per_epoch=steps, show_progress=False,
                  logger_adapter=NoopAdapterFactory(), save_interval=10**9)
        return time.perf_counter() - t

    fit(200)  # build the networks and warm up
    seconds = (fit(args.updates + 500) - fit(500)) / args.updates
    print(json.dumps({"d3rlpy": d3rlpy.__version__, "algo": args.algo, "update_s": seconds}))


if __name__ == "__main__":
    main()
