"""The conformance test every registered algorithm passes (bail.algos.registry), through the
public entry points: it trains, exports, saves and reloads its policy, `bail evaluate` replays its
last evaluation, `bail evaluate --snapshot` replays an interrupted run's last evaluation from its
saved state, an interrupted run resumes to the same bits, the same seed gives the same bits, a
finished run extended by `--resume --updates N` gives the bits of the run started with N or is
refused in one line (as its registration's ``horizon`` says), a bad or foreign setting is one line and exit 2, and `bail train --help` lists its settings with
their defaults. An algorithm added to the registry is tested here without a line of this file
changing (conftest's SMALL only keeps the networks small where an algorithm has them)."""

import argparse
import json
import re

import numpy as np
import pytest
from conftest import run_ok, run_user_error, small

import bail.evaluations
import bail.rundir
import bail.train
from bail.algos.registry import RECORD_KEYS, algorithm, names, readers
from bail.cli import build_parser, main, option_of
from bail.config import config_fields, format_default
from bail.nets import load_tensors
from bail.rundir import RunDir

RUN = ["--updates", "40", "--eval-every", "20", "--episodes", "2", "--quiet"]


def train_args(name, dataset, out):
    return ["train", "--algo", name, "--dataset", str(dataset), "--out", str(out), *RUN, *small(name)]


def files(run):
    return {n: (run / n).read_bytes() for n in ("metrics.csv", "config.json")}


def tensors(run):
    return load_tensors(run / "policy.safetensors")[0]


def same_bits(a, b):
    ta, tb = tensors(a), tensors(b)
    return files(a) == files(b) and ta.keys() == tb.keys() and all(np.array_equal(ta[k], tb[k]) for k in ta)


@pytest.fixture(params=names())
def name(request):
    return request.param


def test_trains_resumes_and_replays_bit_for_bit(name, tiny_h5, tmp_path, capsys, monkeypatch):
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    # init, run, export: a finished run directory with its own tables only
    run_ok(train_args(name, tiny_h5, ref), capsys)
    stored = json.loads((ref / "config.json").read_text())
    own = {t for t, _ in algorithm(name).tables}
    assert {k for k, v in stored.items() if isinstance(v, dict) and k not in RECORD_KEYS} <= own
    rows = (ref / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["20", "40"]
    # killed after its first evaluation (the second one never returns), then resumed: the same bits
    # as the uninterrupted run, which also shows that the same seed gives the same bits (the killed
    # run's first stretch, computed afresh, must equal the reference's for the rest to)
    real, calls = bail.evaluations.evaluate, []

    def evaluate_then_die(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)
    monkeypatch.setattr(bail.evaluations, "evaluate", evaluate_then_die)
    assert main(train_args(name, tiny_h5, killed)) == 130
    assert not (killed / "policy.safetensors").exists()
    monkeypatch.setattr(bail.evaluations, "evaluate", real)
    capsys.readouterr()
    # the state it saved at its first evaluation is the policy that evaluation saw
    first = dict(zip(rows[0].split(","), rows[1].split(",")))
    out = run_ok(["evaluate", "--policy", str(killed), "--snapshot"], capsys)
    assert (f"return {float(first['return_mean']):.1f} ± {float(first['return_std']):.1f} over 2 episodes" in out
            and "(the state saved after 20 updates)" in out)
    run_ok(["train", "--resume", "--out", str(killed), "--quiet"], capsys)
    assert same_bits(ref, killed)
    # a finished run of 20 updates extended to 40: the reference's bits, or refused as its
    # registration says, leaving the run as it was
    short = tmp_path / "short"
    run_ok([*train_args(name, tiny_h5, short), "--updates", "20"], capsys)
    before = {p.name: p.read_bytes() for p in short.iterdir()}
    extend = ["train", "--resume", "--out", str(short), "--updates", "40", "--quiet"]
    if algorithm(name).spans_run(RunDir(short).config()):
        assert "cannot extend this run of 20 updates" in run_user_error(extend, capsys)
        assert {p.name: p.read_bytes() for p in short.iterdir()} == before
    else:
        run_ok(extend, capsys)
        assert same_bits(ref, short)
        run_ok(["train", "--resume", "--out", str(short), "--quiet"], capsys)  # finished: nothing changes
        assert same_bits(ref, short)
    # the saved policy loads, saves and loads again to the same actions
    policy = bail.rundir.load_policy(ref / "policy.safetensors")
    assert type(policy) is algorithm(name).policy
    policy.save(tmp_path / "copy.safetensors", {"algo": name})
    obs = np.random.default_rng(0).normal(size=(5, 11)).astype(np.float32)
    np.testing.assert_array_equal(bail.rundir.load_policy(tmp_path / "copy.safetensors")(obs),
                                  bail.rundir.load_policy(ref / "policy.safetensors")(obs))
    # bail evaluate replays the run's last evaluation by default
    last = dict(zip(rows[0].split(","), rows[-1].split(",")))
    out = run_ok(["evaluate", "--policy", str(ref)], capsys)
    assert f"return {float(last['return_mean']):.1f} ± {float(last['return_std']):.1f} over 2 episodes" in out


def test_a_bad_or_foreign_setting_is_one_line(name, tiny_h5, tmp_path, capsys):
    spec = algorithm(name)
    own = [f for f in config_fields(spec.config) if "." in f.path and spec.reads_path(f.path)
           and f.type in (int, float)]
    if own:
        err = run_user_error(train_args(name, tiny_h5, tmp_path / "r") + [option_of(own[0].path), "x"], capsys)
        assert option_of(own[0].path) in err
    foreign = next(f.path for a in names() if a != name for f in config_fields(algorithm(a).config)
                   if "." in f.path and not spec.reads_path(f.path) and readers(f.path))
    err = run_user_error(train_args(name, tiny_h5, tmp_path / "r") + [option_of(foreign), "1"], capsys)
    assert f"is not a setting of --algo {name}" in err or "invalid" in err
    assert not (tmp_path / "r").exists()


def test_help_lists_its_settings_with_their_defaults(name):
    spec = algorithm(name)
    train = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices["train"]
    text = train.format_help()
    assert re.search(rf"\b{re.escape(name)}\b", text)
    actions = {getattr(a, "config_path", None): a for a in train._actions}
    formatter = train._get_formatter()
    for f in config_fields(spec.config):
        if spec.reads_path(f.path):
            assert f.path in actions, f"{name}: no option for {f.path}"
            assert f"(default: {format_default(f.default)})" in formatter._expand_help(actions[f.path]), f.path
