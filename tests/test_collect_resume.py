"""`bail collect` killed with SIGKILL at random points resumes to the uninterrupted batch."""

import signal
import subprocess
import sys
import time

import numpy as np

from bail.data import load_batch

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


def cmd(out, *extra):
    return [sys.executable, "-m", "bail.cli", "collect", "--env", "Hopper-v5", "--steps", "600", "--start-steps", "200",
            "--seed", "3", "--checkpoint-every", "150", "--out", str(out), "--quiet", *extra]


def test_kill_and_resume_gives_identical_batch_and_refuses_another_config(tmp_path):
    ref_path = tmp_path / "ref.h5"
    subprocess.run(cmd(ref_path), check=True, capture_output=True)
    ref = load_batch(ref_path)
    # one kill at a random point after the first checkpoint (bench/soak.py kills at 20)
    out = tmp_path / "killed.h5"
    ckpt = out.with_name(out.name + ".ckpt")
    proc = subprocess.Popen(cmd(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not ckpt.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(float(np.random.default_rng(1).uniform(0, 1.0)))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists() and ckpt.exists()  # killed mid-way: no half-written batch under the final name
    other = [a if a != "3" else "4" for a in cmd(out, "--resume")]  # another seed: refused, the checkpoint kept
    res = subprocess.run(other, capture_output=True, text=True)
    assert res.returncode == 2 and "different collect configuration" in res.stderr and ckpt.exists()
    subprocess.run(cmd(out, "--resume"), check=True, capture_output=True)
    assert not ckpt.exists()
    got = load_batch(out)
    assert all(np.array_equal(getattr(got, k), getattr(ref, k)) for k in KEYS), "the resumed batch differs"
    assert got.attrs["eval_returns"] == ref.attrs["eval_returns"]
