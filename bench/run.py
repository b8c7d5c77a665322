"""Performance benchmarks: hardware limit, our training code, eager-PyTorch reference,
scaling. Prints one table and writes bench/results/<date>.json.

    python bench/run.py               # everything (about 20 minutes on 2 cores)
    python bench/run.py --skip-torch  # without the PyTorch reference
The PyTorch reference runs bench/torch_reference.py with the interpreter given by --torch-python
(default: this one); install torch there first (`pip install torch==2.13.0`). With
--d3rlpy-python, bench/d3rlpy_reference.py measures d3rlpy's BC in that interpreter.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402
from flops import bc_update_flops, ddpg_update_flops, envelope_epoch_flops  # noqa: E402

from bail.cli import Parser  # noqa: E402

KEYS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")


def timed(fn, repeat=3):
    """Best wall time of ``repeat`` calls of fn (each call blocks until its result is ready)."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def matmul_gflops(n=2048) -> dict:
    import jax
    import jax.numpy as jnp
    a = jnp.asarray(np.random.default_rng(0).normal(size=(n, n)), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    f(a).block_until_ready()
    t = timed(lambda: f(a).block_until_ready(), 5)
    return {"n": n, "seconds": t, "gflops": 2 * n**3 / t / 1e9}


def hopper_like(m: int, seed=0):
    """A synthetic m-transition batch with Hopper's shapes and 1000-step episodes."""
    from bail.data import Batch
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(m + 1, 11)).astype(np.float32)
    return Batch(obs[:-1], rng.uniform(-1, 1, (m, 3)).astype(np.float32), rng.normal(size=m).astype(np.float32),
                 obs[1:], np.zeros(m, bool), np.arange(m) % 1000 == 999, {"env_id": "Hopper-v5"})


def bc_seeds_program(seeds=1, n=5000, m=100_000):
    """A jitted, vmapped scan of n BC updates ``f(state, keys, x, y)`` over ``seeds`` seeds, with its inputs."""
    from functools import partial

    import jax

    from bail.imitation import BCConfig, bc_program
    b = hopper_like(m)
    program = bc_program(b.observations, b.actions, -np.ones(3, np.float32), np.ones(3, np.float32), BCConfig())
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    state = jax.vmap(program.init)(keys)
    f = jax.jit(jax.vmap(partial(program.run, n=n), in_axes=(0, 0, None, None)))
    return f, state, keys, program.data


def bench_bc(n=5000, seeds=1, m=100_000) -> float:
    """Seconds per BC update (400×300, batch 100) inside the jitted scan, for ``seeds`` vmapped seeds."""
    import jax
    f, state, keys, (x, y) = bc_seeds_program(seeds, n, m)
    jax.block_until_ready(f(state, keys, x, y))
    return timed(lambda: jax.block_until_ready(f(state, keys, x, y)), 2) / n


def bench_envelope_epoch(m: int) -> float:
    """Seconds per envelope epoch (128×128, minibatch 1000, 80 % train) on m samples: the median
    of epochs 2–5 (epoch 1 includes compilation)."""
    from bail.envelope import fit_envelope
    b = hopper_like(m)
    G = np.random.default_rng(1).normal(size=m)
    env = fit_envelope(b.observations, G, max_epochs=5, patience=99, clip=False)
    return float(np.median([h["seconds"] for h in env.history[1:]]))


def bench_ddpg(n=2000, m=20_000) -> float:
    """Seconds per DDPG update inside the jitted fori_loop."""
    from bail.agents.ddpg import DDPG
    b = hopper_like(m)
    agent = DDPG(11, -np.ones(3, np.float32), np.ones(3, np.float32), capacity=m)
    for s in range(0, m, 1000):
        sl = slice(s, s + 1000)
        agent.add_episode(b.observations[sl], b.actions[sl], b.rewards[sl], b.next_observations[sl], b.terminals[sl])
    agent.update(n)
    return timed(lambda: agent.update(n), 2) / n


def bench_collect(steps=6000) -> float:
    """Env-steps/s of `bail collect` (DDPG, updates after each episode, one evaluation included)."""
    from bail.collect import CollectConfig, collect
    t = time.perf_counter()
    collect(CollectConfig(steps=steps, start_steps=1000, eval_every=steps), progress=False)
    return steps / (time.perf_counter() - t)


def bench_evaluate(updates=5000, episodes=10) -> dict:
    """Episodes/s and env-steps/s of the vectorised evaluator (10 episodes) with the shipped
    batch's BC policy (a fixed random-init policy falls over at once and flatters the figure)."""
    from bail.data import prepare_batch
    from bail.evaluate import evaluate
    from bail.imitation import bc_program
    from bail.loop import run_program
    batch, env_id, lo, hi = prepare_batch(None, None)
    policy = run_program(bc_program(batch.observations, batch.actions, lo, hi), updates, updates)
    evaluate(policy, env_id, min(2, episodes))
    t = time.perf_counter()
    res = evaluate(policy, env_id, episodes)
    dt = time.perf_counter() - t
    return {"episodes_per_s": episodes / dt, "steps_per_s": float(res.lengths.sum()) / dt,
            "mean_length": float(res.lengths.mean())}


def write_tiled_batch(m: int, path: str) -> int:
    """Write an m-transition batch, the shipped Hopper batch tiled, to ``path`` (uncompressed
    HDF5); returns the bytes of its arrays."""
    from bail.data import Batch, prepare_batch
    from bail.data.io import save_batch
    small = prepare_batch(None, None)[0]
    b = Batch(*(np.resize(getattr(small, k), (m, *getattr(small, k).shape[1:])) for k in KEYS), small.attrs)
    b.timeouts[-1] = True
    save_batch(b, path, compression=None)
    return sum(getattr(b, k).nbytes for k in KEYS)


def pipeline(path: str, updates: int, fit_updates: int = 40_000) -> dict:
    """The whole BAIL pipeline as `bail train` runs it (load the batch file, returns, envelope,
    selection, BC; no evaluation); also the batch's bytes and the process's peak RSS."""
    from bail.data.io import load_batch
    from bail.envelope import EnvelopeConfig
    from bail.imitation import bc_program
    from bail.loop import run_program
    from bail.memory import aligned_rows, release_freed_memory
    from bail.selection.pipeline import SelectionConfig, select_pairs
    t0 = time.perf_counter()
    b = load_batch(path)
    m, nbytes = len(b), sum(getattr(b, k).nbytes for k in KEYS)
    t1 = time.perf_counter()
    sel = select_pairs(b, "border", SelectionConfig(envelope=EnvelopeConfig(max_updates=fit_updates)))
    epochs = len(sel.envelope.history)
    obs, act = aligned_rows(b.observations, sel.mask), aligned_rows(b.actions, sel.mask)
    del b, sel  # as `bail train` does: training needs only the selected rows
    release_freed_memory()
    t2 = time.perf_counter()
    ones = np.ones(act.shape[1], np.float32)
    run_program(bc_program(obs, act, -ones, ones), updates, updates)
    t3 = time.perf_counter()
    return {"m": m, "updates": updates, "load_s": t1 - t0, "selection_s": t2 - t1, "bc_s": t3 - t2,
            "total_s": t3 - t1, "epochs": epochs, "batch_bytes": nbytes, "peak_rss_bytes": peak_rss()}


def memory_status(field: str) -> int:
    """A memory field of ``/proc/self/status`` (``VmRSS``, ``VmHWM``, …) in bytes."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith(f"{field}:"))


def peak_rss() -> int:
    """This process's peak RSS in bytes (``VmHWM``). Not ``getrusage``'s ``ru_maxrss``, which
    Linux carries over from the parent process across fork and exec."""
    return memory_status("VmHWM")


def pipeline_on_tiled(m: int, updates: int, fit_updates: int = 40_000) -> dict:
    """``pipeline`` on an m-transition tiled batch, written and run in fresh interpreters so that
    the peak RSS is the pipeline's own."""
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / f"hopper_{m}.h5")
        in_subprocess(f"write_tiled_batch({m}, {path!r})")
        return in_subprocess(f"pipeline({path!r}, {updates}, {fit_updates})")


def refit_seconds(epochs=4) -> dict:
    """Wall time of two identical ``epochs``-epoch envelope fits on the shipped batch: the first
    compiles the epoch, the second reuses it."""
    from bail.data import prepare_batch
    from bail.envelope import fit_envelope
    from bail.selection.pipeline import SelectionConfig, batch_returns
    b = prepare_batch(None, None)[0]
    G = batch_returns(b, SelectionConfig())
    out = []
    for _ in range(2):
        t = time.perf_counter()
        fit_envelope(b.observations, G, max_epochs=epochs, patience=99)
        out.append(time.perf_counter() - t)
    return {"first_s": out[0], "second_s": out[1]}


def in_subprocess(expr: str) -> dict:
    """Run one benchmark function in a fresh interpreter so its peak RSS and caches are its own."""
    code = f"import sys, json; sys.path.insert(0, {str(HERE)!r}); import run; print(json.dumps(run.{expr}))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = Parser(prog="run", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--skip-torch", action="store_true")
    p.add_argument("--torch-python", default=sys.executable)
    p.add_argument("--d3rlpy-python", help="interpreter with d3rlpy installed, for its BC figure")
    p.add_argument("--pipeline-updates", type=int, default=100_000)
    p.add_argument("--tag", help="results file bench/results/<date>-<tag>.json (keeps the day's other runs)")
    p.add_argument("--smoke", action="store_true", help="every stage at tiny sizes, nothing written: "
                   "checks that the benchmark runs (tests/test_bench.py); its figures mean nothing")
    args = p.parse_args()
    # (m of the envelope and pipeline batches, updates and steps of the timed loops, scaling sizes)
    big = dict(m=1_000_000, n=5000, ddpg=2000, steps=6000, evals=5000, epochs=4, scale=(100_000, 4_000_000),
               mem=(4_000_000, 20_000), matmul=2048, pipeline=args.pipeline_updates, fit=40_000)
    small = dict(m=3000, n=20, ddpg=20, steps=1100, evals=20, epochs=1, scale=(), mem=(), matmul=64,
                 pipeline=20, fit=40)
    z = small if args.smoke else big

    r: dict = {"date": datetime.date.today().isoformat(), "machine": f"{platform.machine()}, "
               f"{os.cpu_count()} cores, {platform.processor() or platform.platform()}", "python": platform.python_version()}
    import jax
    r["jax"] = jax.__version__
    r["matmul"] = matmul_gflops(z["matmul"])
    peak = r["matmul"]["gflops"] * 1e9
    r["limit_s"] = {"bc_update": bc_update_flops() / peak, "envelope_epoch_1M": envelope_epoch_flops() / peak,
                    "ddpg_update": ddpg_update_flops() / peak}
    r["ours"] = {"bc_update_s": bench_bc(z["n"]), "envelope_epoch_1M_s": bench_envelope_epoch(z["m"]),
                 "ddpg_update_s": bench_ddpg(z["ddpg"]), "collect_steps_per_s": bench_collect(z["steps"]),
                 "evaluate": bench_evaluate(z["evals"], 1 if args.smoke else 10)}
    r["ours"]["bc_updates_per_s"] = 1 / r["ours"]["bc_update_s"]
    r["ours"]["envelope_refit"] = refit_seconds(z["epochs"])
    r["pipeline_1M"] = pipeline_on_tiled(z["m"], z["pipeline"], z["fit"])
    r["scaling"] = {"envelope_epoch_s": {m: in_subprocess(f"bench_envelope_epoch({m})") for m in z["scale"]}
                    | {z["m"]: r["ours"]["envelope_epoch_1M_s"]},
                    "bc_5_seeds_vmap_s_per_update": bench_bc(z["n"], seeds=5),
                    **{name: pipeline_on_tiled(m, z["pipeline"], z["fit"]) if m else r["pipeline_1M"]
                       for name, m in zip(("pipeline_4M_memory", "pipeline_20k_memory"), z["mem"] or (0, 0))}}
    if not args.skip_torch:
        out = subprocess.run([args.torch_python, str(HERE / "torch_reference.py")], capture_output=True, text=True)
        r["torch"] = json.loads(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 else {"error": out.stderr[-500:]}
    if args.d3rlpy_python:
        out = subprocess.run([args.d3rlpy_python, str(HERE / "d3rlpy_reference.py")], capture_output=True, text=True)
        r["d3rlpy"] = json.loads(out.stdout.strip().splitlines()[-1]) if out.returncode == 0 else {"error": out.stderr[-500:]}

    report(r)
    if args.smoke:
        return
    path = HERE / "results" / f"{r['date']}{'-' + args.tag if args.tag else ''}.json"
    path.write_text(json.dumps(r, indent=2) + "\n")
    print(f"\nwritten {path}")


def report(r: dict) -> None:
    o, lim, t = r["ours"], r["limit_s"], r.get("torch", {})
    rows = [("fp32 matmul (2048², jax)", f"{r['matmul']['gflops']:.0f} GFLOP/s", "", "", "")]

    def row(name, ours, limit, ref):
        rows.append((name, f"{ours * 1e3:.3f} ms", f"{limit * 1e3:.3f} ms" if limit else "",
                     f"{ours / limit:.2f}×" if limit else "",
                     f"{ref * 1e3:.3f} ms ({ref / ours:.1f}× ours)" if ref else ""))

    row("BC update (400×300, batch 100)", o["bc_update_s"], lim["bc_update"], t.get("bc_update_s"))
    row("envelope epoch, 1 M samples", o["envelope_epoch_1M_s"], lim["envelope_epoch_1M"], t.get("envelope_epoch_1M_s"))
    row("DDPG update (batch 100)", o["ddpg_update_s"], lim["ddpg_update"], t.get("ddpg_update_s"))
    print(f"{'step':34} {'ours':>12} {'compute bound':>14} {'ours/bound':>10}  eager PyTorch")
    for name, *cols in rows:
        print(f"{name:34} {cols[0]:>12} {cols[1]:>14} {cols[2]:>10}  {cols[3]}")
    p1, p4, s = r["pipeline_1M"], r["scaling"]["pipeline_4M_memory"], r["scaling"]
    if "update_s" in r.get("d3rlpy", {}):
        print(f"d3rlpy {r['d3rlpy']['d3rlpy']} BC update: {r['d3rlpy']['update_s'] * 1e3:.3f} ms "
              f"({r['d3rlpy']['update_s'] / o['bc_update_s']:.1f}× ours)")
    print(f"\nBC updates/s: {o['bc_updates_per_s']:.0f}; 5 vmapped seeds: "
          f"{s['bc_5_seeds_vmap_s_per_update'] / o['bc_update_s']:.2f}× the time of one seed")
    print(f"BAIL pipeline on 1 M transitions: {p1['total_s']:.1f} s after a {p1['load_s']:.1f} s load "
          f"(selection {p1['selection_s']:.1f} s, "
          f"{p1['epochs']} envelope epochs; {p1['updates']} BC updates {p1['bc_s']:.1f} s), peak RSS "
          f"{p1['peak_rss_bytes'] / 2**20:.0f} MiB")
    print(f"collection: {o['collect_steps_per_s']:.0f} env-steps/s with DDPG updates; evaluation: "
          f"{o['evaluate']['episodes_per_s']:.2f} episodes/s ({o['evaluate']['steps_per_s']:.0f} steps/s)")
    print("envelope epoch vs dataset size: " + ", ".join(
        f"{int(m) / 1e6:g} M: {v:.2f} s" for m, v in sorted(s["envelope_epoch_s"].items(), key=lambda kv: int(kv[0]))))
    fixed = s["pipeline_20k_memory"]["peak_rss_bytes"]
    print(f"4 M-transition pipeline: peak RSS {p4['peak_rss_bytes'] / 2**20:.0f} MiB for a batch of "
          f"{p4['batch_bytes'] / 2**20:.0f} MiB ({p4['peak_rss_bytes'] / p4['batch_bytes']:.2f}×); the same "
          f"pipeline on 20 k transitions peaks at {fixed / 2**20:.0f} MiB (runtime and compiled programs), "
          f"so the data add {(p4['peak_rss_bytes'] - fixed) / 2**20:.0f} MiB "
          f"({(p4['peak_rss_bytes'] - fixed) / p4['batch_bytes']:.2f}× the batch)")
    rf = o["envelope_refit"]
    print(f"envelope fit (4 epochs, shipped batch): first call {rf['first_s']:.2f} s, second {rf['second_s']:.2f} s "
          "(compiled epoch reused)")


if __name__ == "__main__":
    main()
