"""d3rlpy's BC (400×300, batch 100, Adam 1e-3) on the same-shaped data: seconds per update.

Prints one JSON line. Needs d3rlpy in its own virtual environment (`pip install torch==2.13.0
d3rlpy`); it is not a dependency of bail.
"""

import json
import time

import d3rlpy
import numpy as np
from d3rlpy.logging import NoopAdapterFactory


def main(n=3000):
    rng = np.random.default_rng(0)
    m = 100_000
    terminals = np.zeros(m)
    terminals[999::1000] = 1
    dataset = d3rlpy.dataset.MDPDataset(rng.normal(size=(m, 11)).astype(np.float32),
                                        rng.uniform(-1, 1, (m, 3)).astype(np.float32),
                                        rng.normal(size=m).astype(np.float32), terminals)
    bc = d3rlpy.algos.BCConfig(batch_size=100, learning_rate=1e-3,
                               encoder_factory=d3rlpy.models.VectorEncoderFactory(hidden_units=[400, 300])
                               ).create(device="cpu")

    def fit(steps):
        t = time.perf_counter()
        bc.fit(dataset, n_steps=steps, n_steps_per_epoch=steps, show_progress=False,
               logger_adapter=NoopAdapterFactory(), save_interval=10**9)
        return time.perf_counter() - t

    fit(200)  # build the networks and warm up
    print(json.dumps({"d3rlpy": d3rlpy.__version__, "bc_update_s": (fit(n + 500) - fit(500)) / n}))


if __name__ == "__main__":
    main()
