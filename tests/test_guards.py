"""Nothing lost, nothing hidden: an output that would replace data, or could not be written, is
refused in one line before any work; figures and reports keep every setting apart; messages say
what happened. Each test runs the command that showed the problem."""

import json
import shutil
import warnings

import numpy as np
import pytest
from conftest import hopper_like_batch, run_ok, run_user_error

import bail
import bail.data
import bail.evaluations
import bail.report
import bail.train
from bail.cli import build_parser, main
from bail.data import save_batch
from bail.errors import ConfigError, DatasetError
from bail.host import cores
from bail.report import plot_runs, report_runs
from bail.sweep.grid import sweep_from_spec
from bail.sweep.runner import run_sweep

SHORT = ["--updates", "20", "--eval-every", "20", "--episodes", "1", "--quiet"]
FAST_FIT = ["--selection.envelope.hidden", "32", "--selection.envelope.max-updates", "40",
            "--selection.envelope.patience-updates", "20", "--selection.envelope.val-every", "20"]


def refuse_work(m):
    """Within the monkeypatch context ``m``, loading a batch (where every command's work starts)
    fails the test."""
    for module in (bail.data, bail.train):  # the commands' and the training run's
        m.setattr(module, "prepare_batch", lambda *a, **k: pytest.fail("the command started its work"))


def snapshot(directory):
    return {p: p.read_bytes() for p in directory.rglob("*") if p.is_file()}


def test_select_never_replaces_its_input_nor_an_existing_output_unasked(tiny_h5, tmp_path, capsys, monkeypatch):
    other = tmp_path / "other.h5"
    save_batch(hopper_like_batch(seed=1), other)
    before = snapshot(tmp_path)
    with monkeypatch.context() as m:
        refuse_work(m)
        for extra in ([], ["--overwrite"]):
            err = run_user_error(["select", "--dataset", str(tiny_h5), "--out", str(tiny_h5), *extra], capsys)
            assert "is the input batch" in err
        err = run_user_error(["select", "--dataset", str(tiny_h5), "--out", str(other)], capsys)
        assert "already exists" in err and "--overwrite" in err
        err = run_user_error(["select", "--dataset", str(tiny_h5), "--out", str(tmp_path / "sel.csv")], capsys)
        assert "unknown dataset format '.csv'" in err
    assert snapshot(tmp_path) == before
    run_ok(["select", "--dataset", str(tiny_h5), "--out", str(other), "--overwrite", "--quiet", *FAST_FIT], capsys)
    assert "by bail select" in run_ok(["info", str(other)], capsys)


def test_select_to_an_existing_minari_id_is_refused_before_the_fit_and_overwrite_replaces_it(
        tiny_h5, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    run_ok(["export", "--dataset", str(tiny_h5), "--minari", "bail/tiny-v0"], capsys)
    with monkeypatch.context() as m:
        refuse_work(m)
        err = run_user_error(["select", "--dataset", str(tiny_h5), "--minari", "bail/tiny-v0"], capsys)
    assert "already exists" in err and "--overwrite" in err
    run_ok(["select", "--dataset", str(tiny_h5), "--minari", "bail/tiny-v0", "--overwrite", "--quiet", *FAST_FIT],
           capsys)
    assert "by bail select" in run_ok(["info", "minari:bail/tiny-v0"], capsys)


def test_plot_and_envelope_refuse_a_file_they_cannot_draw_before_any_work(tiny_h5, tmp_path, capsys, monkeypatch):
    refuse_work(monkeypatch)
    err = run_user_error(["plot", str(tmp_path / "no-run"), "--out", str(tmp_path / "p.txt")], capsys)
    assert "p.txt: unknown figure format '.txt'" in err and ".png" in err
    err = run_user_error(["envelope", "--dataset", str(tiny_h5), "--out", str(tmp_path / "env.txt")], capsys)
    assert "env.txt: unknown figure format '.txt'" in err
    assert not (tmp_path / "p.txt").exists() and not (tmp_path / "env.txt").exists()


def test_a_sweep_checks_every_batch_against_its_env_before_the_first_cell(tiny_h5, tmp_path, capsys):
    # the tiny batch has Hopper's 11-dim observations; the second batch names Walker2d (17)
    toml = tmp_path / "s.toml"
    toml.write_text(f'name = "s"\nalgos = ["bc"]\n[train]\nupdates = 20\neval_every = 20\neval_episodes = 1\n'
                    f'[[batches]]\nenv = "Hopper-v5"\ndataset = "{tiny_h5}"\nname = "fits"\n'
                    f'[[batches]]\nenv = "Walker2d-v5"\ndataset = "{tiny_h5}"\nname = "wrong"\n')
    err = run_user_error(["sweep", "--config", str(toml), "--out", str(tmp_path / "o")], capsys)
    assert "batch wrong" in err and "11-dim observations, but Walker2d-v5" in err and "17-dim" in err
    assert not (tmp_path / "o").exists()


def write_run(d, config, returns):
    d.mkdir(parents=True)
    d.joinpath("config.json").write_text(json.dumps({"updates": 10 * len(returns), "resolved_env_id": "Hopper-v5",
                                                     "resolved_dataset": "b.h5", **config}))
    rows = [f"{10 * (i + 1)},{r},0.0" for i, r in enumerate(returns)]
    d.joinpath("metrics.csv").write_text("update,return_mean,return_std\n" + "\n".join(rows) + "\n")
    return d


def test_plot_and_report_keep_runs_of_other_settings_apart_and_refuse_a_seed_given_twice(tmp_path, monkeypatch):
    runs = [write_run(tmp_path / f"f{f}-s{s}", {"algo": "bail", "seed": s, "selection": {"fraction": f}},
                      [100.0 * f + s, 200.0 * f + s]) for f in (0.1, 0.25) for s in (0, 1)]
    drawn = {}
    monkeypatch.setattr(bail.report.figures, "plot_curves", lambda panels, *a, **k: drawn.update(panels))
    plot_runs(runs, tmp_path / "c.png")
    curves = drawn["b (Hopper-v5)"]
    assert sorted(curves) == ["BAIL (selection.fraction 0.1) (2 seeds)", "BAIL (selection.fraction 0.25) (2 seeds)"]
    # each the mean of its own seeds (0.1: 10 and 11 → 10.5), in a colour of its own
    np.testing.assert_allclose(curves["BAIL (selection.fraction 0.1) (2 seeds)"][1], [10.5, 20.5])
    np.testing.assert_allclose(curves["BAIL (selection.fraction 0.25) (2 seeds)"][1], [25.5, 50.5])
    assert len({c[3] for c in curves.values()}) == 2
    report_runs(runs, tmp_path / "report")
    md = (tmp_path / "report" / "table1.md").read_text()
    assert "bail (selection.fraction 0.1)" in md and "bail (selection.fraction 0.25)" in md
    assert "| 20.5 ± 0.5 (2) | 50.5 ± 0.5 (2) |" in md
    twice = write_run(tmp_path / "again", {"algo": "bail", "seed": 0, "selection": {"fraction": 0.1}}, [1.0, 2.0])
    for call in (lambda: plot_runs([runs[0], twice], tmp_path / "d.png"),
                 lambda: report_runs([runs[0], twice], tmp_path / "r2")):
        with pytest.raises(ConfigError, match="the same settings and seed 0"):
            call()


def test_a_report_of_runs_shows_their_batch_behaviour_and_every_column_figure(tmp_path):
    batch = hopper_like_batch()
    batch.attrs.update(final_policy_mean=559.6, final_policy_std=265.7)
    save_batch(batch, tmp_path / "b.h5")
    run = write_run(tmp_path / "r", {"algo": "bc", "seed": 0, "resolved_dataset": str(tmp_path / "b.h5")}, [1.0])
    written = report_runs([run], tmp_path / "report")
    assert "| Hopper-v5 | 559.6 ± 265.7 (1) |" in (tmp_path / "report" / "table1.md").read_text()
    assert tmp_path / "report" / "learning_curves.png" in written  # one column is enough


def test_report_and_dataset_say_what_they_expected(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    err = run_user_error(["report", str(tmp_path / "empty")], capsys)
    assert "not a run directory (no config.json)" in err and "sweep directory" in err
    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / "sweep.json").write_text("{}")
    assert "no finished runs" in run_user_error(["report", str(tmp_path / "sweep")], capsys)
    err = run_user_error(["train", "--dataset", str(tmp_path / "empty"), "--out", str(tmp_path / "r")], capsys)
    assert "empty: is a directory; a batch is a file" in err


def test_selected_pairs_are_not_trained_as_episodes(tmp_path, capsys):
    batch = hopper_like_batch()
    batch.attrs.update(selection={"algo": "bail", "rule": "border"}, source="batch.h5")
    save_batch(batch, tmp_path / "selected.h5")
    for algo in ("bail", "pbc", "progressive"):
        err = run_user_error(["train", "--dataset", str(tmp_path / "selected.h5"), "--algo", algo,
                              "--out", str(tmp_path / algo), *SHORT], capsys)
        assert "which are not episodes" in err and "(batch.h5)" in err and "--algo bc" in err
        assert not (tmp_path / algo).exists()
    run_ok(["train", "--dataset", str(tmp_path / "selected.h5"), "--algo", "bc", "--bc.hidden", "16",
            "--out", str(tmp_path / "bc"), *SHORT], capsys)


def test_resume_says_where_it_starts_and_starts_a_run_that_saved_nothing(tiny_h5, tmp_path, capsys, monkeypatch):
    run = tmp_path / "r"
    argv = ["train", "--dataset", str(tiny_h5), "--algo", "bc", "--bc.hidden", "16", "--updates", "20",
            "--eval-every", "20", "--episodes", "1", "--out", str(run)]
    def killed(*args, **kwargs):
        raise KeyboardInterrupt
    with monkeypatch.context() as m:  # killed while its dataset loads
        m.setattr(bail.train, "prepare_batch", killed)
        assert main(argv) == 130
    assert run.is_dir() and not any(run.iterdir())
    capsys.readouterr()
    assert main([*argv, "--resume"]) == 0  # a retry loop's --resume starts it
    assert f"nothing is saved in {run} yet: starting the run" in capsys.readouterr().err
    assert (run / "policy.safetensors").exists()
    assert main(["train", "--resume", "--out", str(run)]) == 0
    out = capsys.readouterr().out
    assert f"{run}: the run is finished (20 updates): nothing to train" in out and "compiling" not in out
    assert main(["train", "--resume", "--out", str(run), "--updates", "40"]) == 0
    assert "resuming at update 20 of 40" in capsys.readouterr().out
    # a mistyped --out is not a run to start
    assert "no such run directory" in run_user_error(["train", "--resume", "--out", str(tmp_path / "typo")], capsys)
    assert not (tmp_path / "typo").exists()


def test_the_envelope_says_when_whole_epochs_pass_its_budget(tiny_h5, tmp_path, capsys):
    # 3000 points, 20 % held out: 2400 to train on, 2 minibatches of 1000 an epoch; 5 updates take
    # 3 epochs, 6 updates
    base = ["envelope", "--dataset", str(tiny_h5), "--selection.envelope.hidden", "16", "--out",
            str(tmp_path / "e.png")]
    for budget, said in ((5, "6 updates (the budget of 5, rounded up to whole epochs)"), (6, "6 updates of at most 6")):
        assert main([*base, "--selection.envelope.max-updates", str(budget)]) == 0
        assert f"envelope: stopped after {said}," in capsys.readouterr().out


def test_counts_are_singular_when_they_are_one_and_normalized_is_accepted(tiny_h5, tmp_path, capsys):
    out = run_ok(["train", "--dataset", str(tiny_h5), "--algo", "bc", "--bc.hidden", "16", "--out",
                  str(tmp_path / "r"), *SHORT], capsys)
    assert "over 1 episode," in out
    out = run_ok(["evaluate", "--policy", str(tmp_path / "r")], capsys)
    assert "over 1 episode (seed " in out
    args = build_parser("plot").parse_args(["plot", "r", "--normalized"])
    assert args.normalised


def test_select_help_lists_only_the_settings_select_uses(capsys):
    # the selection's own, and the minibatch a selection must not fall below; not the training's
    assert main(["select", "--help"]) == 0
    text = capsys.readouterr().out
    assert "--selection.fraction" in text and "--pbc.fraction" in text and "--bc.batch-size" in text
    assert "--bc.hidden" not in text and "--bc.lr" not in text and "--td3bc." not in text


def test_bail_fit_names_its_temporary_directory_even_when_quiet(tiny_h5, capsys):
    result = bail.fit(str(tiny_h5), algo="bc", updates=20, eval_every=20, eval_episodes=1, progress=False,
                      bc={"hidden": [16]})
    assert f"bail.fit: run directory {result.out}, a new temporary directory" in capsys.readouterr().err
    shutil.rmtree(result.out)


def test_more_workers_than_cores_is_warned(tmp_path):
    spec = {"name": "w", "algos": ["bc"], "batches": [{"env": "Hopper-v5", "dataset": str(tmp_path / "none.h5")}]}
    with warnings.catch_warnings(record=True) as caught, pytest.raises(DatasetError, match="no such file"):
        warnings.simplefilter("always")
        run_sweep(sweep_from_spec(spec, tmp_path / "o"), tmp_path / "o", workers=cores() + 1, log=lambda _: None)
    assert any(f"--workers {cores() + 1} on " in str(w.message) for w in caught)


def test_an_unfinished_run_offers_its_snapshot(tiny_h5, tmp_path, capsys, monkeypatch):
    run = tmp_path / "r"
    real, calls = bail.evaluations.evaluate, []

    def evaluate_then_die(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)
    with monkeypatch.context() as m:
        m.setattr(bail.evaluations, "evaluate", evaluate_then_die)
        assert main(["train", "--dataset", str(tiny_h5), "--algo", "bc", "--bc.hidden", "16", "--updates", "40",
                     "--eval-every", "20", "--episodes", "1", "--quiet", "--out", str(run)]) == 130
    capsys.readouterr()
    err = run_user_error(["evaluate", "--policy", str(run)], capsys)
    assert f"bail train --resume --out {run}, or evaluate the state it saved then with: bail evaluate --policy " \
           f"{run} --snapshot" in err
    assert "give the run directory" in run_user_error(
        ["evaluate", "--policy", str(run / "state.safetensors"), "--snapshot"], capsys)
    (run / "state.safetensors").unlink()
    assert "has not reached its first" in run_user_error(["evaluate", "--policy", str(run), "--snapshot"], capsys)


def test_a_sweep_of_one_cell_says_cell(tiny_h5, tmp_path, capsys):
    toml = tmp_path / "s.toml"
    toml.write_text(f'name = "s"\nalgos = ["bc"]\n[train]\nupdates = 20\neval_every = 20\neval_episodes = 1\n'
                    f'bc = {{ hidden = [16] }}\n[[batches]]\nenv = "Hopper-v5"\ndataset = "{tiny_h5}"\nname = "b"\n')
    out = run_ok(["sweep", "--config", str(toml), "--out", str(tmp_path / "o")], capsys)
    assert "sweep s: 1 cell to run, 0 already finished" in out and "ran 1 cell, 0 were already finished" in out
    out = run_ok(["sweep", "--config", str(toml), "--out", str(tmp_path / "o")], capsys)
    assert "ran 0 cells, 1 was already finished" in out
