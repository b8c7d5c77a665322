"""`bail train` killed with SIGKILL at random points resumes to the uninterrupted result."""

import signal
import subprocess
import sys
import time

import numpy as np

from bail.cli import main
from bail.nets import load_tensors

ARGS = ["--algo", "bail", "--updates", "600", "--eval-every", "100", "--episodes", "1", "--quiet",
        "--selection.envelope.max-updates", "600", "--selection.envelope.val-every", "100"]


def cli(*argv):
    return [sys.executable, "-m", "bail.cli", *argv]


def finished(run):
    return {name: (run / name).read_bytes() for name in ("metrics.csv", "config.json")}


def test_kill_and_resume_gives_identical_run(tiny_h5, tmp_path):
    ref = tmp_path / "ref"
    assert main(["train", "--dataset", str(tiny_h5), "--out", str(ref), *ARGS]) == 0
    ref_policy, _ = load_tensors(ref / "policy.safetensors")
    rng = np.random.default_rng(0)
    # one kill, mid-training (bench/soak.py kills at 20 random points of both commands;
    # tests/test_faults.py at every stage, in-process)
    trials, identical = 1, 0
    for trial, wait_rows in enumerate((3,)):
        run = tmp_path / f"killed{trial}"
        proc = subprocess.Popen(cli("train", "--dataset", str(tiny_h5), "--out", str(run), *ARGS))
        # kill somewhere between start-up and the end of training
        deadline = time.time() + 60
        while time.time() < deadline and proc.poll() is None:
            rows = (run / "metrics.csv").read_text().count("\n") - 1 if (run / "metrics.csv").exists() else -1
            if rows >= wait_rows:
                break
            time.sleep(0.05)
        time.sleep(float(rng.uniform(0, 0.3)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert not (run / "policy.safetensors").exists() or proc.returncode == 0
        assert main(["train", "--resume", "--out", str(run), "--quiet"]) == 0
        policy, _ = load_tensors(run / "policy.safetensors")
        same = finished(run) == finished(ref) and all(np.array_equal(policy[k], ref_policy[k]) for k in ref_policy)
        identical += same
        assert same, f"trial {trial}: resumed run differs"
    print(f"kill/resume trials: {trials}, identical: {identical}")


def test_resume_errors(tiny_h5, tmp_path, capsys):
    assert main(["train", "--resume", "--quiet"]) == 2
    assert main(["train", "--resume", "--out", str(tmp_path / "nothing"), "--quiet"]) == 2
    run = tmp_path / "run"
    assert main(["train", "--dataset", str(tiny_h5), "--out", str(run), "--algo", "bc", "--updates", "100",
                 "--eval-every", "50", "--episodes", "1", "--quiet"]) == 0
    (run / "state.safetensors").write_bytes(b"tampered")
    capsys.readouterr()
    assert main(["train", "--resume", "--out", str(run), "--quiet"]) == 2
    assert "state.safetensors" in capsys.readouterr().err


def test_resume_refuses_evaluations_without_their_state_and_keeps_them(tiny_h5, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--dataset", str(tiny_h5), "--out", str(run), "--algo", "bc", "--updates", "150",
                 "--eval-every", "50", "--episodes", "1", "--quiet"]) == 0
    # what an export under docs/results keeps of a run: its small files, no state, no policy
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in ("config.json", "metrics.csv", "timings.csv"):
        (copy / name).write_bytes((run / name).read_bytes())
    kept = (copy / "metrics.csv").read_bytes()
    for extra in ([], ["--updates", "300"]):
        capsys.readouterr()
        assert main(["train", "--resume", "--out", str(copy), "--quiet", *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "3 evaluations" in err and "state.safetensors" in err
        assert (copy / "metrics.csv").read_bytes() == kept
        assert sorted(p.name for p in copy.iterdir()) == ["config.json", "metrics.csv", "timings.csv"]
    # a run killed between its first row and its first state has nothing to lose: it starts again
    first = tmp_path / "first"
    first.mkdir()
    (first / "config.json").write_bytes((run / "config.json").read_bytes())
    (first / "metrics.csv").write_text("\n".join((run / "metrics.csv").read_text().splitlines()[:2]) + "\n")
    assert main(["train", "--resume", "--out", str(first), "--quiet"]) == 0
    assert (first / "metrics.csv").read_bytes() == (run / "metrics.csv").read_bytes()
