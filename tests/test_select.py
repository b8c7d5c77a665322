"""`bail select` end to end, and the envelope ensemble on the command line ."""

import json

import h5py
import numpy as np
import pytest
from conftest import closeness, hopper_like_batch, run_ok, run_user_error
from safetensors.numpy import load_file
from test_cli import FAST

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


def read_h5(path):
    with h5py.File(path, "r") as f:
        return {k: f[k][()] for k in f.keys()}, dict(f.attrs)


def test_select_then_bc_is_bail(tiny_h5, tmp_path, capsys, fast_envelope):
    sel = tmp_path / "sel.h5"
    out = run_ok(["select", *fast_envelope, "--dataset", str(tiny_h5), "--seed", "3", "--out", str(sel), "--quiet"], capsys)
    assert "selected 750 of the batch's 3000" in out
    arrays, attrs = read_h5(sel)
    assert set(arrays) == {*KEYS, "returns", "values", "index"}
    src = hopper_like_batch()  # the rows of tiny_h5
    idx = arrays["index"]
    assert len(idx) == 750 and np.all(np.diff(idx) > 0)  # the source's order
    for k in KEYS:
        np.testing.assert_array_equal(arrays[k], getattr(src, k)[idx])
    settings = json.loads(attrs["selection"])
    assert settings["algo"] == "bail" and settings["seed"] == 3 and settings["selected"] == 750
    assert attrs["env_id"] == "Hopper-v5"
    # eq. (4) from its definition: the 750 pairs closest to the clipped envelope, closeness by closeness
    from bail.envelope import fit_envelope
    from bail.selection.pipeline import SelectionConfig, batch_returns
    G = batch_returns(src, SelectionConfig())
    env = fit_envelope(src.observations, G, seed=3, hidden=(32, 32), max_updates=60, patience_updates=40,
                       val_every=20)  # as fast_envelope's options
    Vc = np.minimum(env.fitted_values, env.clip)
    score = [closeness(g, v) for g, v in zip(G, Vc)]
    assert idx.tolist() == sorted(sorted(range(len(G)), key=lambda i: -score[i])[:750])
    np.testing.assert_array_equal(arrays["values"], Vc[idx])
    np.testing.assert_array_equal(arrays["returns"], G[idx])
    assert settings["clip"] == env.clip
    # bail info says what the file is: the selection and its source, not 750 one-step episodes
    info = run_ok(["info", str(sel)], capsys)
    assert (f"selection:        750 of the 3000 pairs of {tiny_h5}, by bail select --algo bail (rule border, "
            f"seed 3, C = {env.clip:.1f})") in info
    assert "ending without a flag" not in info and "episodes:         none: the rows are selected pairs" in info
    # BC on the file gives BAIL's policy on the source, bit for bit
    run_ok(["train", "--dataset", str(sel), "--algo", "bc", "--seed", "3", "--out", str(tmp_path / "bc"), *FAST], capsys)
    run_ok(["train", *fast_envelope, "--dataset", str(tiny_h5), "--algo", "bail", "--seed", "3", "--out", str(tmp_path / "bail"),
            *FAST], capsys)
    a, b = load_file(tmp_path / "bc" / "policy.safetensors"), load_file(tmp_path / "bail" / "policy.safetensors")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert (tmp_path / "bc" / "metrics.csv").read_text() == (tmp_path / "bail" / "metrics.csv").read_text()


@pytest.mark.parametrize("algo, expected", [
    ("highest", lambda G: sorted(sorted(range(len(G)), key=lambda i: -G[i])[:750])),  # top ⌈0.25·3000⌉ by G
    ("recent", lambda G: list(range(2250, 3000)))])
def test_select_naive_rules(tiny_h5, tmp_path, capsys, algo, expected):
    sel = tmp_path / "sel.h5"
    run_ok(["select", "--dataset", str(tiny_h5), "--algo", algo, "--out", str(sel), "--quiet"], capsys)
    arrays, _ = read_h5(sel)
    assert "values" not in arrays and "weights" not in arrays
    from bail.selection.pipeline import SelectionConfig, batch_returns
    G = batch_returns(hopper_like_batch(), SelectionConfig())
    np.testing.assert_array_equal(arrays["returns"], G[arrays["index"]])
    assert arrays["index"].tolist() == expected(G.tolist())


def test_select_weighted_and_minari(tiny_h5, tmp_path, capsys, monkeypatch, fast_envelope):
    sel = tmp_path / "w.h5"
    run_ok(["select", *fast_envelope, "--dataset", str(tiny_h5), "--algo", "bail-weighted", "--weight-fraction", "0.3",
            "--out", str(sel), "--quiet"], capsys)
    arrays, attrs = read_h5(sel)
    w = arrays["weights"]
    assert np.all(w > 0) and w.sum() == pytest.approx(1.0)
    settings = json.loads(attrs["selection"])
    assert settings["effective_fraction"] == pytest.approx(0.3, rel=1e-6)
    # Kish's effective size of the stored weights, by hand, as a fraction of the source batch
    assert w.sum() ** 2 / (w ** 2).sum() / 3000 == pytest.approx(0.3, rel=1e-6)
    with pytest.warns(UserWarning, match="trains on them without their weights"):
        run_ok(["train", "--dataset", str(sel), "--algo", "bc", "--out", str(tmp_path / "wbc"), *FAST], capsys)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    run_ok(["select", *fast_envelope, "--dataset", str(tiny_h5), "--algo", "bail-weighted", "--weight-fraction", "0.3",
            "--minari", "test/sel-v0", "--quiet"], capsys)
    from bail.data import load_batch
    back = load_batch("minari:test/sel-v0")
    for k in ("observations", "actions", "rewards"):
        np.testing.assert_array_equal(getattr(back, k), arrays[k])
    import minari
    infos = [ep.infos for ep in minari.load_dataset("test/sel-v0").iterate_episodes()]
    np.testing.assert_array_equal(np.concatenate([i["index"][:-1] for i in infos]), arrays["index"])
    np.testing.assert_allclose(np.concatenate([i["weights"][:-1] for i in infos]), w)
    run_ok(["train", "--dataset", "minari:test/sel-v0", "--algo", "bc", "--out", str(tmp_path / "m"), *FAST], capsys)


def test_ensemble_on_the_command_line(tiny_h5, tmp_path, capsys, fast_envelope):
    out = run_ok(["envelope", *fast_envelope, "--dataset", str(tiny_h5), "--out", str(tmp_path / "e.png"), "--quiet",
                  "--ensemble", "3", "--ensemble-rule", "best"], capsys)
    assert "ensemble of 3 envelopes combined by best" in out and "member 2:" in out and "tightness" in out
    run_ok(["train", *fast_envelope, "--dataset", str(tiny_h5), "--ensemble", "2", "--ensemble-rule", "min",
            "--out", str(tmp_path / "r"), *FAST], capsys)
    env = json.loads((tmp_path / "r" / "envelope.json").read_text())
    assert env["ensemble"] == 2 and env["ensemble_rule"] == "min" and len(env["members"]) == 2
    assert 0 <= env["fraction_at_or_below"] <= 1 and "mean_gap" in env
    run_ok(["select", *fast_envelope, "--dataset", str(tiny_h5), "--ensemble", "2", "--out", str(tmp_path / "s.h5"), "--quiet"],
           capsys)
    assert json.loads(read_h5(tmp_path / "s.h5")[1]["selection"])["config"]["envelope"]["ensemble"] == 2


@pytest.mark.parametrize("bad", [
    ["--ensemble", "0"], ["--ensemble", "-1"], ["--ensemble-rule", "median"], ["--weight-beta", "0"],
    ["--weight-beta", "-2"], ["--weight-fraction", "0"], ["--algo", "bcq"], ["--fraction", "0"],
    ["--minari", "x/y-v0"],  # --out and --minari together
])
def test_select_bad_values_exit_2(tiny_h5, tmp_path, capsys, bad):
    run_user_error(["select", "--dataset", str(tiny_h5), "--out", str(tmp_path / "s.h5"), *bad], capsys)


def test_select_bad_output_exit_2(tiny_h5, tmp_path, capsys):
    run_user_error(["select", "--dataset", str(tiny_h5), "--algo", "recent"], capsys)  # neither --out nor --minari
    run_user_error(["select", "--dataset", str(tiny_h5), "--algo", "recent", "--out", str(tmp_path / "s.txt")],
                   capsys)
    for bad in (["--ensemble", "0"], ["--ensemble-rule", "x"]):
        run_user_error(["envelope", "--dataset", str(tiny_h5), *bad], capsys)
        run_user_error(["train", "--dataset", str(tiny_h5), *bad], capsys)
