import numpy as np
import pytest

from bail.data import Batch, save_batch


def hopper_like_batch(m=3000, seed=0, episode=500) -> Batch:
    """A small random batch with Hopper-v5's shapes (11-dim observations, 3-dim actions)."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(m + 1, 11)).astype(np.float32)
    return Batch(obs[:-1], rng.uniform(-1, 1, (m, 3)).astype(np.float32),
                 rng.normal(size=m).astype(np.float32), obs[1:], np.zeros(m, bool),
                 np.arange(m) % episode == episode - 1, {"env_id": "Hopper-v5"})


@pytest.fixture
def tiny_h5(tmp_path):
    path = tmp_path / "tiny.h5"
    save_batch(hopper_like_batch(), path)
    return path
