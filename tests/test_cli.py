"""The bail command end to end on tiny data, and its answer to bad input."""

import csv
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import hopper_like_batch, run_ok, run_user_error, small
from safetensors import safe_open

import bail.selection.pipeline
import bail.train
from bail.cli import main
from bail.nets import Policy

FAST = ["--updates", "200", "--eval-every", "100", "--episodes", "2", "--quiet"]
FIT = ["--selection.envelope.max-updates", "400", "--selection.envelope.hidden", "32", "32"]  # a small, short envelope
BC = ["--bc.hidden", "32", "32"]


def test_train_evaluate_envelope(tiny_h5, tmp_path, capsys):
    run = tmp_path / "run"
    out = run_ok(["train", "--dataset", str(tiny_h5), "--out", str(run), *FAST, *FIT, *BC], capsys)
    assert "final evaluation after 200 updates" in out
    assert "selected 750 " in out
    for name in ("config.json", "metrics.csv", "timings.csv", "policy.safetensors", "envelope.json", "envelope.png"):
        assert (run / name).is_file(), name
    assert len((run / "metrics.csv").read_text().splitlines()) == 3
    assert "Hopper-v5: return" in run_ok(["evaluate", "--policy", str(run), "--episodes", "2"], capsys)
    out = run_ok(["envelope", "--dataset", str(tiny_h5), "--out", str(tmp_path / "e.png"), "--quiet", *FIT], capsys)
    assert "fraction of points above the envelope (G > V)" in out and "clipping value C" in out
    assert (tmp_path / "e.png").stat().st_size > 10_000


def test_export_then_train_from_minari(tiny_h5, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    run_ok(["export", "--dataset", str(tiny_h5), "--minari", "test/tiny-v0"], capsys)
    out = run_ok(["train", "--dataset", "minari:test/tiny-v0", "--algo", "bc", "--out", str(tmp_path / "m"),
                  "--updates", "20", "--eval-every", "20", "--episodes", "1", "--quiet"], capsys)
    assert "final evaluation" in out
    run_user_error(["export", "--dataset", str(tiny_h5), "--minari", "test/tiny-v0"], capsys)  # exists
    run_user_error(["train", "--dataset", "minari:test/none-v0"], capsys)


def brute_force_concat_returns(rewards, gamma=0.99, horizon=1000):
    """Eq. (1) with §4.1's augmentation on a buffer without terminals: the following episodes are
    concatenated and the sum runs on for H terms (H = 1000, docs/design.md §4.2), or to the buffer's end."""
    G = np.zeros(len(rewards))
    for i in range(len(rewards)):
        r = rewards[i:i + horizon].astype(np.float64)
        G[i] = r @ gamma ** np.arange(len(r))
    return G


def training_data_digest(batch, mask):
    """SHA-256 of the rows a run trained on, observations then actions, as float32 bytes (what a
    run's state.safetensors records as data_sha256)."""
    h = hashlib.sha256()
    for a in (batch.observations[mask], batch.actions[mask]):
        h.update(np.ascontiguousarray(a, np.float32))
    return h.hexdigest()


@pytest.mark.parametrize("algo", ["bail-td", "highest", "recent"])
def test_other_algos_select_what_their_definitions_say(tiny_h5, tmp_path, capsys, monkeypatch, algo):
    selections = []

    def spy(*args, **kwargs):
        selections.append(real_select_pairs(*args, **kwargs))
        return selections[-1]

    real_select_pairs = bail.selection.pipeline.select_pairs
    monkeypatch.setattr(bail.selection.pipeline, "select_pairs", spy)
    run = tmp_path / algo
    options = FIT if algo == "bail-td" else ["--fraction", "0.2501"]  # eq. (5) keeps no fixed fraction
    out = run_ok(["train", "--dataset", str(tiny_h5), "--algo", algo, "--out", str(run), *options,
                  "--updates", "20", "--eval-every", "20", "--episodes", "1", "--quiet"], capsys)
    batch = hopper_like_batch()  # what tiny_h5 holds
    m = len(batch)
    assert m == 3000 and not batch.terminals.any()
    if algo == "recent":  # §5.1: the last ⌈p·m⌉ = ⌈0.2501 · 3000⌉ = 751 pairs of the buffer
        expected = np.arange(m) >= m - 751
    elif algo == "highest":  # §5.1: the 751 pairs with the highest returns G_i
        G = brute_force_concat_returns(batch.rewards)
        expected = np.zeros(m, bool)
        expected[np.argsort(-G)[:751]] = True
    else:  # eq. (5): r_i + γ V(s'_i)(1 − d_i) > x V(s_i), V = min(envelope, C) (appendix B.3);
        # where V ≤ 0, within (1 − x)|V| below V (bail.selection's reading of eq. 5 for V ≤ 0)
        (sel,) = selections
        env = sel.envelope
        assert env.clip == json.loads((run / "envelope.json").read_text())["clip"]
        v = np.minimum(env.values(batch.observations), env.clip)
        v_next = np.minimum(env.values(batch.next_observations), env.clip)
        lhs = batch.rewards.astype(np.float64) + 0.99 * v_next * (1 - batch.terminals)
        threshold = np.where(v > 0, 0.96 * v, v - 0.04 * np.abs(v))
        expected = lhs > threshold
        assert 0 < expected.sum() < m  # a selection that can go wrong either way
        near = np.abs(lhs - threshold) < 1e-9  # rounding may only flip points on the border
        assert np.all((sel.mask == expected) | near)
    n = int(expected.sum())
    assert f"selected {n} of the batch" in out
    rows = (run / "metrics.csv").read_text().splitlines()
    col = rows[0].split(",").index("selected")
    assert [int(row.split(",")[col]) for row in rows[1:]] == [n]
    with safe_open(run / "state.safetensors", "np") as f:  # the run trained on exactly these rows
        assert f.metadata()["data_sha256"] == training_data_digest(batch, expected)


def test_plain_d4rl_file_trains(tmp_path, capsys):
    """A file written by another tool: plain h5py, keys only, float flags, no attributes."""
    b = hopper_like_batch(m=1200)
    path = tmp_path / "d4rl.hdf5"
    with h5py.File(path, "w") as f:
        for key in ("observations", "actions", "rewards", "next_observations"):
            f[key] = getattr(b, key)
        f["terminals"] = b.terminals.astype(np.float32)
        f["timeouts"] = b.timeouts.astype(np.float32)
    out = run_ok(["train", "--dataset", str(path), "--out", str(tmp_path / "noenv"), *FAST, *FIT, *BC], capsys)
    assert "evaluation skipped" in out
    out = run_ok(["train", "--dataset", str(path), "--env", "Hopper-v5", "--out", str(tmp_path / "env"), *FAST, *FIT, *BC],
                 capsys)
    assert "final evaluation" in out


def malformed_files(tmp_path):
    """(name, path) pairs of broken datasets."""
    good = hopper_like_batch(m=600)
    arrays = {k: getattr(good, k) for k in ("observations", "actions", "rewards", "next_observations",
                                            "terminals", "timeouts")}
    cases = {}

    def npz(name, **changes):
        path = tmp_path / f"{name}.npz"
        data = {**arrays, **changes}
        np.savez(path, **{k: v for k, v in data.items() if v is not None})
        cases[name] = path

    npz("missing_key", actions=None)
    npz("length_mismatch", rewards=arrays["rewards"][:-1])
    nan = arrays["observations"].copy(); nan[5, 2] = np.nan
    npz("nan", observations=nan)
    npz("object_array", rewards=np.array([{"a": 1}] * 600, dtype=object))
    npz("wrong_obs_dim", observations=arrays["observations"][:, :5], next_observations=arrays["next_observations"][:, :5])
    (tmp_path / "empty.h5").write_bytes(b"")
    cases["empty_file"] = tmp_path / "empty.h5"
    cases["missing_path"] = tmp_path / "nope.h5"
    return cases


def test_malformed_datasets_exit_2(tmp_path, capsys):
    cases = malformed_files(tmp_path)
    for name, path in cases.items():
        for argv in (["train", "--dataset", str(path), "--env", "Hopper-v5", "--out", str(tmp_path / f"run-{name}"), *FAST],
                     ["envelope", "--dataset", str(path), "--env", "Hopper-v5", "--out", str(tmp_path / f"{name}.png"), "--quiet"]):
            err = run_user_error(argv, capsys)
            assert path.name in err, (name, err)
        assert not (tmp_path / f"run-{name}" / "metrics.csv").exists()
        assert not (tmp_path / f"{name}.png").exists()


def test_bad_policy_and_arguments_exit_2(tmp_path, tiny_h5, capsys):
    run_user_error(["evaluate", "--policy", str(tmp_path / "missing")], capsys)
    (tmp_path / "garbage.safetensors").write_bytes(b"\x00" * 64)
    run_user_error(["evaluate", "--policy", str(tmp_path / "garbage.safetensors")], capsys)
    (tmp_path / "empty.safetensors").write_bytes(b"")
    run_user_error(["evaluate", "--policy", str(tmp_path / "empty.safetensors")], capsys)
    # a policy for 5-dim observations evaluated on Hopper (11-dim)
    rng = np.random.default_rng(0)
    layers = [{"w": rng.normal(size=(5, 3)).astype(np.float32), "b": np.zeros(3, np.float32)}]
    Policy(layers, np.zeros(5, np.float32), np.ones(5, np.float32), -np.ones(3, np.float32),
           np.ones(3, np.float32)).save(tmp_path / "small.safetensors", {"env_id": "Hopper-v5"})
    assert "5-dim" in run_user_error(["evaluate", "--policy", str(tmp_path / "small.safetensors")], capsys)
    run_user_error(["train", "--dataset", str(tiny_h5), "--env", "NoSuchEnv-v0", "--out", str(tmp_path / "r"), *FAST], capsys)
    run_user_error(["collect", "--env", "NoSuchEnv-v0", "--steps", "10", "--out", str(tmp_path / "b.h5")], capsys)
    run_user_error(["collect", "--steps", "10", "--out", str(tmp_path / "b.txt")], capsys)
    run_user_error(["train", "--updates", "0"], capsys)
    run_user_error(["train", "--fraction", "1.5"], capsys)
    run_user_error(["bogus"], capsys)


def test_console_script_one_line_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "bail.cli", "train", "--dataset", str(tmp_path / "x.h5")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "x.h5" in proc.stderr


@pytest.mark.parametrize("algo, losses", [("bcq", "critic_loss,actor_loss,vae_loss"),
                                          ("progressive", "bc_loss,envelope_loss")])
def test_train_and_evaluate_bcq_and_progressive(tiny_h5, tmp_path, capsys, algo, losses):
    out = tmp_path / algo
    assert main(["train", "--dataset", str(tiny_h5), "--algo", algo, "--updates", "40", "--eval-every", "20",
                 "--episodes", "2", "--out", str(out), "--quiet", *small(algo)]) == 0
    lines = (out / "metrics.csv").read_text().splitlines()
    assert lines[0] == f"update,return_mean,return_std,normalized_mean,normalized_std,{losses},selected"
    assert len(lines) == 3
    assert main(["evaluate", "--policy", str(out), "--episodes", "2"]) == 0
    assert "Hopper-v5: return" in capsys.readouterr().out


def test_ctrl_c_says_where_progress_is_and_how_to_continue(tiny_h5, tmp_path, capsys, monkeypatch):
    run = tmp_path / "run"

    def interrupted(config, out, **kwargs):
        Path(out).mkdir()
        (Path(out) / "config.json").write_text("{}")
        raise KeyboardInterrupt

    monkeypatch.setattr(bail.train, "train", interrupted)
    assert main(["train", "--dataset", str(tiny_h5), "--out", str(run), "--quiet"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"bail: interrupted; only the run's settings are saved in {run} (the envelope fit, if any, "
                       f"starts again); continue with: bail train --resume --out {run}")
    (run / "state.safetensors").write_bytes(b"")  # once training has saved its state
    monkeypatch.setattr(bail.train, "train", lambda config, out, **kwargs: (_ for _ in ()).throw(KeyboardInterrupt))
    assert main(["train", "--resume", "--out", str(run), "--quiet"]) == 130
    assert capsys.readouterr().err.strip().endswith(f"training progress is saved in {run} (up to its last "
                                                    f"evaluation); continue with: bail train --resume --out {run}")

    def interrupted_early(config, out, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(bail.train, "train", interrupted_early)
    argv = ["train", "--dataset", str(tiny_h5), "--out", str(tmp_path / "new"), "--quiet"]
    assert main(argv) == 130
    assert capsys.readouterr().err.strip().endswith(f"start again with: bail {' '.join(argv)}")


def test_train_summary_and_plot(tiny_h5, tmp_path, capsys):
    run = tmp_path / "bc"
    out = run_ok(["train", "--dataset", str(tiny_h5), "--algo", "bc", "--out", str(run), *FAST], capsys)
    assert f"learning curve: bail plot {run}" in out and f"run directory: {run} (" in out
    out = run_ok(["plot", str(run), "--out", str(tmp_path / "c.png")], capsys)
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    run_user_error(["plot", str(tmp_path), "--out", str(tmp_path / "d.png")], capsys)


def read_tensorboard_scalars(logdir):
    """(tag, step, value) of every scalar in the TFRecord event files under ``logdir``."""
    from tensorboardX.proto import event_pb2
    out = []
    for path in sorted(Path(logdir).glob("events.out.tfevents.*")):
        data = path.read_bytes()
        i = 0
        while i < len(data):
            n = int.from_bytes(data[i:i + 8], "little")
            event = event_pb2.Event.FromString(data[i + 12:i + 12 + n])
            i += 12 + n + 4
            out += [(v.tag, event.step, v.simple_value) for v in event.summary.value]
    return out


def test_tensorboard_logs_what_metrics_csv_holds(tiny_h5, tmp_path, capsys):
    run, logdir = tmp_path / "run", tmp_path / "tb"
    run_ok(["train", "--dataset", str(tiny_h5), "--algo", "bc", "--out", str(run), "--tensorboard", str(logdir), *FAST],
           capsys)
    scalars = read_tensorboard_scalars(logdir / run.name)  # one TensorBoard run per run directory
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    expected = sorted((k, int(r["update"]), float(v)) for r in rows for k, v in r.items() if k != "update" and v != "")
    got = sorted(scalars)
    assert [(t, s) for t, s, _ in got] == [(t, s) for t, s, _ in expected]
    np.testing.assert_allclose([v for *_, v in got], [v for *_, v in expected], rtol=1e-6)  # stored as float32
    assert {"return_mean", "bc_loss", "selected"} <= {tag for tag, _, _ in scalars}


def read_wandb_history(run_file):
    """Each history row ({key: value}, its step) of an offline W&B run file: LevelDB's log format
    (32 KiB blocks of records with a 7-byte header: crc, length, type) after a 7-byte file header,
    each record a wandb ``Record`` message."""
    from wandb.proto import wandb_internal_pb2

    data, pos, buf, rows = Path(run_file).read_bytes(), 7, b"", []
    while pos + 7 <= len(data):
        if 32768 - pos % 32768 < 7:  # a block's tail too short for a header is padding
            pos += 32768 - pos % 32768
            continue
        length, kind = int.from_bytes(data[pos + 4:pos + 6], "little"), data[pos + 6]
        if length == 0 and kind == 0:
            break
        buf, pos = buf + data[pos + 7:pos + 7 + length], pos + 7 + length
        if kind in (1, 4):  # a full record, or the last piece of one
            record = wandb_internal_pb2.Record.FromString(buf)
            buf = b""
            if record.WhichOneof("record_type") == "history":
                items = {i.key or ".".join(i.nested_key): json.loads(i.value_json) for i in record.history.item}
                rows.append(({k: v for k, v in items.items() if not k.startswith("_")}, record.history.step.num))
    return rows


def test_wandb_logs_what_metrics_csv_holds_offline_by_default(tiny_h5, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    run = tmp_path / "run"
    run_ok(["train", "--dataset", str(tiny_h5), "--algo", "bc", "--out", str(run), "--wandb", "bail-test", *FAST],
           capsys)
    files = list(tmp_path.glob("wandb/offline-run-*/run-*.wandb"))  # offline: nothing sent
    assert len(files) == 1
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    expected = [({k: float(v) for k, v in r.items() if k != "update" and v != ""}, int(r["update"])) for r in rows]
    got = read_wandb_history(files[0])
    assert [step for _, step in got] == [step for _, step in expected]
    for (values, _), (want, _) in zip(got, expected):
        assert values.keys() == want.keys() and all(values[k] == pytest.approx(want[k]) for k in want)


def test_a_logger_that_is_not_installed_is_refused_before_any_work(tiny_h5, tmp_path, capsys, monkeypatch):
    import importlib.util
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a))
    err = run_user_error(["train", "--dataset", str(tiny_h5), "--algo", "bc", "--out", str(tmp_path / "r"),
                          "--wandb", "p", *FAST], capsys)
    assert "--wandb needs wandb: pip install 'bail[wandb]'" in err and not (tmp_path / "r").exists()
