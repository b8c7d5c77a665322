"""`bail collect` killed with SIGKILL at random points resumes to the uninterrupted batch."""

import signal
import subprocess
import sys
import time

import numpy as np
from conftest import run_ok, run_user_error

from bail.data import load_batch

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


def args(out, *extra):
    return ["collect", "--env", "Hopper-v5", "--steps", "600", "--start-steps", "200", "--seed", "3",
            "--checkpoint-every", "150", "--out", str(out), "--quiet", *extra]


def test_kill_and_resume_gives_identical_batch_and_refuses_another_config(tmp_path, capsys):
    ref_path = tmp_path / "ref.h5"
    run_ok(args(ref_path), capsys)
    ref = load_batch(ref_path)
    # one kill at a random point after the first checkpoint (bench/soak.py kills at 20)
    out = tmp_path / "killed.h5"
    ckpt = out.with_name(out.name + ".ckpt")
    proc = subprocess.Popen([sys.executable, "-m", "bail.cli", *args(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not ckpt.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(float(np.random.default_rng(1).uniform(0, 1.0)))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists() and ckpt.exists()  # killed mid-way: no half-written batch under the final name
    other = [a if a != "3" else "4" for a in args(out, "--resume")]  # another seed: refused, the checkpoint kept
    assert "different collect configuration" in run_user_error(other, capsys) and ckpt.exists()
    run_ok(args(out, "--resume"), capsys)
    assert not ckpt.exists()
    got = load_batch(out)
    assert all(np.array_equal(getattr(got, k), getattr(ref, k)) for k in KEYS), "the resumed batch differs"
    assert got.attrs["eval_returns"] == ref.attrs["eval_returns"]
