"""`bail collect` killed with SIGKILL at random points resumes to the uninterrupted batch."""

import signal
import subprocess
import sys
import time

import numpy as np

from bail.data import load_batch

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


def cmd(out, *extra):
    return [sys.executable, "-m", "bail.cli", "collect", "--env", "Hopper-v5", "--steps", "2000", "--seed", "3",
            "--checkpoint-every", "250", "--out", str(out), "--quiet", *extra]


def test_kill_and_resume_gives_identical_batch(tmp_path):
    ref_path = tmp_path / "ref.h5"
    subprocess.run(cmd(ref_path), check=True, capture_output=True)
    ref = load_batch(ref_path)
    rng = np.random.default_rng(1)
    trials, identical = 2, 0  # bench/soak.py kills at 20 random points
    for trial in range(trials):
        out = tmp_path / f"killed{trial}.h5"
        ckpt = out.with_name(out.name + ".ckpt")
        proc = subprocess.Popen(cmd(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 120
        while not ckpt.exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(float(rng.uniform(0, 2.0)))  # somewhere after the first checkpoint
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert not out.exists() or proc.returncode == 0  # no half-written batch under the final name
        subprocess.run(cmd(out, "--resume"), check=True, capture_output=True)
        assert not ckpt.exists()
        got = load_batch(out)
        same = all(np.array_equal(getattr(got, k), getattr(ref, k)) for k in KEYS) and \
            got.attrs["eval_returns"] == ref.attrs["eval_returns"]
        identical += same
        assert same, f"trial {trial}: resumed batch differs"
    print(f"\ncollect kill/resume trials: {trials}, identical: {identical}")


def test_checkpoint_of_other_config_is_refused(tmp_path):
    out = tmp_path / "b.h5"
    proc = subprocess.Popen(cmd(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt = out.with_name(out.name + ".ckpt")
    deadline = time.time() + 120
    while not ckpt.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    other = [a if a != "3" else "4" for a in cmd(out, "--resume")]  # another seed
    res = subprocess.run(other, capture_output=True, text=True)
    assert res.returncode == 2 and "different collect configuration" in res.stderr
