"""Kill-and-resume soak: SIGKILL `bail train` and `bail collect` at N random points
each, resume every run until it is done and check it is identical to the uninterrupted run.

Run by hand, not by the test suite (about a minute per trial on one free core):

    PYTHONPATH=src python bench/soak.py [--n 20] [--seed 0] [--keep DIR]

On tiny data (a random 3 000-transition Hopper-shaped batch; `bail collect --steps 3000
--checkpoint-every 500`), it first times one uninterrupted run of each command, then kills N runs
of each after a uniformly random delay within that time, so the kills fall in start-up and
loading, the envelope fit, training, evaluations and checkpoint writes alike. A killed run is
finished with `--resume` (or, when it was killed before it saved anything, with its own command
again) until it completes. Train runs must give a byte-equal metrics.csv and equal policy
tensors, collect runs equal batch arrays and evaluations. Prints one line per trial, then
"train: k/N identical, collect: k/N identical"; exits 1 unless every run is identical.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bail.cli import Parser
from bail.data import Batch, load_batch, save_batch
from bail.data.batch import KEYS
from bail.nets import load_tensors

TRAIN_ARGS = ["--algo", "bail", "--updates", "1200", "--eval-every", "100", "--episodes", "1", "--quiet"]
COLLECT_ARGS = ["--env", "Hopper-v5", "--steps", "3000", "--checkpoint-every", "500", "--seed", "0", "--quiet"]


def bail(*argv: str) -> list[str]:
    return [sys.executable, "-m", "bail.cli", *argv]


def timed(cmd: list[str]) -> float:
    """Seconds an uninterrupted run of ``cmd`` takes (it must succeed)."""
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def kill_after(cmd: list[str], delay: float) -> None:
    """Start ``cmd`` and SIGKILL it after ``delay`` seconds (unless it ended before)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        proc.wait(timeout=delay)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def finish(cmds: list[tuple], done) -> int:
    """Until ``done()`` (at most 3 times), run the first command of ``cmds`` (condition, command)
    whose condition holds; returns the number of runs (0 when the killed run had finished)."""
    runs = 0
    while not done() and runs < 3:
        subprocess.run(next(cmd for ok, cmd in cmds if ok()), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        runs += 1
    return runs


def train_stage(run: Path) -> str:
    """Which stage the files of a killed run show it reached."""
    if (run / "policy.safetensors").exists():
        return "finished"
    if (run / "state.safetensors").exists():
        return f"training, {int(load_tensors(run / 'state.safetensors')[0]['update'][0])} updates saved"
    if (run / "selection.safetensors").exists():
        return "first stretch (selection saved)"
    return "envelope fit" if (run / "config.json").exists() else "start-up or loading (nothing saved)"


def same_run(run: Path, ref: Path) -> bool:
    if not (run / "policy.safetensors").exists():
        return False
    got, want = load_tensors(run / "policy.safetensors")[0], load_tensors(ref / "policy.safetensors")[0]
    return ((run / "metrics.csv").read_bytes() == (ref / "metrics.csv").read_bytes()
            and got.keys() == want.keys() and all(np.array_equal(got[k], want[k]) for k in want))


def collect_stage(out: Path) -> str:
    ckpt = out.with_name(out.name + ".ckpt")
    if out.exists():
        return "finished"
    if not ckpt.exists():
        return "before the first checkpoint"
    with open(ckpt, "rb") as f:  # the safetensors header alone: 8-byte length, then JSON
        meta = json.loads(f.read(int.from_bytes(f.read(8), "little")))["__metadata__"]
    return f"checkpointed at step {meta['t']}"


def same_batch(out: Path, ref: Batch) -> bool:
    if not out.exists():
        return False
    got = load_batch(out)
    return (all(np.array_equal(getattr(got, k), getattr(ref, k)) for k in KEYS)
            and got.attrs["eval_returns"] == ref.attrs["eval_returns"])


def tiny_batch(m: int = 3000, episode: int = 500) -> Batch:
    """Random transitions with Hopper-v5's shapes (as the tests' ``hopper_like_batch``)."""
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(m + 1, 11)).astype(np.float32)
    return Batch(obs[:-1], rng.uniform(-1, 1, (m, 3)).astype(np.float32), rng.normal(size=m).astype(np.float32),
                 obs[1:], np.zeros(m, bool), np.arange(m) % episode == episode - 1, {"env_id": "Hopper-v5"})


def soak_train(root: Path, n: int, rng: np.random.Generator) -> int:
    dataset = root / "tiny.h5"
    save_batch(tiny_batch(), dataset)
    ref = root / "train-ref"
    command = lambda run: bail("train", "--dataset", str(dataset), "--out", str(run), *TRAIN_ARGS)  # noqa: E731
    seconds = timed(command(ref))
    print(f"train: uninterrupted run {seconds:.1f} s", flush=True)
    identical = 0
    for i in range(n):
        run = root / f"train-{i}"
        delay = float(rng.uniform(0, seconds))
        kill_after(command(run), delay)
        stage = train_stage(run)
        runs = finish([(lambda: (run / "config.json").exists(), bail("train", "--resume", "--out", str(run), "--quiet")),
                       (lambda: True, command(run))], lambda: (run / "policy.safetensors").exists())
        same = same_run(run, ref)
        identical += same
        print(f"train {i + 1}/{n}: killed at {delay:.1f} s ({stage}); {runs} run(s) to finish; "
              f"{'identical' if same else 'DIFFERENT'}", flush=True)
    return identical


def soak_collect(root: Path, n: int, rng: np.random.Generator) -> int:
    ref_path = root / "collect-ref.h5"
    command = lambda out, *extra: bail("collect", *COLLECT_ARGS, "--out", str(out), *extra)  # noqa: E731
    seconds = timed(command(ref_path))
    print(f"collect: uninterrupted run {seconds:.1f} s", flush=True)
    ref = load_batch(ref_path)
    identical = 0
    for i in range(n):
        out = root / f"collect-{i}.h5"
        delay = float(rng.uniform(0, seconds))
        kill_after(command(out), delay)
        stage = collect_stage(out)
        runs = finish([(lambda: True, command(out, "--resume"))], out.exists)
        same = same_batch(out, ref)
        identical += same
        print(f"collect {i + 1}/{n}: killed at {delay:.1f} s ({stage}); {runs} run(s) to finish; "
              f"{'identical' if same else 'DIFFERENT'}", flush=True)
    return identical


def main() -> int:
    p = Parser(prog="soak", description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=20, help="kills of each command (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the kill delays")
    p.add_argument("--keep", type=Path, help="directory to work in and keep (default: a temporary one)")
    p.add_argument("--tiny", action="store_true", help="a few updates and steps: checks that the soak runs "
                   "(tests/test_bench.py), not that resuming is reliable")
    args = p.parse_args()
    if args.tiny:
        TRAIN_ARGS[TRAIN_ARGS.index("--updates") + 1], TRAIN_ARGS[TRAIN_ARGS.index("--eval-every") + 1] = "40", "20"
        TRAIN_ARGS.extend(["--selection.envelope.max-updates", "40", "--selection.envelope.val-every", "20"])
        COLLECT_ARGS[COLLECT_ARGS.index("--steps") + 1] = "400"
        COLLECT_ARGS[COLLECT_ARGS.index("--checkpoint-every") + 1] = "100"
        COLLECT_ARGS.extend(["--start-steps", "100", "--eval-every", "400", "--eval-episodes", "1"])
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.keep or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        train_ok = soak_train(root, args.n, rng)
        collect_ok = soak_collect(root, args.n, rng)
    print(f"train: {train_ok}/{args.n} identical, collect: {collect_ok}/{args.n} identical")
    return 0 if train_ok == collect_ok == args.n else 1


if __name__ == "__main__":
    sys.exit(main())
