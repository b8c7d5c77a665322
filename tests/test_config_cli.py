"""Configuration without Python: options generated from the config dataclasses, TOML run
files, sweep keys, help texts, resume by extension, bail info and bail export's metadata."""

import argparse
import json
import os
import re
import subprocess
import sys
from dataclasses import fields

import numpy as np
import pytest
from conftest import hopper_like_batch, run_ok, run_user_error

from bail.algos.bcq import BCQConfig
from bail.algos.progressive import ProgressiveConfig
from bail.algos.registry import TrainConfig, algorithm, algorithms
from bail.cli import build_parser, given_config, main, train_config
from bail.collect import CollectConfig
from bail.config import config_fields, field_docs, format_default
from bail.data import load_batch, save_batch
from bail.envelope import EnvelopeConfig
from bail.imitation import BCConfig
from bail.nets import load_tensors
from bail.selection.pipeline import SelectionConfig
from bail.sweep.grid import sweep_from_spec

FAST = ["--updates", "40", "--eval-every", "20", "--episodes", "1", "--quiet"]
CONFIGS = (TrainConfig, SelectionConfig, EnvelopeConfig, BCConfig, BCQConfig, ProgressiveConfig, CollectConfig)


def subcommands(parser):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


# --- help, docstrings, usage -------------------------------------------------------------------

@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_every_config_field_is_documented(cls):
    docs = field_docs(cls)
    missing = [f.name for f in fields(cls) if not docs.get(f.name)]
    assert not missing, f"{cls.__name__} docstring lacks Attributes entries for {missing}"


def test_source_citations_survive_in_the_help():
    docs = {f.path: f.help for f in config_fields(algorithm("bail").config)}
    assert "paper Table 3" in docs["bc.batch_size"]
    assert "paper Table 2" in docs["selection.envelope.K"]
    assert "our choice: the paper gives none (the authors' code uses 800)" in docs["selection.envelope.batch_size"]
    assert "0.99¹⁰⁰⁰ ≈ 4e-5, is our choice" in docs["selection.horizon"]


def test_every_option_of_every_subcommand_says_what_it_does_and_its_default():
    for name, sub in subcommands(build_parser()).items():
        formatter = sub._get_formatter()
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            text = formatter._expand_help(action) if action.help else ""
            label = f"bail {name} {'/'.join(action.option_strings) or action.dest}"
            assert text.strip(), f"{label} has no help text"
            if hasattr(action, "config_path"):
                assert f"(default: {format_default(action.config_default)})" in text, label
            elif action.option_strings and action.nargs != 0 and action.default not in (None, argparse.SUPPRESS):
                assert f"default: {action.default}" in text, label
            elif action.option_strings and action.nargs != 0 and not action.required:
                assert "default" in text, f"{label} does not say what happens without it"
    help_of = {name: sub.format_help() for name, sub in subcommands(build_parser()).items()}
    assert "(default: 1000000)" in help_of["collect"]  # --steps
    assert "(default: 5000)" in help_of["train"]  # --eval-every


def test_no_command_prints_the_usage_and_python_m_bail_works(capsys):
    assert main([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: bail") and "train" in err and "info" in err
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.run([sys.executable, "-m", "bail", "--version"], capture_output=True, text=True, env=env)
    assert proc.returncode == 0 and proc.stdout.startswith("bail ")
    proc = subprocess.run([sys.executable, "-m", "bail", "train", "--updates", "0"], capture_output=True,
                          text=True, env=env)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1


# --- generated options and TOML run files ----------------------------------------------------

def parse_train(argv):
    return train_config(build_parser().parse_args(["train", *argv]))


def test_every_field_has_an_option_and_short_options_set_the_same_fields():
    train = subcommands(build_parser())["train"]
    paths = {getattr(a, "config_path", None) for a in train._actions}
    assert {f.path for a in algorithms() for f in config_fields(a.config)} <= paths
    c = parse_train(["--bc.batch-size", "256", "--selection.envelope.K", "1000", "--bc.hidden", "64", "32",
                     "--selection.envelope.no-clip", "--bc.normalize-states"])
    assert (c.bc.batch_size, c.bc.hidden, c.bc.normalize_states) == (256, (64, 32), True)
    assert (c.selection.envelope.K, c.selection.envelope.clip) == (1000.0, False)
    assert c.selection.fraction == 0.25 and c == parse_train(
        ["--bc.batch-size", "256", "--selection.envelope.K", "1000", "--bc.hidden", "64", "32", "--no-clip",
         "--bc.normalize-states"])
    q = parse_train(["--algo", "bcq", "--bcq.latent-dim", "none", "--bcq.phi", "0.1"])
    assert (q.bcq.latent_dim, q.bcq.phi) == (None, 0.1) and not hasattr(q, "selection")
    assert parse_train(["--algo", "progressive", "--progressive.anneal-updates", "7"]).progressive.anneal_updates == 7
    assert parse_train(["--fraction", "0.5", "--augment", "none", "--env", "Walker2d-v5", "--episodes", "3"]) == \
        parse_train(["--selection.fraction", "0.5", "--selection.augment", "none", "--env-id", "Walker2d-v5",
                     "--eval-episodes", "3"])
    assert parse_train([]) == algorithm("bail").defaults() and isinstance(parse_train([]), TrainConfig)


def test_collect_options_come_from_collect_config():
    args = build_parser().parse_args(["collect", "--out", "b.h5", "--env", "Walker2d-v5", "--eval-every", "7",
                                      "--final-fraction", "0.5", "--start-steps", "3"])
    assert given_config(args) == {"env_id": "Walker2d-v5", "eval_every": 7, "final_fraction": 0.5, "start_steps": 3}


def test_toml_settings_reach_config_json_and_options_override_them(tiny_h5, tmp_path, capsys):
    (tmp_path / "run.toml").write_text(
        'algo = "bc"\nupdates = 10\neval_every = 20\n\n[bc]\nbatch_size = 64\nhidden = [32, 32]\n')
    run = tmp_path / "run"
    run_ok(["train", "--dataset", str(tiny_h5), "--config", str(tmp_path / "run.toml"), "--out", str(run),
            "--updates", "20", "--bc.lr", "0.002", "--episodes", "1", "--quiet"], capsys)
    stored = json.loads((run / "config.json").read_text())
    assert stored["algo"] == "bc" and stored["updates"] == 20 and stored["eval_every"] == 20
    assert stored["bc"] == {"hidden": [32, 32], "lr": 0.002, "batch_size": 64, "normalize_states": False}
    assert "selection" not in stored and "bcq" not in stored  # bc's config.json holds bc's own table only
    # a run's own config.json is a config file too, and reproduces the run's settings
    again = parse_train(["--config", str(run / "config.json")])
    assert again.bc == BCConfig(hidden=(32, 32), lr=0.002, batch_size=64) and again.updates == 20


@pytest.mark.parametrize("toml, message", [
    ("batch_size = 256", "unknown key 'batch_size'; allowed: dataset, algo"),
    ("[bc]\nbatchsize = 256", "unknown key 'bc.batchsize'; allowed in bc: hidden, lr, batch_size"),
    ("[selection.envelope]\nk = 1.0", "unknown key 'selection.envelope.k'"),
    ("bc = 3", "bc must be a table"),
    ("updates = 1.5", "updates must be an integer, got 1.5"),
    ("[bc]\nhidden = [400, 'x']", "bc.hidden must be a list of integers"),
    ("updates = ", "not a valid TOML file"),
    ("updates = -5", "updates must be positive, got -5"),
    ("[selection.envelope]\nholdout = 1.0", "selection.envelope.holdout must be in (0, 1), got 1.0"),
    ('algo = "bcq"\n[bcq]\nlog_std_min = 20.0', "bcq.log_std_min must be below log_std_max"),
    ("[bcq]\nphi = 0.1", "bcq.phi is not a setting of --algo bail (it is read by bcq)"),
    ('algo = "bc"\n[selection.envelope]\nK = 1000', "selection.envelope.K is not a setting of --algo bc"),
])
def test_bad_toml_is_one_line_naming_the_key(tmp_path, capsys, toml, message):
    (tmp_path / "run.toml").write_text(toml)
    err = run_user_error(["train", "--config", str(tmp_path / "run.toml"), "--out", str(tmp_path / "r")], capsys)
    assert message in err and "run.toml" in err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("option, value, message", [
    ("--bc.batch-size", "0", "bc.batch_size must be positive, got 0"),
    ("--selection.envelope.hidden", "0", "selection.envelope.hidden must be positive, got 0"),
    ("--selection.gamma", "1.5", "selection.gamma must be in (0, 1], got 1.5"),
    ("--bc.lr", "-1", "bc.lr must be positive, got -1.0"),
    ("--selection.envelope.lr", "nan", "selection.envelope.lr must be positive, got nan"),
    ("--selection.envelope.weight-decay", "-0.1", "weight_decay must be non-negative"),
    ("--algo=bcq --bcq.tau", "0", "bcq.tau must be in (0, 1], got 0.0"),
    ("--algo=progressive --progressive.anneal-updates", "-1", "progressive.anneal_updates must be non-negative"),
    ("--seed", "-1", "seed must be non-negative, got -1"),
])
def test_values_out_of_range_are_one_line(tmp_path, capsys, option, value, message):
    err = run_user_error(["train", "--out", str(tmp_path / "r"), *option.split(), value], capsys)
    assert message in err
    assert not (tmp_path / "r").exists()


# --- resume -------------------------------------------------------------------------------------

def test_iql_without_its_cosine_schedule_extends_to_the_longer_run(tiny_h5, tmp_path, capsys):
    # the conformance test (tests/test_algorithms.py) sees IQL's default run refused extension;
    # without the schedule over the run nothing spans its updates, and the extension is exact
    common = ["--dataset", str(tiny_h5), "--algo", "iql", "--iql.no-cosine-schedule", "--iql.hidden", "32", "32",
              "--eval-every", "20", "--episodes", "1", "--quiet"]
    short, long = tmp_path / "short", tmp_path / "long"
    run_ok(["train", *common, "--updates", "40", "--out", str(short)], capsys)
    out = run_ok(["train", "--resume", "--out", str(short), "--updates", "80", "--quiet"], capsys)
    assert "after 80 updates" in out
    run_ok(["train", *common, "--updates", "80", "--out", str(long)], capsys)
    for name in ("metrics.csv", "config.json"):
        assert (short / name).read_bytes() == (long / name).read_bytes(), name
    (a, meta_a), (b, meta_b) = load_tensors(short / "policy.safetensors"), load_tensors(long / "policy.safetensors")
    assert meta_a == meta_b and a.keys() == b.keys()  # (safetensors orders the metadata at random)
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_iql_refuses_an_extension_before_any_work(tiny_h5, tmp_path, capsys):
    # a finished IQL run extended with --resume --updates: one line, exit 2, the run's files unchanged
    run = tmp_path / "r"
    run_ok(["train", "--algo", "iql", "--dataset", str(tiny_h5), "--iql.hidden", "32", "32", "--updates", "40",
            "--eval-every", "40", "--episodes", "1", "--quiet", "--out", str(run)], capsys)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    err = run_user_error(["train", "--resume", "--out", str(run), "--updates", "80"], capsys)
    assert "cosine learning-rate schedule" in err and "--iql.no-cosine-schedule" in err and "another --out" in err
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before


def test_resume_refuses_other_changed_settings(tiny_h5, tmp_path, capsys):
    run = tmp_path / "run"
    run_ok(["train", "--dataset", str(tiny_h5), "--algo", "bc", "--out", str(run), "--updates", "30", *FAST[2:]],
           capsys)
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    assert "seed = 0, not 3" in run_user_error(["train", "--resume", "--out", str(run), "--seed", "3"], capsys)
    assert "bc.lr = 0.001, not 0.5" in run_user_error(["train", "--resume", "--out", str(run), "--bc.lr", "0.5"],
                                                      capsys)
    (tmp_path / "other.toml").write_text("[selection]\nfraction = 0.5\n")
    assert "selection.fraction" in run_user_error(
        ["train", "--resume", "--out", str(run), "--config", str(tmp_path / "other.toml")], capsys)
    assert "shorten" in run_user_error(["train", "--resume", "--out", str(run), "--updates", "10"], capsys)
    # 30 updates with evaluations every 20: a longer run would have evaluated at 40, not at 30
    assert "evaluation schedule" in run_user_error(["train", "--resume", "--out", str(run), "--updates", "60"],
                                                   capsys)
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before
    # unchanged settings given again are fine
    run_ok(["train", "--resume", "--out", str(run), "--algo", "bc", "--updates", "30", "--quiet"], capsys)


# --- sweeps ---------------------------------------------------------------------------------------

SPEC = {"seeds": [0], "algos": ["bail", "big-k"], "train": {"updates": 10, "bc": {"batch_size": 256}},
        "variants": {"big-k": {"algo": "bail", "clip": False, "fraction": 0.5,
                               "selection": {"envelope": {"K": 5.0}}, "bc": {"lr": 0.01}}},
        "batches": [{"env": "Hopper-v5", "dataset": "shipped"}]}


def test_sweep_train_and_variants_take_any_train_config_key(tmp_path):
    cells = {c.variant: c.config for c in sweep_from_spec(SPEC, tmp_path).train}
    assert cells["bail"].bc == BCConfig(batch_size=256) and cells["bail"].selection == SelectionConfig()
    k = cells["big-k"]
    assert (k.algo, k.updates, k.bc.batch_size, k.bc.lr) == ("bail", 10, 256, 0.01)
    assert (k.selection.fraction, k.selection.envelope.K, k.selection.envelope.clip) == (0.5, 5.0, False)
    # [train] selection settings reach the plain algorithms and the variants that do not set them
    spec = {**SPEC, "train": {"selection": {"augment": "none", "envelope": {"clip": False}}}}
    cells = {c.variant: c.config for c in sweep_from_spec(spec, tmp_path).train}
    assert cells["bail"].selection.augment == "none" and not cells["bail"].selection.envelope.clip
    assert cells["big-k"].selection.augment == "none"


@pytest.mark.parametrize("change, message", [
    ({"train": {"batch_size": 256}}, "[train]: unknown key 'batch_size'"),
    ({"train": {"bc": {"batchsize": 2}}}, "[train]: unknown key 'bc.batchsize'"),
    ({"train": {"seed": 1}}, "[train]: seed is set by the sweep"),
    ({"algos": ["bail", "nope"]}, "got unknown 'nope'"),
    ({"variants": {"x": {"algo": "nope"}}}, "[variants.x]: algo must be one of bail, bail-td, bail-weighted, highest, recent, bc, bcq"),
    ({"variants": {"x": {"algo": "bail", "bc": {"lr": "fast"}}}}, "[variants.x]: bc.lr must be a number"),
    ({"variants": {"x": {"algo": "bail", "clip": False, "selection": {"envelope": {"clip": True}}}}},
     "clip and selection.envelope.clip"),
])
def test_sweep_errors_name_the_key_or_value(tmp_path, change, message):
    from bail.errors import ConfigError

    with pytest.raises(ConfigError) as e:
        sweep_from_spec({**SPEC, **change}, tmp_path)
    assert message in str(e.value)


def test_sweep_cli_errors(tiny_h5, tmp_path, capsys):
    (tmp_path / "s.toml").write_text(
        f'name = "s"\nalgos = ["bc"]\n[train]\nupdates = 10\neval_every = 10\neval_episodes = 1\n'
        f'[[batches]]\nenv = "Hopper-v5"\ndataset = "{tiny_h5}"\n')
    assert "--backend ray" in run_user_error(["sweep", "--config", str(tmp_path / "s.toml"), "--address",
                                              "127.0.0.1:6379"], capsys)
    out = tmp_path / "sw"
    (out).mkdir()
    (out / "sweep.json").write_text(json.dumps({"name": "s", "algos": ["bc"], "train": {
        "updates": 20, "eval_every": 10, "eval_episodes": 1}, "batches": [{"env": "Hopper-v5", "dataset": str(tiny_h5)}]}))
    err = run_user_error(["sweep", "--config", str(tmp_path / "s.toml"), "--out", str(out)], capsys)
    assert "train.updates is 20 in its sweep.json but 10" in err


# --- bail info, bail export ---------------------------------------------------------------------

def test_info_describes_a_batch(tmp_path, capsys):
    b = hopper_like_batch(m=1000, episode=300)  # ends at 299, 599, 899 (timeouts) and 999 (the buffer's end)
    b.terminals[99] = True  # a termination splits the first episode
    b.timeouts[599] = False  # a boundary only the observations tell:
    b.next_observations = b.next_observations.copy()  # (a view of the observations)
    b.next_observations[599] += 1.0
    b.attrs.update(agent="ddpg", noise=0.5, steps=1000, seed=3, command="bail collect ...",
                   final_policy_mean=123.4, final_policy_std=5.6, eval_steps=[500, 1000],
                   host={"cpu": "Some CPU", "isa": ["avx", "avx2"], "machine": "x86_64", "cores": 2})
    save_batch(b, tmp_path / "b.h5")
    out = run_ok(["info", str(tmp_path / "b.h5")], capsys)
    assert re.search(r"\n  host +Some CPU \(x86_64, 2 cores; avx avx2\)\n", out)
    assert "transitions:      1000" in out and "Hopper-v5" in out
    assert "5: 1 terminated, 2 truncated, 2 ending without a flag" in out
    assert "final policy:     123.4 ± 5.6 (2 evaluations" in out and re.search(r"\n  noise +0.5\n", out)
    d = json.loads(run_ok(["info", str(tmp_path / "b.h5"), "--json"], capsys))
    loaded = load_batch(tmp_path / "b.h5")
    ends = [99, 299, 599, 899, 999]
    returns = [loaded.rewards[s:e + 1].astype(np.float64).sum() for s, e in zip([0, 100, 300, 600, 900], ends)]
    assert d["episodes"] == {"total": 5, "terminated": 1, "truncated": 2, "unflagged": 2}
    assert d["episode_return"]["mean"] == pytest.approx(np.mean(returns))
    assert d["episode_return"]["max"] == pytest.approx(max(returns))
    assert d["episode_length"]["min"] == 100 and d["collection"]["seed"] == 3
    assert d["collection"]["host"]["isa"] == ["avx", "avx2"]
    assert "final policy:" in run_ok(["info", "shipped"], capsys)
    run_user_error(["info", str(tmp_path / "missing.h5")], capsys)


def test_a_reader_that_stops_early_gets_no_traceback():
    import subprocess
    import sys
    proc = subprocess.Popen([sys.executable, "-m", "bail", "info", "shipped", "--json"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # as `bail info | head -0` would, before bail has written anything
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 1
    assert err == ""


def test_export_refuses_an_existing_id_and_stores_author_description_float32(tmp_path, capsys, monkeypatch):
    import minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    b = hopper_like_batch(m=600, episode=300)
    b.attrs.update(agent="ddpg", noise=0.5, steps=600, seed=0, final_policy_mean=1.5, final_policy_std=0.5)
    save_batch(b, tmp_path / "b.h5")
    run_ok(["export", "--dataset", str(tmp_path / "b.h5"), "--minari", "test/b-v0"], capsys)
    d = minari.load_dataset("test/b-v0")
    assert d.observation_space.dtype == np.float32 and d.action_space.dtype == np.float32
    meta = d.storage.metadata
    assert "DDPG" in meta["description"] and "Hopper-v5" in meta["description"] and "1.5" in meta["description"]
    assert "bail" in str(meta["author"])
    assert "--overwrite" in run_user_error(["export", "--dataset", str(tmp_path / "b.h5"), "--minari", "test/b-v0"],
                                           capsys)
    run_ok(["export", "--dataset", str(tiny := tmp_path / "b.h5"), "--minari", "test/b-v0", "--overwrite",
            "--author", "A. Person"], capsys)
    assert "A. Person" in str(minari.load_dataset("test/b-v0").storage.metadata["author"])
    assert len(load_batch("minari:test/b-v0")) == 600 and tiny.exists()
    assert not any(p.name.endswith(".replaced") for p in (tmp_path / "minari" / "test").iterdir())
