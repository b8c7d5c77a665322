"""d3rlpy's TD3+BC and IQL on bail's batch files, written as run directories that `bail report` reads.

    ~/d3rlpy-venv/bin/python bench/d3rlpy_offline.py --sweep ~/bail-beyond [--algos td3bc iql] [--seeds 0 1 2]

For every batch of a swept directory (``<sweep>/batches/*.json`` names the batch and its file) and
every seed, trains d3rlpy's algorithm on the batch file for ``--updates`` gradient steps and
evaluates the deterministic policy every ``--eval-every`` steps on ``--episodes`` episodes of the
batch's environment. The seeds and those three numbers default to the sweep's own (its
``sweep.json``: ``seeds`` and the ``[train]`` table), so that d3rlpy runs under the protocol of
bail's runs beside it. Each run goes to
``<sweep>/runs/<batch>/d3rlpy-<algo>/s<seed>/`` as ``config.json`` and ``metrics.csv`` (bail's
columns ``update, return_mean, return_std``), so ``bail report <sweep>`` puts the runs beside
bail's. A finished run is skipped. An unfinished one resumes from the ``checkpoint.npz`` written
after each evaluation (d3rlpy's own ``save_model`` uses pickle, which bail never loads): every
module's and optimiser's state (learning-rate schedule included), the update count and the
states of the random generators d3rlpy draws from (NumPy's for the minibatches, torch's for the
target noise, Python's), so that a resumed run's metrics equal an uninterrupted run's.

Hyper-parameters are those of d3rlpy's own reproduction scripts (``reproductions/offline/
td3_plus_bc.py`` and ``iql.py``), with IQL's cosine schedule spanning ``--updates``; both scripts train for
500 k steps (IQL's schedule spans them).

Needs d3rlpy in its own virtual environment (``pip install torch==2.13.0 d3rlpy "gymnasium[mujoco]"
h5py``); it is not a dependency of bail.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import random
import sys
import time
import zipfile
from pathlib import Path
from typing import NoReturn

import d3rlpy
import gymnasium as gym
import h5py
import numpy as np
import torch
from d3rlpy.algos.utility import build_scalers_with_transition_picker
from d3rlpy.logging import NoopAdapterFactory

torch.set_num_threads(1)  # one core per run, as bail's sweep workers


def fail(message: str) -> NoReturn:
    """One line on stderr, named after the script run, and exit status 2, as the bail command
    does for bad input."""
    print(f"{Path(sys.argv[0]).stem}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


class Parser(argparse.ArgumentParser):
    """``bail.cli.Parser``'s one-line refusal of a bad argument, here because bail is not installed
    in d3rlpy's virtual environment."""

    def error(self, message: str) -> NoReturn:
        fail(message)


def positive(text: str) -> int:
    """An argparse type: ``bail.cli``'s positive integer, with its one-line refusal."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def load(path: Path) -> d3rlpy.dataset.MDPDataset:
    """The D4RL-layout batch as an MDPDataset; a buffer that stops mid-episode ends it there.

    A file that is not such a batch ends the script with one line (exit 2) before any training."""
    keys = ("observations", "actions", "rewards", "terminals")
    try:
        with h5py.File(path, "r") as f:
            if missing := [k for k in keys if k not in f]:
                fail(f"{path}: not a batch file (no {', '.join(missing)})")
            obs, act, rew = (np.asarray(f[k], np.float32) for k in keys[:3])
            terminals = np.asarray(f["terminals"], bool)
            timeouts = np.asarray(f["timeouts"], bool) if "timeouts" in f else np.zeros(len(rew), bool)
    except OSError as e:
        fail(f"{path}: not a readable HDF5 file ({e})")
    if len({len(obs), len(act), len(rew), len(terminals), len(timeouts)}) != 1 or len(rew) == 0:
        fail(f"{path}: its datasets are empty or differ in length")
    timeouts[-1] |= not terminals[-1]
    return d3rlpy.dataset.MDPDataset(obs, act, rew, terminals.astype(np.float32), timeouts.astype(np.float32))


def make(algo: str, updates: int):
    """The algorithm with d3rlpy's reproduction settings: TD3+BC standardises the observations,
    IQL does not (as neither the authors' IQL nor bail's ``iql`` does). (Before 2026-12-17 this
    script gave IQL a standard observation scaler too: docs/results/beyond's d3rlpy-iql runs.)"""
    if algo == "td3bc":
        return d3rlpy.algos.TD3PlusBCConfig(
            actor_learning_rate=3e-4, critic_learning_rate=3e-4, batch_size=256, target_smoothing_sigma=0.2,
            target_smoothing_clip=0.5, alpha=2.5, update_actor_interval=2,
            observation_scaler=d3rlpy.preprocessing.StandardObservationScaler()).create("cpu")
    if algo == "iql":
        schedule = d3rlpy.optimizers.CosineAnnealingLRFactory(T_max=updates)
        return d3rlpy.algos.IQLConfig(
            actor_learning_rate=3e-4, critic_learning_rate=3e-4, batch_size=256, weight_temp=3.0, max_weight=100.0,
            expectile=0.7, reward_scaler=d3rlpy.preprocessing.ReturnBasedRewardScaler(multiplier=1000.0),
            actor_optim_factory=d3rlpy.optimizers.AdamFactory(lr_scheduler_factory=schedule)).create("cpu")
    raise ValueError(f"unknown algorithm {algo!r}")  # --algos has its choices


def evaluation_seed(seed: int) -> int:
    """The environment seed of the first evaluation episode of a run of ``seed``: bail's own
    (``bail.seeds.evaluation_seed``), so that d3rlpy's runs play the episodes bail's runs of the
    same seed play. (Runs made before 2026-12-17, as docs/results/beyond's, seeded each
    evaluation's episodes 1 000 000 + 1 000 · seed + evaluation number + episode; their
    config.json has no ``evaluation_seed``.)"""
    return 10_000 * (seed + 1)


def evaluate(policy, env: gym.Env, episodes: int, seed: int) -> list[float]:
    """Undiscounted returns of the deterministic policy on the episodes seeded ``seed``, ``seed`` + 1, …"""
    returns = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy.predict(obs[None].astype(np.float32))[0])
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns


def pack(obj, arrays: dict[str, np.ndarray]):
    """``obj`` (nested dicts, lists, tuples, scalars, arrays, tensors) as JSON-able data, its arrays
    and tensors moved into ``arrays`` under the keys the data names; dict keys keep their type
    (a torch optimiser's state is keyed by int)."""
    if hasattr(obj, "detach"):
        arrays[key := f"a{len(arrays)}"] = obj.detach().cpu().numpy()
        return {"tensor": key}
    if isinstance(obj, np.ndarray):
        arrays[key := f"a{len(arrays)}"] = obj
        return {"array": key}
    if isinstance(obj, dict):
        return {"dict": [[k, pack(v, arrays)] for k, v in obj.items()]}
    if isinstance(obj, (list, tuple)):
        return {type(obj).__name__: [pack(v, arrays) for v in obj]}
    return obj.item() if isinstance(obj, np.generic) else obj


def unpack(data, arrays, tensor=lambda a: a):
    """The object ``pack`` turned into ``data``, its tensors made by ``tensor`` from their arrays."""
    if not isinstance(data, dict):
        return data
    (kind, value), = data.items()
    if kind == "tensor":
        return tensor(np.array(arrays[value]))
    if kind == "array":
        return np.array(arrays[value])
    if kind == "dict":
        return {k: unpack(v, arrays, tensor) for k, v in value}
    items = [unpack(v, arrays, tensor) for v in value]
    return tuple(items) if kind == "tuple" else items


def checkpoint_protocol(args: argparse.Namespace) -> list[int]:
    """What a checkpoint must have been written under to be resumed: updates, interval, episodes."""
    return [args.updates, args.eval_every, args.episodes]


def save_checkpoint(path: Path, model, protocol: list[int], rows: list[dict], seconds: float) -> None:
    """Write the run's state after an evaluation to ``path`` (atomically: a crash leaves the old one)."""
    arrays: dict[str, np.ndarray] = {}
    state = {"protocol": protocol, "rows": rows, "seconds": seconds, "grad_step": model.grad_step,
             "modules": {k: v.state_dict() for k, v in model.impl._checkpointer.modules.items()},
             "numpy": np.random.get_state(), "torch": torch.get_rng_state(), "python": random.getstate()}
    arrays["state"] = np.array(json.dumps(pack(state, arrays)))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buffer.getvalue())
    tmp.replace(path)


def read_checkpoint(path: Path, protocol: list[int]) -> dict:
    """The state ``save_checkpoint`` wrote; one that cannot be read, or of another protocol
    (updates, evaluation interval, episodes), ends the script with one line (exit 2)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = dict(f)
        state = unpack(json.loads(str(arrays["state"])), arrays, torch.from_numpy)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
        fail(f"{path}: not a readable checkpoint ({type(e).__name__}: {e}); delete it to start the run again")
    if state["protocol"] != protocol:
        fail(f"{path}: a run of updates, eval-every, episodes {state['protocol']}, not {protocol}")
    return state


def restore(state: dict, model) -> tuple[list[dict], float]:
    """Put a checkpoint's state into the built ``model`` and the generators; returns the
    evaluations so far and the seconds spent on them."""
    for name, module in model.impl._checkpointer.modules.items():
        module.load_state_dict(state["modules"][name])
    model.set_grad_step(state["grad_step"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])
    return state["rows"], state["seconds"]


def run(batch: str, dataset_path: Path, env_id: str, algo: str, seed: int, args, out: Path) -> None:
    """Train (from the run's checkpoint if it has one), evaluate and write one run directory."""
    d3rlpy.seed(seed)
    dataset = load(dataset_path)
    model = make(algo, args.updates)
    env = gym.make(env_id)
    checkpoint, protocol = out / "checkpoint.npz", checkpoint_protocol(args)
    rows: list[dict] = []
    spent, start = 0.0, time.perf_counter()
    if checkpoint.exists():
        build_scalers_with_transition_picker(model, dataset)
        model.build_with_dataset(dataset)
        rows, spent = restore(read_checkpoint(checkpoint, protocol), model)
        print(f"{batch}/{algo}/s{seed}: resumed at update {rows[-1]['update']}", flush=True)
    done = rows[-1]["update"] if rows else 0
    out.mkdir(parents=True, exist_ok=True)
    fitter = model.fitter(dataset, n_steps=args.updates - done, n_steps_per_epoch=args.eval_every,
                          show_progress=False, logger_adapter=NoopAdapterFactory(), save_interval=10**9)
    for epoch, _ in fitter:
        returns = evaluate(model, env, args.episodes, evaluation_seed(seed))
        rows.append({"update": done + epoch * args.eval_every, "return_mean": float(np.mean(returns)),
                     "return_std": float(np.std(returns))})
        print(f"{batch}/{algo}/s{seed}: update {rows[-1]['update']}: {rows[-1]['return_mean']:.1f}", flush=True)
        save_checkpoint(checkpoint, model, protocol, rows, spent + time.perf_counter() - start)
    config = {"algo": f"d3rlpy-{algo}", "seed": seed, "updates": args.updates, "eval_every": args.eval_every,
              "eval_episodes": args.episodes, "evaluation_seed": evaluation_seed(seed), "dataset": str(dataset_path),
              "resolved_env_id": env_id, "d3rlpy": d3rlpy.__version__, "gymnasium": gym.__version__,
              "settings": "d3rlpy reproductions/offline",
              "seconds": spent + time.perf_counter() - start}
    (out / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    tmp = out / "metrics.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, ["update", "return_mean", "return_std"])
        w.writeheader()
        w.writerows(rows)
    tmp.replace(out / "metrics.csv")
    checkpoint.unlink(missing_ok=True)


def protocol(args: argparse.Namespace) -> None:
    """Fill the seeds and the training protocol not given on the command line from the sweep's
    ``sweep.json``; a value neither gives ends the script with one line (exit 2)."""
    try:
        spec = json.loads((args.sweep / "sweep.json").read_text())
        train = spec.get("train", {})
        given = (("seeds", spec.get("seeds", [0])), ("updates", train.get("updates")),
                 ("eval_every", train.get("eval_every")), ("episodes", train.get("eval_episodes")))
    except (OSError, ValueError, AttributeError) as e:
        fail(f"{args.sweep}: no readable sweep.json ({type(e).__name__}: {e})")
    for arg, value in given:
        if getattr(args, arg) is None:
            if value is None:
                fail(f"{args.sweep}/sweep.json gives no {arg}: pass --{arg.replace('_', '-')}")
            setattr(args, arg, value)


def main() -> None:
    """Run every missing (batch, algorithm, seed) of the sweep directory."""
    ap = Parser(description=__doc__.split("\n")[0])
    ap.add_argument("--sweep", type=Path, required=True)
    ap.add_argument("--algos", nargs="+", choices=["td3bc", "iql"], default=["td3bc", "iql"])
    ap.add_argument("--seeds", nargs="+", type=int, help="default: the sweep's seeds (bail sweep's default: [0])")
    ap.add_argument("--batches", nargs="*", help="batch names (default: every batch of the sweep)")
    ap.add_argument("--updates", type=positive, help="default: the sweep's train.updates")
    ap.add_argument("--eval-every", type=positive, help="default: the sweep's train.eval_every")
    ap.add_argument("--episodes", type=positive, help="default: the sweep's train.eval_episodes")
    args = ap.parse_args()
    protocol(args)
    jobs = []  # every description is checked before the first run: a bad one fails at once, not hours later
    for info_path in sorted(args.sweep.glob("batches/*.json")):
        batch = info_path.stem
        if args.batches and batch not in args.batches:
            continue
        try:
            info = json.loads(info_path.read_text())
            dataset_path, env_id = Path(info["dataset"]).expanduser(), info["env_id"]
            gym.spec(env_id)
        except (OSError, ValueError, KeyError, TypeError, gym.error.Error) as e:
            fail(f"{info_path}: not a batch description of bail sweep ({type(e).__name__}: {e})")
        if not dataset_path.is_file():
            fail(f"{info_path}: its batch file {dataset_path} does not exist")
        jobs += [(batch, dataset_path, env_id, algo, seed) for algo in args.algos for seed in args.seeds]
    if not jobs:
        fail(f"{args.sweep}: no batches/*.json{' of the named batches' if args.batches else ''}")
    outs = [args.sweep / "runs" / batch / f"d3rlpy-{algo}" / f"s{seed}" for batch, _, _, algo, seed in jobs]
    for out in outs:
        if (out / "checkpoint.npz").exists() and not (out / "metrics.csv").exists():
            read_checkpoint(out / "checkpoint.npz", checkpoint_protocol(args))
    for job, out in zip(jobs, outs):
        if not (out / "metrics.csv").exists():
            run(*job, args, out)


if __name__ == "__main__":
    main()
