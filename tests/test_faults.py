"""Faults: runs stopped at every stage resume to the uninterrupted result, a full disk fails in
one line and leaves the previous files intact, written files have the usual mode, a sweep
directory is used by one sweep at a time, and a cell whose worker dies (local pool or Ray) is
retried."""

import errno
import os
import re
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import hopper_like_batch, run_ok

import bail.evaluations
import bail.nets
import bail.selection.pipeline
import bail.train
from bail.algos.registry import configure
from bail.cli import main
from bail.data import save_batch
from bail.errors import CheckpointError, ConfigError
from bail.files import write_text
from bail.nets import load_tensors, save_tensors
from bail.sweep.grid import sweep_from_spec
from bail.sweep.runner import LOCK_FILE, run_sweep, sweep_lock
from bail.train import train

# a short envelope fit: these tests are about the files, not the fit
FIT = {"hidden": (32, 32), "max_updates": 60, "patience_updates": 40, "val_every": 20}
ARGS = ["--updates", "40", "--eval-every", "20", "--episodes", "1", "--quiet",
        *(a for k, v in FIT.items() for a in (f"--selection.envelope.{k.replace('_', '-')}", *map(str, v if isinstance(v, tuple) else (v,))))]


class Killed(BaseException):
    """Stands for SIGKILL in-process: none of bail's error handlers catches it."""


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A tiny batch and the run directory of its uninterrupted BAIL run."""
    root = tmp_path_factory.mktemp("faults")
    save_batch(hopper_like_batch(), root / "tiny.h5")
    assert main(["train", "--dataset", str(root / "tiny.h5"), "--out", str(root / "ref"), *ARGS]) == 0
    return root / "tiny.h5", root / "ref"


def config(dataset):
    return configure(({"dataset": str(dataset), "updates": 40, "eval_every": 20, "eval_episodes": 1,
                       "selection": {"envelope": dict(FIT)}}, "test"))


def assert_same_run(run, ref):
    assert (run / "metrics.csv").read_bytes() == (ref / "metrics.csv").read_bytes()
    got, want = load_tensors(run / "policy.safetensors")[0], load_tensors(ref / "policy.safetensors")[0]
    assert got.keys() == want.keys() and all(np.array_equal(got[k], want[k]) for k in want)
    rows = [line.split(",") for line in (run / "timings.csv").read_text().splitlines()[1:]]
    assert [r[0] for r in rows] == ["20", "40"]  # continued, not restarted
    assert [float(r[1]) for r in rows] == sorted(float(r[1]) for r in rows)
    assert not list(run.glob(".*.tmp"))


def kill_on_call(monkeypatch, target, name, n=1):
    """Make ``target.name`` raise Killed on its n-th call."""
    real, calls = getattr(target, name), []

    def fake(*args, **kwargs):
        calls.append(1)
        if len(calls) == n:
            raise Killed(name)
        return real(*args, **kwargs)
    monkeypatch.setattr(target, name, fake)


STAGES = {  # where the run is killed: (object, attribute, n-th call)
    "loading": (bail.train, "prepare_batch", 1),
    "envelope fit": (bail.selection.pipeline, "fit_envelope", 1),
    "first stretch": (bail.evaluations, "evaluate", 1),  # after the selection was saved
    "second stretch": (bail.evaluations, "evaluate", 2),
    "policy writing": (bail.nets.Policy, "save", 1),
}


@pytest.mark.parametrize("stage", STAGES)
def test_run_killed_at_each_stage_resumes_to_the_same_result(data, tmp_path, monkeypatch, stage):
    dataset, ref = data
    run = tmp_path / "run"
    with monkeypatch.context() as m:
        kill_on_call(m, *STAGES[stage])
        with pytest.raises(Killed):
            train(config(dataset), run, progress=False)
    if stage == "loading":  # nothing saved but the empty directory: --resume says so, the same command starts again
        assert run.is_dir() and not any(run.iterdir())
        with pytest.raises(CheckpointError, match="nothing to resume.*without --resume"):
            train(None, run, progress=False, resume=True)
        train(config(dataset), run, progress=False)
    else:
        if stage != "envelope fit":  # the saved selection is reused, not fitted again
            assert (run / "selection.safetensors").exists()
            monkeypatch.setattr(bail.selection.pipeline, "fit_envelope", lambda *a, **k: pytest.fail("refitted"))
        train(None, run, progress=False, resume=True)
    assert_same_run(run, ref)


def test_bad_input_found_by_the_selection_leaves_no_run_directory(tmp_path):
    path = tmp_path / "one.h5"
    save_batch(hopper_like_batch(m=1), path)
    with pytest.raises(ConfigError, match="fewer than a minibatch"):
        train(config(path), tmp_path / "r", progress=False)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("k", [1, 4, 7, 9, 11])
def test_full_disk_fails_in_one_line_and_the_run_resumes(data, tmp_path, monkeypatch, capsys, k):
    """The k-th file write of the run fails with ENOSPC (1 config.json, 2-3 envelope files,
    4 selection, 5-7 and 8-10 metrics, timings, state, 11 policy)."""
    dataset, ref = data
    run = tmp_path / "run"
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == k:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(src, dst)
    with monkeypatch.context() as m:
        m.setattr(os, "replace", replace)
        assert main(["train", "--dataset", str(dataset), "--out", str(run), *ARGS]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0] == f"bail: error: {calls[-1]}: cannot write ([Errno 28] No space left on device)"
    assert not list(run.glob(".*.tmp"))
    if (run / "metrics.csv").exists():  # the previous version, intact
        assert (ref / "metrics.csv").read_text().startswith((run / "metrics.csv").read_text())
    if (run / "state.safetensors").exists():
        load_tensors(run / "state.safetensors")
    resume = ["--resume"] if (run / "config.json").exists() else ["--dataset", str(dataset), *ARGS]
    assert main(["train", "--out", str(run), *resume, "--quiet"]) == 0
    assert_same_run(run, ref)


def test_written_files_get_the_mode_of_a_normally_created_file(data, tmp_path):
    _, ref = data
    (tmp_path / "probe").write_text("")
    usual = stat.S_IMODE((tmp_path / "probe").stat().st_mode)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in ref.iterdir()}
    assert {"state.safetensors", "policy.safetensors", "selection.safetensors", "metrics.csv"} <= modes.keys()
    assert set(modes.values()) == {usual}, modes
    old = os.umask(0o027)
    try:  # checkpoints (train's and collect's .ckpt alike), text and batch files follow the umask
        save_tensors(tmp_path / "c.ckpt", {"x": np.zeros(2, np.float32)}, {})
        write_text(tmp_path / "t.csv", "x\n")
        save_batch(hopper_like_batch(m=10), tmp_path / "b.h5")
    finally:
        os.umask(old)
    assert {stat.S_IMODE((tmp_path / n).stat().st_mode) for n in ("c.ckpt", "t.csv", "b.h5")} == {0o640}


def sweep_spec(dataset, algos=("bc",)):
    return {"name": "t", "seeds": [0], "algos": list(algos), "train": {"updates": 20, "eval_every": 20,
                                                                      "eval_episodes": 1},
            "batches": [{"env": "Hopper-v5", "dataset": str(dataset), "name": "tiny"}]}


def test_a_second_sweep_on_a_directory_in_use_is_refused(data, tmp_path, capsys):
    dataset, _ = data
    out = tmp_path / "exp"
    toml = tmp_path / "s.toml"
    toml.write_text(f'name = "t"\nalgos = ["bc"]\n[train]\nupdates = 20\neval_every = 20\neval_episodes = 1\n'
                    f'[[batches]]\nenv = "Hopper-v5"\ndataset = "{dataset}"\nname = "tiny"\n')
    with sweep_lock(out):  # as a running sweep holds it
        assert main(["sweep", "--config", str(toml), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"bail: error: {out}: another sweep (process {os.getpid()}) is running in this "
                       "directory; wait for it to finish or stop it"]
        assert not (out / "runs").exists()
    assert not (out / LOCK_FILE).exists()  # released
    (out / LOCK_FILE).write_text("999999999\n")  # left by a sweep that was killed: taken over
    assert main(["sweep", "--config", str(toml), "--out", str(out)]) == 0
    assert (out / "runs" / "tiny" / "bc" / "s0" / "policy.safetensors").exists()
    assert not (out / LOCK_FILE).exists()


def test_ray_cell_whose_worker_dies_is_retried_and_resumes(data, tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    import bail.sweep.backends as backends
    from bail.sweep.worker import run_cell

    dataset, ref = data
    out, marks = tmp_path / "r", tmp_path / "marks"
    marks.mkdir()

    def dies_once(cell):  # sent to the worker by value; its first try dies after the first state
        import os

        import bail.rundir
        mark = marks / cell.label.replace("/", "_")
        if mark.exists():
            (mark.parent / (mark.name + ".resumed")).write_text(str((cell.out / "state.safetensors").exists()))
        else:
            mark.touch()
            save = bail.rundir.save_tensors

            def save_then_die(path, *args, **kwargs):
                save(path, *args, **kwargs)
                if path.name == "state.safetensors":
                    os._exit(1)
            bail.rundir.save_tensors = save_then_die
        return run_cell(cell)

    def always_dies(cell):
        import os
        os._exit(1)

    monkeypatch.setattr(backends, "run_cell", dies_once)
    sweep = sweep_from_spec({**sweep_spec(dataset, algos=("bail", "bc")), "train": {
        "updates": 40, "eval_every": 20, "eval_episodes": 1, "selection": {"envelope": dict(FIT)}}}, out)
    try:
        summary = run_sweep(sweep, out, backend="ray", workers=2, log=lambda _: None)
        # a worker that dies on every try: the cell fails, the sweep itself does not
        monkeypatch.setattr(backends, "run_cell", always_dies)
        monkeypatch.setattr(backends, "RETRIES", 0)
        lost = run_sweep(sweep_from_spec(sweep_spec(dataset), tmp_path / "d"), tmp_path / "d", backend="ray",
                         log=lambda _: None)
    finally:
        ray.shutdown()
    assert (summary.ran, summary.failed) == (2, [])  # the two cells on two workers, each died once
    assert [p.read_text() for p in marks.glob("*.resumed")] == ["True", "True"]
    assert all((c.out / "policy.safetensors").exists() for c in sweep.train)
    assert (sweep.train[0].out / "metrics.csv").read_bytes() == (ref / "metrics.csv").read_bytes()
    assert lost.ran == 1 and "WorkerCrashedError" in lost.failed[0][1]


def _pool_workers(pid: int) -> list[int]:
    """The spawned pool workers among the children of process ``pid`` (not its resource tracker)."""
    workers = []
    for stat_file in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat_file.read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (stat_file.parent / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue  # the process ended meanwhile
        if ppid == pid and b"spawn_main" in cmdline:
            workers.append(int(stat_file.parent.name))
    return workers


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the worker processes")
def test_local_pool_cell_whose_worker_is_killed_is_resubmitted_and_resumes(data, tmp_path, capsys):
    dataset, _ = data
    toml = tmp_path / "s.toml"
    toml.write_text(f'name = "t"\nseeds = [0, 1]\nalgos = ["bail"]\n[train]\nupdates = 40\neval_every = 20\n'
                    f'eval_episodes = 1\n[train.selection.envelope]\nhidden = [32, 32]\nmax_updates = 60\n'
                    f'patience_updates = 40\nval_every = 20\n'
                    f'[[batches]]\nenv = "Hopper-v5"\ndataset = "{dataset}"\nname = "tiny"\n')

    def sweep(out):
        return ["sweep", "--config", str(toml), "--out", str(out), "--workers", "2"]

    run_ok(sweep(tmp_path / "ref"), capsys)  # pinned workers, as the killed sweep's: the same arithmetic
    proc = subprocess.Popen([sys.executable, "-m", "bail.cli", *sweep(tmp_path / "p")], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    started = tmp_path / "p" / "runs" / "tiny" / "bail" / "s0" / "config.json"  # written once its batch is loaded
    deadline = time.time() + 300
    while not started.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    assert started.exists() and not (started.parent / "policy.safetensors").exists(), "s0 never ran in flight"
    for pid in _pool_workers(proc.pid):  # both workers: s0's is in flight, s1's too unless s1 already finished
        os.kill(pid, signal.SIGKILL)
    killed_at = time.time()
    log, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, log
    # s1 in flight at the kill (its policy written only after it, by the resubmitted run): both cells
    # resubmitted; s1 done before it: one, or two if its worker died before returning s1's result
    s1_done = (tmp_path / "p" / "runs" / "tiny" / "bail" / "s1" / "policy.safetensors").stat().st_mtime < killed_at
    resubmitted = "[12]" if s1_done else "2"
    assert re.search(rf"a worker process died: restarting the pool and resubmitting {resubmitted} cell\(s\)", log), log
    assert "FAILED" not in log
    for seed in (0, 1):
        run, uninterrupted = (d / "runs" / "tiny" / "bail" / f"s{seed}" for d in (tmp_path / "p", tmp_path / "ref"))
        assert (run / "metrics.csv").read_bytes() == (uninterrupted / "metrics.csv").read_bytes()
