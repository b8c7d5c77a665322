"""What a new user hits in the first hour: each test runs the command that showed it."""

import argparse
import inspect
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import hopper_like_batch, run_ok, run_user_error

import bail
import bail.collect
import bail.selection.pipeline
import bail.sweep.runner
import bail.train
from bail.cli import build_parser, main
from bail.data import save_batch
from bail.host import ISA

SHORT = ["--updates", "20", "--eval-every", "20", "--episodes", "1", "--quiet"]
FAST_FIT = ["--selection.envelope.hidden", "32", "--selection.envelope.max-updates", "40",
            "--selection.envelope.patience-updates", "20", "--selection.envelope.val-every", "20"]


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "tiny.h5"
    path.write_text("a file where a directory is expected")
    return path


@pytest.mark.parametrize("argv", [
    ["train", "--algo", "bc", "--out", "{f}/run"],
    ["collect", "--steps", "3000", "--out", "{f}/c.h5"],
    ["envelope", "--out", "{f}/e.png"],
    ["select", "--out", "{f}/s.h5"],
    ["plot", "{run}", "--out", "{f}/p.png"],
    ["report", "{sweep}", "--out", "{f}/report"],
    ["sweep", "--config", "{toml}", "--out", "{f}/sweep"],
], ids=lambda argv: argv[0])
def test_an_output_that_cannot_be_written_is_refused_before_any_work(argv, a_file, tmp_path, capsys, monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError("work started before the output was checked")
    for target, name in ((bail.train, "prepare_batch"), (bail.collect, "collect"), (bail.sweep.runner, "batch_info")):
        monkeypatch.setattr(target, name, no_work)
    (tmp_path / "sweep").mkdir()
    (tmp_path / "s.toml").write_text('name = "s"\nalgos = ["bc"]\n[[batches]]\nenv = "Hopper-v5"\ndataset = "shipped"\n')
    args = [a.format(f=a_file, run=tmp_path, sweep=tmp_path / "sweep", toml=tmp_path / "s.toml") for a in argv]
    err = run_user_error(args, capsys)
    assert f"{a_file} is a file, not a directory" in err
    assert a_file.read_text() == "a file where a directory is expected"


@pytest.fixture
def tiny_batches(tmp_path):
    ten = hopper_like_batch(m=10, episode=5)
    one_episode = hopper_like_batch(m=30, episode=1000)
    one_episode.timeouts[-1] = True
    small = hopper_like_batch(m=600, episode=300)
    paths = {}
    for name, batch in (("ten", ten), ("one", one_episode), ("small", small)):
        paths[name] = tmp_path / f"{name}.h5"
        save_batch(batch, paths[name])
    return paths


@pytest.mark.parametrize("algo, message", [("bc", "10 pairs to imitate, fewer than a minibatch of 100"),
                                           ("bail", "bail would keep 3 of the batch's 10 pairs"),
                                           ("bcq", "10 transitions, fewer than a minibatch of 100"),
                                           ("progressive", "10 transitions, fewer than a minibatch of 1000")])
def test_a_batch_too_small_to_train_is_refused_and_leaves_nothing(algo, message, tiny_batches, tmp_path, capsys):
    err = run_user_error(["train", "--dataset", str(tiny_batches["ten"]), "--algo", algo, "--out",
                          str(tmp_path / "r"), *SHORT], capsys)
    assert message in err
    assert not (tmp_path / "r").exists()


def test_one_episode_and_no_hold_out_are_refused(tiny_batches, tmp_path, capsys):
    assert "bail would keep 8 of the batch's 30 pairs" in run_user_error(
        ["train", "--dataset", str(tiny_batches["one"]), "--out", str(tmp_path / "r"), *SHORT], capsys)
    four = tmp_path / "four.h5"
    save_batch(hopper_like_batch(m=4, episode=2), four)
    assert "4 points leave no hold-out for the envelope's early stopping" in run_user_error(
        ["envelope", "--dataset", str(four), "--out", str(tmp_path / "e.png"), "--quiet"], capsys)


def test_a_small_batch_trains_with_a_warning_that_gives_the_numbers(tiny_batches, tmp_path, capsys):
    with pytest.warns(UserWarning, match=r"the upper envelope is fitted on 600 transitions of 2 episode\(s\)"):
        assert main(["train", "--dataset", str(tiny_batches["small"]), "--out", str(tmp_path / "r"),
                     "--bc.batch-size", "10", *SHORT, *FAST_FIT]) == 0
    assert (tmp_path / "r" / "policy.safetensors").exists()


def test_another_env_than_the_batch_is_warned_without_colour_codes(tiny_h5, tmp_path, capsys):
    argv = ["train", "--dataset", str(tiny_h5), "--algo", "bc", "--env", "Hopper-v4", "--out", str(tmp_path / "r"),
            "--bc.hidden", "32", *SHORT]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}  # a real process: warnings reach stderr
    err = subprocess.run([sys.executable, "-m", "bail", *argv], capture_output=True, text=True, env=env).stderr
    assert "bail: warning: the batch was collected in Hopper-v5, but the run evaluates in Hopper-v4" in err
    assert "bail: warning: WARN: The environment Hopper-v4 is out of date" in err and "\x1b" not in err


def test_an_unfinished_run_says_how_to_finish_it(tiny_h5, tmp_path, capsys, monkeypatch):
    run = tmp_path / "r"

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(bail.selection.pipeline, "fit_envelope", interrupted)
    assert main(["train", "--dataset", str(tiny_h5), "--out", str(run), *SHORT]) == 130
    err = capsys.readouterr().err
    assert "only the run's settings are saved" in err and f"bail train --resume --out {run}" in err
    assert f"finish it with: bail train --resume --out {run}" in run_user_error(["evaluate", "--policy", str(run)],
                                                                               capsys)


def test_version_and_help_do_not_import_jax():
    code = "import sys; from bail.cli import main; main(['--version']); main(['--help']); print('jax' in sys.modules)"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert out.strip().endswith("False")


def test_a_run_loads_as_a_policy_and_records_what_decides_its_numbers(tiny_h5, tmp_path, capsys):
    run = tmp_path / "r"
    run_ok(["train", "--dataset", str(tiny_h5), "--algo", "bc", "--out", str(run), "--bc.hidden", "32", *SHORT],
           capsys)
    policy = bail.load_policy(run)
    assert policy(np.zeros((2, 11), np.float32)).shape == (2, 3)
    versions = json.loads((run / "config.json").read_text())["versions"]
    assert versions["cores"] == len(os.sched_getaffinity(0)) and versions["jax"] and versions["mujoco"]
    cpuinfo = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").is_file() else ""
    if names := re.findall(r"^model name\s*:\s*(.*)$", cpuinfo, re.M):
        flags = re.search(r"^flags\s*:(.*)$", cpuinfo, re.M).group(1).split()
        assert versions["cpu"] == names[0] and versions["isa"] == [f for f in ISA if f in flags]
    out = run_ok(["info", str(run)], capsys)
    assert "algorithm:        bc" in out and f"mujoco      {versions['mujoco']}" in out
    if versions["isa"]:
        assert f"isa         {' '.join(versions['isa'])}" in out


def test_bail_fit_shows_its_arguments():
    assert list(inspect.signature(bail.fit).parameters)[:3] == ["data", "algo", "out"]


def test_every_subcommand_says_what_it_does_and_env_means_what_it_does_there():
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    for name, sub in commands.items():
        assert sub.description, f"bail {name} has no description"
    for name in ("select", "envelope"):
        env = next(a for a in commands[name]._actions if "--env" in a.option_strings)
        assert "evaluate" not in env.help and "spaces" in env.help
    train_help = commands["train"].format_help()
    assert "one of ALGOS" not in train_help


def test_a_sweep_file_error_names_the_file(tmp_path, capsys):
    (tmp_path / "s.toml").write_text('name = "s"\n[train]\neval_episode = 3\n[[batches]]\nenv = "Hopper-v5"\n'
                                     'dataset = "shipped"\n')
    err = run_user_error(["sweep", "--config", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o")], capsys)
    assert err.startswith(f"bail: error: {tmp_path / 's.toml'}: [train]: unknown key 'eval_episode'")


def test_the_first_seconds_and_a_slow_first_stretch_say_what_happens(tiny_h5, tmp_path, capsys):
    # BCQ's bar sat at 0 for 84 s: any algorithm's first stretch compiles, and its bar says so
    argv = ["train", "--dataset", str(tiny_h5), "--algo", "bc", "--out", str(tmp_path / "r"), "--updates", "20",
            "--eval-every", "10", "--episodes", "1", "--bc.hidden", "16"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    out = captured.out.splitlines()
    assert out[0] == "bail train: loading JAX and the batch…"
    assert "training bc on 3000 pairs for 20 updates, evaluating every 10 on 1 episode" in out
    assert "compiling, then 10 updates to the next evaluation" in captured.err
