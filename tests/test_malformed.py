"""A generated corpus of malformed and edge-case batches, each through the API and the CLI.

Malformed files must give a DatasetError/EnvError naming the file (API) and one stderr line with
exit status 2 and no run output (CLI). Unusual but valid files must train.
"""

import h5py
import numpy as np
import pytest
from conftest import hopper_like_batch

from bail.cli import main
from bail.data import load_batch, save_batch
from bail.errors import BailError

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")
TINY = ["--updates", "10", "--eval-every", "10", "--episodes", "1", "--quiet"]


def arrays(m=400):
    b = hopper_like_batch(m=m)
    return {k: getattr(b, k) for k in KEYS}


def write_h5(path, data):
    with h5py.File(path, "w") as f:
        for k, v in data.items():
            f[k] = v


def malformed_corpus(root):
    """name -> path of a file that must be refused."""
    corpus = {}

    def add(name, data, fmt="npz"):
        path = root / f"{name}.{fmt}"
        if fmt == "npz":
            np.savez(path, **data)
        else:
            write_h5(path, data)
        corpus[name] = path

    good = arrays()
    for fmt in ("npz", "h5"):
        for key in ("observations", "actions", "rewards"):
            add(f"missing-{key}-{fmt}", {k: v for k, v in good.items() if k != key}, fmt)
        for key in KEYS:
            add(f"short-{key}-{fmt}", {**good, key: good[key][:-3]}, fmt)
            add(f"string-{key}-{fmt}", {**good, key: good[key].astype(str).astype("S")}, fmt)
        for key in ("observations", "actions", "rewards", "next_observations"):
            for bad in (np.nan, np.inf, -np.inf):
                arr = good[key].astype(np.float32).copy()
                arr.flat[7] = bad
                add(f"{bad}-{key}-{fmt}", {**good, key: arr}, fmt)
        add(f"rank-obs-3d-{fmt}", {**good, "observations": good["observations"][:, :, None]}, fmt)
        add(f"rank-rewards-2d-{fmt}", {**good, "rewards": good["rewards"][:, None]}, fmt)
        add(f"rank-actions-1d-{fmt}", {**good, "actions": good["actions"][:, 0]}, fmt)
        add(f"empty-{fmt}", {k: v[:0] for k, v in good.items()}, fmt)
        add(f"flags-not-boolean-{fmt}", {**good, "terminals": np.full(400, 0.5)}, fmt)
        add(f"obs-dim-vs-env-{fmt}", {**good, "observations": good["observations"][:, :8],
                                      "next_observations": good["next_observations"][:, :8]}, fmt)
        add(f"act-dim-vs-env-{fmt}", {**good, "actions": np.zeros((400, 6), np.float32)}, fmt)
        add(f"actions-out-of-bounds-{fmt}", {**good, "actions": good["actions"] * 3}, fmt)
    for key in KEYS:
        add(f"object-{key}-npz", {**good, key: np.array([None] * 400, dtype=object)})
    # files that are not (or no longer) valid containers
    save_batch(hopper_like_batch(m=400), root / "ok.h5")
    raw = (root / "ok.h5").read_bytes()
    for name, content in {"truncated.h5": raw[: len(raw) // 2], "corrupt.h5": raw[:4096] + bytes(4096) + raw[8192:],
                          "empty-file.h5": b"", "garbage.h5": np.random.default_rng(0).bytes(5000),
                          "empty-file.npz": b"", "garbage.npz": b"PK\x03\x04" + bytes(100)}.items():
        (root / name).write_bytes(content)
        corpus[name] = root / name
    corpus["missing-path"] = root / "does-not-exist.h5"
    corpus["unknown-extension"] = root / "batch.csv"
    (root / "batch.csv").write_text("a,b\n1,2\n")
    corpus["no-such-minari-id"] = "minari:bail/does-not-exist-v0"
    return corpus


def valid_corpus(root):
    """name -> path of an unusual file that must load and train."""
    good, corpus = arrays(), {}

    def add(name, data):
        corpus[name] = root / f"{name}.h5"
        write_h5(corpus[name], data)

    add("int-rewards", {**good, "rewards": np.round(good["rewards"] * 10).astype(np.int64)})
    add("float64-everything", {k: v.astype(np.float64) for k, v in good.items()})
    add("extra-keys", {**good, "infos/qpos": np.zeros((400, 6)), "metadata": np.zeros(3)})
    add("no-episode-flags", {k: v for k, v in good.items() if k not in ("terminals", "timeouts")})
    add("no-next-observations", {k: v for k, v in good.items() if k != "next_observations"})
    add("all-terminal", {**good, "terminals": np.ones(400, bool), "timeouts": np.zeros(400, bool)})
    add("two-transitions", {k: v[:2] for k, v in good.items()})
    return corpus


def test_malformed_corpus(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    corpus = malformed_corpus(tmp_path)
    handled = 0
    for name, path in corpus.items():
        # Python API: env-independent problems fail at load, env mismatches at validation
        try:
            from bail.data import prepare_batch
            prepare_batch(str(path), "Hopper-v5")
            raise AssertionError(f"{name}: accepted")
        except BailError as e:
            assert str(path).split("/")[-1].replace("minari:", "") in str(e), (name, str(e))
        out = tmp_path / f"run-{name}"
        rc = main(["train", "--dataset", str(path), "--env", "Hopper-v5", "--out", str(out), *TINY])
        err = capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (name, err)
        assert not (out / "config.json").exists(), name
        handled += 1
    print(f"\nmalformed inputs tried: {len(corpus)}, handled cleanly: {handled}")
    assert handled == len(corpus) > 80


def test_valid_edge_cases_train(tmp_path, capsys):
    corpus = valid_corpus(tmp_path)
    for name, path in corpus.items():
        batch = load_batch(path)
        assert batch.observations.dtype == np.float32 and batch.terminals.dtype == bool, name
        rc = main(["train", "--dataset", str(path), "--env", "Hopper-v5", "--algo", "bc", "--bc.batch-size", "2",
                   "--out", str(tmp_path / f"run-{name}"), *TINY])  # a minibatch the two-transition batch fills
        assert rc == 0, (name, capsys.readouterr().err)
    print(f"\nvalid edge cases trained: {len(corpus)}")


def test_one_transition_is_a_clean_error(tmp_path, capsys):
    path = tmp_path / "one.h5"
    write_h5(path, {k: v[:1] for k, v in arrays().items()})
    assert len(load_batch(path)) == 1
    assert main(["train", "--dataset", str(path), "--env", "Hopper-v5", "--out", str(tmp_path / "r"), *TINY]) == 2
    assert "1 of the batch's 1 pairs, fewer than a minibatch of 100" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("damage", ["missing", "tampered", "wrong-shapes"])
def test_damaged_checkpoint(tmp_path, tiny_h5, capsys, damage):
    run = tmp_path / "run"
    assert main(["train", "--dataset", str(tiny_h5), "--out", str(run), "--algo", "bc", *TINY]) == 0
    ckpt = run / "policy.safetensors"
    if damage == "missing":
        ckpt.unlink()
    elif damage == "tampered":
        data = bytearray(ckpt.read_bytes())
        data[20:60] = b"x" * 40
        ckpt.write_bytes(bytes(data))
    else:
        from bail.nets import load_tensors, save_tensors
        tensors, meta = load_tensors(ckpt)
        tensors["policy/1/w"] = tensors["policy/1/w"][:10]
        save_tensors(ckpt, tensors, meta)
    capsys.readouterr()
    assert main(["evaluate", "--policy", str(run), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    # a missing policy is an unfinished run: the message says how to finish it
    assert len(err.strip().splitlines()) == 1 and ("policy.safetensors" in err or "bail train --resume" in err)
