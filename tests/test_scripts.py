"""The analysis scripts under experiments/ and bench/ that run on bail's own files."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from bail.data import Batch, save_batch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
from selection_origin import quarter_shares  # noqa: E402


def test_quarter_shares_by_hand():
    # 8 rows, quarters of 2: selected rows 0, 2, 3, 7 → 1, 2, 0, 1 of the 4 selected
    mask = np.array([1, 0, 1, 1, 0, 0, 0, 1], bool)
    assert quarter_shares(mask) == [0.25, 0.5, 0.0, 0.25]


def test_selection_origin_finds_the_best_episode_in_the_last_quarter(tmp_path):
    # four 750-step episodes, one per quarter, ending in terminals (no augmentation); episode e
    # earns 1000^e per step, so every return of the last dwarfs every return of the others
    # (≥ 1e9 against ≤ 1e6 / (1 − 0.99) = 1e8): Highest returns keeps exactly the last quarter
    m, rng = 3000, np.random.default_rng(0)
    obs = rng.normal(size=(m + 1, 11)).astype(np.float32)
    ends = np.arange(m) % 750 == 749
    rewards = (1000.0 ** (np.arange(m) // 750)).astype(np.float32)
    batch = Batch(obs[:-1], rng.uniform(-1, 1, (m, 3)).astype(np.float32), rewards, obs[1:], ends,
                  np.zeros(m, bool), {"env_id": "Hopper-v5"})
    save_batch(batch, tmp_path / "steps.h5")
    out = tmp_path / "origin.md"
    subprocess.run([sys.executable, ROOT / "experiments/selection_origin.py", tmp_path / "steps.h5",
                    "--rules", "highest", "--out", out], check=True, capture_output=True)
    row = [line for line in out.read_text().splitlines() if "| highest |" in line]
    assert row == ["| steps | highest | – | – | 25.0 % | 0.0 % | 0.0 % | 0.0 % | 100.0 % |"]


def test_selection_origin_refuses_a_bad_batch_in_one_line(tmp_path):
    (tmp_path / "bad.h5").write_text("not hdf5")
    for path in (tmp_path / "missing.h5", tmp_path / "bad.h5"):
        r = subprocess.run([sys.executable, ROOT / "experiments/selection_origin.py", path],
                           capture_output=True, text=True)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("selection_origin: ")
