"""`bail sweep` and `bail report`: grid parsing, resuming, the local backend, the report (the Ray
backend, with a worker that dies, is in tests/test_faults.py)."""

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import run_ok
from safetensors.numpy import save_file

from bail.cli import main
from bail.errors import BailError, ConfigError
from bail.report import behaviour_stats, report
from bail.sweep.grid import sweep_from_spec
from bail.sweep.runner import run_sweep, sweep_status

TRAIN = {"updates": 40, "eval_every": 20, "eval_episodes": 1}


def spec(dataset, algos=("bail", "bc"), seeds=(0,), **extra):
    fits = {"selection": {"envelope": {"max_updates": 400}}} if {"bail", "no-clip"} & set(algos) else {}
    return {"name": "t", "seeds": list(seeds), "algos": list(algos), "train": {**TRAIN, **fits},
            "variants": {"no-clip": {"algo": "bail", "clip": False}},
            "batches": [{"env": "Hopper-v5", "dataset": str(dataset), "name": "tiny"}], **extra}


def write_toml(path, text):
    path.write_text(text)
    return path


def test_grid_expands_batches_algos_and_seeds(tmp_path):
    s = {"seeds": [0, 1], "algos": ["bail", "no-clip", "bcq"], "variants": {"no-clip": {"algo": "bail", "clip": False}},
         "batches": [{"env": "Hopper-v5", "agent": "ddpg", "steps": 500, "seeds": [0, 1]},
                     {"env": "Walker2d-v5", "dataset": "shipped", "name": "w"}]}
    sweep = sweep_from_spec(s, tmp_path)
    assert [c.batch for c in sweep.collect] == ["Hopper-v5-ddpg-sigma0.5-b0", "Hopper-v5-ddpg-sigma0.5-b1"]
    assert len(sweep.train) == 3 * 2 * 3
    cell = next(t for t in sweep.train if t.variant == "no-clip" and t.seed == 1 and t.batch == "w")
    assert cell.config.algo == "bail" and not cell.config.selection.envelope.clip
    assert cell.out == tmp_path / "runs" / "w" / "no-clip" / "s1" and cell.needs is None
    assert all(t.needs == t.batch for t in sweep.train if t.batch.startswith("Hopper"))


def test_dataset_paths_may_start_with_the_home_directory(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    sweep = sweep_from_spec(spec("~/study/batches/b.h5", algos=("bc",)), tmp_path)
    assert sweep.train[0].config.dataset == str(tmp_path / "home" / "study" / "batches" / "b.h5")
    assert sweep_from_spec(spec("minari:x/y-v0", algos=("bc",)), tmp_path).train[0].config.dataset == "minari:x/y-v0"


def test_a_variant_may_have_its_own_seeds(tmp_path):
    s = {"seeds": [0, 1, 2], "algos": ["bail", "bcq"], "variants": {"bcq": {"algo": "bcq", "seeds": [7]}},
         "batches": [{"env": "Hopper-v5", "dataset": "shipped", "name": "h"}]}
    cells = [(t.variant, t.seed, t.config.algo) for t in sweep_from_spec(s, tmp_path).train]
    assert cells == [("bail", 0, "bail"), ("bail", 1, "bail"), ("bail", 2, "bail"), ("bcq", 7, "bcq")]


@pytest.mark.parametrize("bad, message", [
    ({"algos": ["nope"]}, "algos must list"),
    ({"variants": {"v": {"algo": "bail", "seeds": []}}}, "seeds must be"),
    ({"variants": {"v": {"algo": "bail", "seeds": [True]}}}, "seeds must be"),
    ({"train": {"updatez": 3}}, "unknown key"),
    ({"variants": {"v": {"algo": "bail", "clipp": 1}}}, "unknown key"),
    ({"variants": {"v": {"algo": "zzz"}}}, "algo must be one of"),
    ({"seeds": []}, "seeds must be"),
    ({"batches": []}, "at least one"),
    ({"batches": [{"agent": "ddpg"}]}, "env is required"),
    ({"batches": [{"env": "Hopper-v5", "dataset": "a"}, {"env": "Hopper-v5", "dataset": "b/a"}]}, "both named"),
    ({"batches": [{"env": "Hopper-v5", "dataset": "a", "steps": 5}]}, "no collection keys"),
    ({"batches": [{"env": "Hopper-v5", "steps": -5}]}, "steps must be positive"),
    ({"batches": [{"env": "Hopper-v5", "agent": "ppo"}]}, "agent must be one of"),
    ({"batches": [{"env": "NoSuchEnv-v0"}]}, "NoSuchEnv"),
    ({"algos": ["bail", "bc"], "baseline": "bcq"}, "baseline, the column the report compares"),
])
def test_grid_rejects_malformed_specs(tmp_path, bad, message):
    s = {"batches": [{"env": "Hopper-v5", "dataset": "x.h5"}], **bad}
    with pytest.raises(BailError, match=message):
        sweep_from_spec(s, tmp_path)


def test_cli_sweep_errors_are_one_line(tmp_path, capsys):
    assert main(["sweep", "--config", str(tmp_path / "missing.toml")]) == 2
    bad = write_toml(tmp_path / "bad.toml", "name = [\n")
    assert main(["sweep", "--config", str(bad)]) == 2
    assert main(["report", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("bail: error:") for line in err)


def test_local_sweep_then_report_and_resume(tiny_h5, tmp_path):
    out = tmp_path / "exp"
    sweep = sweep_from_spec(spec(tiny_h5, algos=("bail", "bc", "no-clip")), out)
    summary = run_sweep(sweep, out, log=lambda _: None)
    assert (summary.ran, summary.skipped, summary.failed) == (3, 0, [])
    for cell in sweep.train:
        assert (cell.out / "policy.safetensors").exists()
    stamps = {c.out: (c.out / "policy.safetensors").stat().st_mtime_ns for c in sweep.train}
    again = run_sweep(sweep, out, log=lambda _: None)
    assert (again.ran, again.skipped) == (0, 3)
    assert stamps == {c.out: (c.out / "policy.safetensors").stat().st_mtime_ns for c in sweep.train}

    written = {p.name for p in report(out)}
    assert {"table1.md", "table1.csv", "ablation_clipping.png", "envelope_tiny.png"} <= written
    table = (out / "report" / "table1.md").read_text()
    finals = [float(list(csv.DictReader((c.out / "metrics.csv").read_text().splitlines()))[-1]["return_mean"])
              for c in sweep.train if c.variant == "bail"]
    assert f"{np.mean(finals):.1f} ± 0.0" in table


def test_a_different_sweep_in_the_same_directory_is_refused(tiny_h5, tmp_path):
    out = tmp_path / "exp"
    run_sweep(sweep_from_spec(spec(tiny_h5, algos=("bc",)), out), out, log=lambda _: None)
    with pytest.raises(ConfigError, match="different sweep"):
        run_sweep(sweep_from_spec(spec(tiny_h5, algos=("bail",)), out), out, log=lambda _: None)


def test_a_longer_sweep_extends_the_runs_copied_in_from_a_shorter_one(tiny_h5, tmp_path):
    short, longer, fresh = tmp_path / "short", tmp_path / "long", tmp_path / "fresh"
    run_sweep(sweep_from_spec(spec(tiny_h5, algos=("bc",)), short), short, log=lambda _: None)
    shutil.copytree(short / "runs", longer / "runs")
    twice = spec(tiny_h5, algos=("bc",))
    twice["train"] = {**TRAIN, "updates": 80}
    sweep = sweep_from_spec(twice, longer)
    assert [state for state, _ in sweep_status(sweep, longer)] == ["started, 40 of 80 updates"]
    assert run_sweep(sweep, longer, log=lambda _: None).ran == 1
    run_sweep(sweep_from_spec(twice, fresh), fresh, log=lambda _: None)
    run = Path("runs") / "tiny" / "bc" / "s0"
    assert len((longer / run / "metrics.csv").read_text().splitlines()) == 1 + 4
    assert (longer / run / "metrics.csv").read_text() == (fresh / run / "metrics.csv").read_text()
    assert json.loads((longer / run / "config.json").read_text())["updates"] == 80


def test_a_longer_sweep_refuses_copied_in_runs_it_cannot_extend_before_any_work(tiny_h5, tmp_path):
    short, longer = tmp_path / "short", tmp_path / "long"
    iql = spec(tiny_h5, algos=("iql",))
    iql["train"] = {**TRAIN, "iql": {"hidden": [32, 32]}}
    run_sweep(sweep_from_spec(iql, short), short, log=lambda _: None)
    shutil.copytree(short / "runs", longer / "runs")
    before = {p: p.read_bytes() for p in (longer / "runs").rglob("*") if p.is_file()}
    iql["train"]["updates"] = 80
    with pytest.raises(ConfigError, match="cannot be extended to them: the actor's cosine"):
        run_sweep(sweep_from_spec(iql, longer), longer, log=lambda _: None)
    assert {p: p.read_bytes() for p in (longer / "runs").rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in longer.iterdir()) == ["runs"]


def test_report_is_reproduced_from_the_small_files_alone(tiny_h5, tmp_path):
    out = tmp_path / "exp"
    run_sweep(sweep_from_spec(spec(tiny_h5, seeds=(0, 1)), out), out, log=lambda _: None)
    report(out)
    copy = tmp_path / "copy"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns("*.safetensors", "report"))
    report(copy)
    for name in ("table1.md", "table1.csv"):
        assert (copy / "report" / name).read_text() == (out / "report" / name).read_text()
    md = (out / "report" / "table1.md").read_text()
    assert "| Hopper-v5 |" in md and "(2) |" in md  # every cell carries its number of runs: 2 seeds
    assert "## Interquartile mean" in md
    from bail.report import plot_runs
    runs = out / "runs" / "tiny"
    png = plot_runs([runs / "bail" / "s0", runs / "bail" / "s1", runs / "bc" / "s0"], tmp_path / "curves.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    with pytest.raises(BailError, match="not a run directory"):
        plot_runs([tmp_path], tmp_path / "x.png")


def test_behaviour_stats_pool_the_final_evaluations():
    # two batches whose final evaluations were [1, 3] and [5, 7]: mean 4, population std sqrt(5)
    m, s = behaviour_stats([{"final_policy_mean": 2.0, "final_policy_std": 1.0},
                            {"final_policy_mean": 6.0, "final_policy_std": 1.0}])
    assert m == pytest.approx(4.0) and s == pytest.approx(np.std([1, 3, 5, 7]))


def test_sweep_with_a_collected_batch_and_two_workers(tmp_path):
    toml = write_toml(tmp_path / "s.toml", """
name = "c"
seeds = [0, 1]
algos = ["bc"]
[train]
updates = 30
eval_every = 30
eval_episodes = 1
[[batches]]
env = "Hopper-v5"
agent = "ddpg"
steps = 300
start_steps = 100
""")
    out = tmp_path / "c"
    assert main(["sweep", "--config", str(toml), "--out", str(out), "--workers", "2"]) == 0
    info = json.loads((out / "batches" / "Hopper-v5-ddpg-sigma0.5-b0.json").read_text())
    assert info["transitions"] == 300 and "final_policy_mean" in info
    assert all((out / "runs" / "Hopper-v5-ddpg-sigma0.5-b0" / "bc" / f"s{s}" / "policy.safetensors").exists()
               for s in (0, 1))


def test_a_collection_cell_run_alone_stores_its_batch_attributes(tmp_path):
    from bail.sweep.worker import run_cell
    sweep = sweep_from_spec({"algos": ["bc"], "batches": [{"env": "Hopper-v5", "steps": 300, "start_steps": 100}]},
                            tmp_path)
    ok, summary, _ = run_cell(sweep.collect[0])
    assert ok, summary
    info = json.loads((tmp_path / "batches" / "Hopper-v5-ddpg-sigma0.5-b0.json").read_text())
    assert info["transitions"] == 300 and info["agent"] == "ddpg" and "final_policy_mean" in info


def test_killed_sweep_resumes_without_redoing_finished_cells(tiny_h5, tmp_path, capsys):
    toml_lines = ['name = "k"', "seeds = [0, 1, 2, 3]", 'algos = ["bc"]', "[train]", "updates = 400",
                  "eval_every = 100", "eval_episodes = 1", "[[batches]]", 'env = "Hopper-v5"',
                  f'dataset = "{tiny_h5}"', 'name = "tiny"']
    toml = write_toml(tmp_path / "k.toml", "\n".join(toml_lines) + "\n")
    out = tmp_path / "k"
    cmd = [sys.executable, "-m", "bail.cli", "sweep", "--config", str(toml), "--out", str(out)]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL)
    first = out / "runs" / "tiny" / "bc" / "s0" / "policy.safetensors"
    deadline = time.time() + 120
    while not first.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert first.exists()
    stamp = first.stat().st_mtime_ns
    done = run_ok(["sweep", "--config", str(toml), "--out", str(out)], capsys)
    assert "1 already finished" in done or "2 already finished" in done
    assert first.stat().st_mtime_ns == stamp
    assert all((out / "runs" / "tiny" / "bc" / f"s{i}" / "policy.safetensors").exists() for i in range(4))


EXPERIMENTS = sorted((Path(__file__).parent.parent / "experiments").glob("*.toml"))


@pytest.mark.parametrize("path", EXPERIMENTS, ids=[p.stem for p in EXPERIMENTS])
def test_shipped_experiment_configs_parse(path, tmp_path):
    from bail.sweep.grid import read_sweep
    sweep, name = read_sweep(path, tmp_path), path.stem
    assert sweep.name == name and sweep.train
    own = {"beyond": {"bail", "bc", "ens-min"}, "beyond_td3": {"bail", "bc", "ens-min"},
           "peers": {"bail", "bc", "td3bc"}, "peers_1m": {"bail", "bc", "td3bc"}, "fidelity_walker": {"iql"},
           "paper_claims_300k": {"bail", "bcq"}, "peers_ablation": {"bail-paper", "bail-td3bc", "td3bc-bail-net"},
           "recommend": {"bail-paper", "bail-td3bc", "iql", "pbc"}}.get(name, {"bail", "bc", "bcq"})
    assert {t.variant for t in sweep.train} >= own


def test_bad_inputs_to_sweep_and_report_fail_in_one_line_and_write_nothing(tmp_path, capsys):
    missing = write_toml(tmp_path / "m.toml", f'[[batches]]\nenv = "Hopper-v5"\ndataset = "{tmp_path / "no.h5"}"\n')
    assert main(["sweep", "--config", str(missing), "--out", str(tmp_path / "m")]) == 2
    assert not (tmp_path / "m").exists()
    run = tmp_path / "exp" / "runs" / "b" / "bail" / "s0"
    run.mkdir(parents=True)
    (run / "config.json").write_text('{"seed": 0}')
    (run / "metrics.csv").write_text("x,return_mean\n1,2\n")
    assert main(["report", str(tmp_path / "exp")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("bail: error:") for line in err)


def test_status_lists_each_cell_and_writes_nothing(tiny_h5, tmp_path, capsys):
    toml = write_toml(tmp_path / "s.toml", f"""name = "s"
seeds = [0, 1]
algos = ["bc", "bcq"]
[train]
updates = 40
[[batches]]
env = "Hopper-v5"
steps = 500
[[batches]]
env = "Hopper-v5"
dataset = "{tiny_h5}"
name = "tiny"
""")
    out = tmp_path / "exp"
    # the files by which a sweep knows a cell's state (docs/design.md §8): a collection's
    # checkpoint, a run's policy (finished) or its config.json (started, metrics so far)
    (out / "batches").mkdir(parents=True)
    save_file({"x": np.zeros(1)}, str(out / "batches" / "Hopper-v5-ddpg-sigma0.5-b0.h5.ckpt"), metadata={"t": "300"})
    (out / "runs" / "tiny" / "bc" / "s1").mkdir(parents=True)
    (out / "runs" / "tiny" / "bc" / "s1" / "policy.safetensors").write_bytes(b"")
    started = out / "runs" / "tiny" / "bcq" / "s0"
    started.mkdir(parents=True)
    (started / "config.json").write_text("{}")
    (started / "metrics.csv").write_text("update,return_mean,return_std\n20,1.5,0.0\n")
    copied = out / "runs" / "tiny" / "bcq" / "s1"  # two evaluations and no state.safetensors: a copy
    copied.mkdir(parents=True)
    (copied / "config.json").write_text("{}")
    (copied / "metrics.csv").write_text("update,return_mean,return_std\n20,1.5,0.0\n40,2.5,0.0\n")
    before = sorted(p.relative_to(out) for p in out.rglob("*"))

    assert main(["sweep", "--config", str(toml), "--out", str(out), "--status"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split("  ")[0].strip() for line in lines[:-1]] == [
        "started, 300 of 500 steps", "to do", "to do", "to do", "to do",  # the collection, then BCQ before BC
        "started, 20 of 40 updates",
        "refused, 2 evaluations without their state.safetensors (a copy of a run's small files?)", "to do", "done"]
    assert [line.split("  ")[-1].strip() for line in lines[:-1]] == [
        "collect Hopper-v5-ddpg-sigma0.5-b0", "train Hopper-v5-ddpg-sigma0.5-b0/bcq/s0",
        "train Hopper-v5-ddpg-sigma0.5-b0/bcq/s1", "train Hopper-v5-ddpg-sigma0.5-b0/bc/s0",
        "train Hopper-v5-ddpg-sigma0.5-b0/bc/s1", "train tiny/bcq/s0", "train tiny/bcq/s1", "train tiny/bc/s0",
        "train tiny/bc/s1"]
    assert lines[-1] == f"sweep s in {out}: 1 done, 2 started, 1 refused, 5 to do, of 9 cells"
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    # --batch: the cells of the named batches alone; an unknown name is one line, exit 2
    assert main(["sweep", "--config", str(toml), "--out", str(out), "--status", "--batch", "tiny"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split("  ")[-1].strip() for line in lines[:-1]] == [
        "train tiny/bcq/s0", "train tiny/bcq/s1", "train tiny/bc/s0", "train tiny/bc/s1"]
    assert main(["sweep", "--config", str(toml), "--out", str(out), "--status", "--batch", "tiny", "--seed", "1"]) == 0
    assert [line.split("  ")[-1].strip() for line in capsys.readouterr().out.splitlines()[:-1]] == [
        "train tiny/bcq/s1", "train tiny/bc/s1"]
    # --algo: the training cells of the named columns alone, the collections of the batches kept
    assert main(["sweep", "--config", str(toml), "--out", str(out), "--status", "--algo", "bc", "--seed", "0"]) == 0
    assert [line.split("  ")[-1].strip() for line in capsys.readouterr().out.splitlines()[:-1]] == [
        "collect Hopper-v5-ddpg-sigma0.5-b0", "train Hopper-v5-ddpg-sigma0.5-b0/bc/s0", "train tiny/bc/s0"]
    assert main(["sweep", "--config", str(toml), "--out", str(out), "--algo", "bail"]) == 2
    assert capsys.readouterr().err.strip() == "bail: error: no column 'bail' in sweep s; its algos are bc, bcq"
    assert main(["sweep", "--config", str(toml), "--out", str(out), "--seed", "7"]) == 2
    assert "no training seed 7 in sweep s; its seeds are 0, 1" in capsys.readouterr().err
    assert main(["sweep", "--config", str(toml), "--out", str(out), "--batch", "nope"]) == 2
    assert capsys.readouterr().err.strip() == (
        "bail: error: no batch 'nope' in sweep s; its batches are Hopper-v5-ddpg-sigma0.5-b0, tiny")
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    (out / "sweep.json").write_text('{"name": "another"}')
    assert main(["sweep", "--config", str(toml), "--out", str(out), "--status"]) == 2
    assert "holds a different sweep" in capsys.readouterr().err


def test_a_sweep_runs_one_batch_while_another_is_missing(tiny_h5, tmp_path):
    sweep = sweep_from_spec({**spec(tiny_h5, algos=("bc",)), "batches": [
        {"env": "Hopper-v5", "dataset": str(tmp_path / "not-yet.h5"), "name": "later"},
        {"env": "Hopper-v5", "dataset": str(tiny_h5), "name": "tiny"}]}, tmp_path / "exp")
    with pytest.raises(BailError):
        run_sweep(sweep, tmp_path / "exp", log=lambda line: None)
    summary = run_sweep(sweep.only(["tiny"]), tmp_path / "exp", log=lambda line: None)
    assert (summary.ran, summary.failed) == (1, [])
    assert sorted(p.name for p in (tmp_path / "exp" / "runs").iterdir()) == ["tiny"]
    assert json.loads((tmp_path / "exp" / "sweep.json").read_text())["batches"][0]["name"] == "later"


def test_cells_are_scheduled_batch_by_batch_costliest_first(tmp_path):
    from bail.sweep.runner import _schedule
    s = {"algos": ["bc", "progressive", "ens", "bcq"],
         "variants": {"ens": {"algo": "bail", "selection": {"envelope": {"ensemble": 5}}}},
         "batches": [{"env": "Hopper-v5", "steps": 500}, {"env": "Walker2d-v5", "steps": 500}]}
    sweep = sweep_from_spec(s, tmp_path)
    cells = sorted([*sweep.train, *sweep.collect], key=_schedule(sweep))
    # a BCQ update ≈ 20 BC updates; five envelopes ≈ 4 cells of one; progressive ≈ 5 (runner.py)
    assert [c.label for c in cells] == [
        f"{kind} {env}-v5-ddpg-sigma0.5-b0{variant}" for env in ("Hopper", "Walker2d") for kind, variant in
        [("collect", ""), ("train", "/bcq/s0"), ("train", "/progressive/s0"), ("train", "/ens/s0"), ("train", "/bc/s0")]]


def test_interquartile_mean_and_its_interval():
    from bail.report import iqm_ci
    iqm, low, high = iqm_ci(np.array([1.0, 2.0, 3.0, 10.0, 11.0]))  # trims 1 at each end: mean(2, 3, 10)
    assert iqm == 5.0 and 1.0 <= low <= iqm <= high <= 11.0 and low < high
    assert iqm_ci(np.array([1.0, 2.0, 3.0, 100.0]))[0] == 2.5  # mean(2, 3)
    assert iqm_ci(np.array([7.0])) == (7.0, 7.0, 7.0)


def test_second_half_is_the_mean_and_std_after_half_the_updates():
    from bail.report import second_half
    updates = np.array([10, 20, 30, 40, 50, 60])
    # after 30 updates (half of 60): 40, 50, 60 → returns 4, 8, 0: mean 4, std √(32/3)
    mean, std = second_half(updates, np.array([100.0, 0.0, 5.0, 4.0, 8.0, 0.0]))
    assert mean == pytest.approx(4.0) and std == pytest.approx(np.sqrt(32 / 3))
    assert second_half(np.array([5]), np.array([3.0])) == (3.0, 0.0)


def test_second_half_trend_is_the_fitted_line_over_the_second_half():
    from bail.report import second_half_trend
    updates = np.array([10, 20, 30, 40, 50, 60])
    # after 30 updates: (40, 4), (50, 8), (60, 0); x̄ = 50, ȳ = 4; Σ(x−x̄)(y−ȳ) = −40, Σ(x−x̄)² = 200:
    # −0.2 a update, times the second half's 30 updates: −6; the first half's 100 plays no part
    assert second_half_trend(updates, np.array([100.0, 0.0, 5.0, 4.0, 8.0, 0.0]))[0] == pytest.approx(-6.0)
    assert second_half_trend(updates, np.array([0.0, 0.0, 0.0, 7.0, 7.0, 7.0]))[0] == pytest.approx(0.0, abs=1e-9)
    assert second_half_trend(np.array([5, 10]), np.array([3.0, 9.0]))[0] == 0.0  # one evaluation after half


def test_a_batch_entry_passes_the_ddpg_output_initialisation_and_names_the_batch_by_it(tmp_path):
    sweep = sweep_from_spec({"algos": ["bc"], "batches": [
        {"env": "Hopper-v5", "steps": 300, "ddpg_output_init": "torch", "seeds": [1]},
        {"env": "Hopper-v5", "steps": 300, "seeds": [1]}]}, tmp_path)
    torch_cell, default_cell = sweep.collect
    assert torch_cell.config.ddpg_output_init == "torch" and default_cell.config.ddpg_output_init == "small"
    assert (torch_cell.batch, default_cell.batch) == ("Hopper-v5-ddpg-sigma0.5-torch-b1", "Hopper-v5-ddpg-sigma0.5-b1")
    with pytest.raises(ConfigError, match="ddpg_output_init is a setting of the ddpg agent"):
        sweep_from_spec({"algos": ["bc"], "batches": [{"env": "Hopper-v5", "agent": "td3",
                                                       "ddpg_output_init": "torch"}]}, tmp_path)
    with pytest.raises(ConfigError, match="takes no collection keys"):
        sweep_from_spec({"algos": ["bc"], "batches": [{"env": "Hopper-v5", "dataset": "shipped",
                                                       "ddpg_output_init": "torch"}]}, tmp_path)
