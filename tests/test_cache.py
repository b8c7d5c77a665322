"""The envelope cache (bail.cache): a re-run or a sibling cell reuses the fit of
the same batch, returns, settings and seed, and gets the bits of a run that fitted it."""

import warnings

import numpy as np
import pytest

from bail.cli import main
from bail.nets import load_tensors

ARGS = ["--algo", "bail", "--updates", "40", "--eval-every", "20", "--episodes", "1", "--bc.hidden", "16",
        "--selection.envelope.hidden", "16", "--selection.envelope.max-updates", "120",
        "--selection.envelope.val-every", "20"]
SAME = ("metrics.csv", "policy.safetensors", "state.safetensors")


def same_run(a, b):
    """The same metrics, policy, state and selected pairs (selection.safetensors also stores the
    seconds the run had spent, which differ)."""
    for name in SAME:
        assert (a / name).read_bytes() == (b / name).read_bytes(), (a, name)
    (sa, ma), (sb, mb) = (load_tensors(d / "selection.safetensors") for d in (a, b))
    assert sa.keys() == sb.keys() and all(np.array_equal(sa[k], sb[k]) for k in sa)
    assert ma["input_sha256"] == mb["input_sha256"]


def train(tiny_h5, out, capsys, *extra):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tiny batch's envelope warning
        assert main(["train", "--dataset", str(tiny_h5), "--out", str(out), *ARGS, *extra]) == 0
    return capsys.readouterr().out


def test_a_second_run_reuses_the_fit_and_gets_the_same_bits(tiny_h5, tmp_path, capsys, monkeypatch):
    store = tmp_path / "cache"
    monkeypatch.setenv("BAIL_CACHE", "off")
    train(tiny_h5, tmp_path / "fitted", capsys)
    assert not store.exists()
    monkeypatch.setenv("BAIL_CACHE", str(store))
    first = train(tiny_h5, tmp_path / "first", capsys)
    second = train(tiny_h5, tmp_path / "second", capsys)
    assert "reusing the fit" not in first and "reusing the fit" in second
    entries = list((store / "envelope").iterdir())
    assert len(entries) == 1
    same_run(tmp_path / "first", tmp_path / "fitted")
    same_run(tmp_path / "second", tmp_path / "fitted")
    # no clipping, another fraction, another selecting rule: the same fit, computed once
    monkeypatch.setenv("BAIL_CACHE", "off")
    train(tiny_h5, tmp_path / "no-clip-fitted", capsys, "--no-clip", "--selection.fraction", "0.3")
    monkeypatch.setenv("BAIL_CACHE", str(store))
    out = train(tiny_h5, tmp_path / "no-clip", capsys, "--no-clip", "--selection.fraction", "0.3")
    assert "reusing the fit" in out and len(list((store / "envelope").iterdir())) == 1
    same_run(tmp_path / "no-clip", tmp_path / "no-clip-fitted")
    # another seed or another fit setting is another fit
    train(tiny_h5, tmp_path / "seed1", capsys, "--seed", "1")
    train(tiny_h5, tmp_path / "k", capsys, "--selection.envelope.K", "100")
    assert len(list((store / "envelope").iterdir())) == 3


def test_a_damaged_or_unwritable_cache_only_warns(tiny_h5, tmp_path, capsys, monkeypatch):
    store = tmp_path / "cache"
    monkeypatch.setenv("BAIL_CACHE", str(store))
    train(tiny_h5, tmp_path / "a", capsys)
    entry, = (store / "envelope").iterdir()
    entry.write_bytes(b"not a safetensors file")
    with pytest.warns(UserWarning, match="unreadable cache entry"):
        assert main(["train", "--dataset", str(tiny_h5), "--out", str(tmp_path / "b"), *ARGS]) == 0
    assert "reusing the fit" not in capsys.readouterr().out
    same_run(tmp_path / "a", tmp_path / "b")
    blocked = tmp_path / "file"
    blocked.write_text("")
    monkeypatch.setenv("BAIL_CACHE", str(blocked / "cache"))  # under a file: cannot be made
    with pytest.warns(UserWarning, match="could not keep"):
        assert main(["train", "--dataset", str(tiny_h5), "--out", str(tmp_path / "c"), *ARGS]) == 0
    assert (tmp_path / "c" / "policy.safetensors").read_bytes() == (tmp_path / "a" / "policy.safetensors").read_bytes()
