"""Same seed, same result; different seed, different result (train and collect, on CPU). Every
registered algorithm's same-seed-same-bits is in tests/test_algorithms.py."""

import numpy as np
from conftest import small_agents

from bail.cli import main
from bail.collect import CollectConfig, collect
from bail.nets import load_tensors

FAST = ["--algo", "bc", "--updates", "200", "--eval-every", "100", "--episodes", "2", "--quiet", "--bc.hidden", "32"]


def test_train_same_seed_same_bits_another_seed_other_bits(tiny_h5, tmp_path, capsys):
    for name, seed in (("a", "1"), ("b", "1"), ("c", "2")):
        assert main(["train", "--dataset", str(tiny_h5), "--seed", seed, "--out", str(tmp_path / name), *FAST]) == 0
    a, b, c = ((tmp_path / n / "metrics.csv").read_text() for n in "abc")
    assert a == b
    assert a != c
    pa, pb, pc = (load_tensors(tmp_path / n / "policy.safetensors")[0] for n in "abc")
    assert all(np.array_equal(pa[k], pb[k]) for k in pa)
    assert not all(np.array_equal(pa[k], pc[k]) for k in pa)


def test_collect_same_seed_same_buffer():
    cfg = dict(steps=400, start_steps=300, eval_every=400, eval_episodes=1)  # 400 agent updates, 100 steps of its policy
    with small_agents():
        a, b = (collect(CollectConfig(seed=5, **cfg), progress=False) for _ in range(2))
        c = collect(CollectConfig(seed=6, **cfg), progress=False)
    for key in ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert not np.array_equal(a.observations, c.observations)
    assert a.attrs == b.attrs


def test_the_same_tensors_and_metadata_give_the_same_file_bytes(tmp_path):
    # safetensors writes its metadata in a HashMap's changing order (safetensors#584); ours are sorted
    from bail.nets import save_tensors
    tensors = {"w": np.arange(6, dtype=np.float32).reshape(2, 3), "n": np.array([3])}
    metadata = {f"key{i}": f"value {i} é" for i in range(16)}
    files = set()
    for i in range(12):
        save_tensors(tmp_path / f"{i}.safetensors", tensors, metadata)
        files.add((tmp_path / f"{i}.safetensors").read_bytes())
    assert len(files) == 1
    back, meta = load_tensors(tmp_path / "0.safetensors")
    assert meta == metadata and list(meta) == sorted(metadata)
    assert all(np.array_equal(back[k], tensors[k]) for k in tensors)
