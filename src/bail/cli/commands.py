"""The commands of ``bail``: one short function each, which reads its parsed options, calls the
library and prints what it did. Every project error (BailError) becomes one line on stderr and
exit status 2 (bail.cli.main)."""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path

from bail.cli.options import default_out, given_config, selecting, train_config
from bail.errors import ConfigError
from bail.files import plural


def cmd_train(args) -> None:
    """`bail train`: one run into its run directory; prints where it is and the final evaluation."""
    if not args.quiet:  # importing JAX and reading the batch take seconds before the first bar
        print("bail train: loading JAX and the batch…", flush=True)
    from bail.rundir import RunDir
    from bail.train import train

    if args.resume and args.out and Path(args.out).is_dir() and not any(Path(args.out).iterdir()):
        # a run killed while loading its dataset left its directory empty: the same command starts it
        print(f"bail train: nothing is saved in {args.out} yet: starting the run", file=sys.stderr)
        args.resume = False
    config = train_config(args)
    out = Path(args.out) if args.out else default_out(config.dataset, config.algo, config.seed)

    def where_to_continue() -> str:
        again, run = f"bail train --resume --out {shlex.quote(str(out))}", RunDir(out)
        if run.state_file.exists():
            return f"training progress is saved in {out} (up to its last evaluation); continue with: {again}"
        if run.selection_file.exists():
            return f"the selection is saved in {out} (no training yet); continue with: {again}"
        if run.started:
            return (f"only the run's settings are saved in {out} (the envelope fit, if any, starts again); "
                    f"continue with: {again}")
        return f"nothing was saved yet; start again with: {_command(args.argv)}"
    args.on_interrupt = where_to_continue
    tic = time.perf_counter()
    result = train(config, out, progress=not args.quiet, resume=args.resume, tensorboard=args.tensorboard,
                   wandb=args.wandb)
    print(f"run directory: {result.out} ({time.perf_counter() - tic:.0f} s)")
    from bail.algos.registry import algorithm

    if algorithm(config.algo).select is None:
        print(f"trained on {result.selected} state-action pairs")
    else:
        print(f"selected {result.selected} of the batch's state-action pairs for imitation")
    last = result.metrics[-1]
    episodes = result.config.eval_episodes
    if last["return_mean"] is None:
        print("no environment known for this batch: evaluation skipped (pass --env to evaluate)")
    else:
        norm = "" if last["normalized_mean"] is None else f", normalised {last['normalized_mean']:.1f} (approx.)"
        print(f"final evaluation after {last['update']} updates: return "
              f"{last['return_mean']:.1f} ± {last['return_std']:.1f} "
              f"over {plural(episodes, 'episode')}{norm}")
        others = [k[:-len("_return_mean")] for k in last if k.endswith("_return_mean") and k != "return_mean"]
        if others:  # each exported policy's figures, side by side: the last one is what a user keeps
            import numpy as np

            from bail.report import steadiness
            updates = np.array([row["update"] for row in result.metrics], float)
            for name in ("", *others):
                returns = np.array([row[f"{name}_return_mean" if name else "return_mean"] for row in result.metrics])
                fig = steadiness(updates, returns)
                print(f"  {name or 'live'} policy ({f'policy_{name}' if name else 'policy'}.safetensors): last "
                      f"{fig[0]:.1f}, second-half mean {fig[1]:.1f}, drop from its best evaluation {fig[2]:.1f}")
        print(f"learning curve: bail plot {shlex.quote(str(result.out))}")


def _command(argv: list[str]) -> str:
    """The bail command line ``argv`` as one can type it again."""
    return shlex.join(["bail", *argv])


def cmd_plot(args) -> None:
    """`bail plot`: the learning curves of run directories in one PNG."""
    from bail.plots import check_figure_path
    from bail.report import plot_runs

    check_figure_path(args.out)
    print(f"wrote {plot_runs(args.runs, args.out, normalised=args.normalised)}")


def cmd_select(args) -> None:
    """`bail select`: the pairs a selection keeps, written as a D4RL-layout file or a Minari dataset."""
    from bail.algos.registry import algorithm
    from bail.data import save_batch
    from bail.data.io import check_new_dataset
    from bail.data.minari_io import check_new_minari, export_minari
    from bail.selection.pipeline import selected_batch
    from bail.train import prepare_batch, shipped_batch_path

    config = train_config(args)
    spec = algorithm(config.algo)
    if spec.select is None:
        raise ConfigError(f"bail select takes --algo {' | '.join(selecting())}, not {config.algo!r}")
    source = config.dataset or str(shipped_batch_path())
    if args.minari:
        check_new_minari(args.minari, args.overwrite)
    else:
        check_new_dataset(args.out, args.overwrite, source)
    batch, env_id, _, _ = prepare_batch(config.dataset, config.env_id, config.clip_actions)
    if env_id is not None:
        batch.attrs["env_id"] = env_id
    rows, extra = selected_batch(batch, config, spec.select(config, batch, not args.quiet), source=source)
    if args.minari:
        export_minari(rows, args.minari, env_id=config.env_id, overwrite=args.overwrite, step_infos=extra)
        where, load = f"local Minari dataset {args.minari}", f"minari:{args.minari}"
    else:
        save_batch(rows, args.out, extra=extra)
        where, load = args.out, args.out
    print(f"selected {len(rows)} of the batch's {len(batch)} state-action pairs ({config.algo}); wrote {where} "
          f"with {', '.join(extra)}")
    print(f"imitate them with: bail train --dataset {load} --algo bc --seed {config.seed}")


def cmd_envelope(args) -> None:
    """`bail envelope`: fit the upper envelope, print its fit statistics and plot Figure 1."""
    from bail.algos.registry import algorithm
    from bail.data import prepare_batch
    from bail.envelope import describe_fit
    from bail.plots import check_figure_path, plot_envelope

    check_figure_path(args.out)
    config = train_config(args)
    batch, env_id, _, _ = prepare_batch(config.dataset, config.env_id, config.clip_actions)
    fit = algorithm(config.algo).envelope
    assert fit is not None  # bail envelope's algorithm is one that fits an envelope
    env, V, G = fit(config, batch, not args.quiet)
    plot_envelope(V, G, env.clip, args.out, title=f"Upper envelope, {env_id or 'batch'} ({len(batch)} transitions)")
    for line in describe_fit(env, V, G, len(batch)):
        print(line)
    print(f"plot: {args.out}")


def cmd_evaluate(args) -> None:
    """`bail evaluate`: roll out a saved policy and print its return (and normalised score)."""
    from bail.replay import replay

    res, env_id, episodes, seed, what = replay(args.policy, args.env, args.episodes, args.seed, args.snapshot)
    norm = "" if res.normalized_mean is None else (
        f"; normalised {res.normalized_mean:.1f} ± {res.normalized_std:.1f} (approx. on v5)")
    seeds = f"seed {seed}" if episodes == 1 else f"seeds {seed}-{seed + episodes - 1}"
    print(f"{env_id}: return {res.mean:.1f} ± {res.std:.1f} over {plural(episodes, 'episode')} ({seeds}){norm}"
          + what)


def cmd_collect(args) -> None:
    """`bail collect`: train a behaviour agent and write its replay buffer as a batch."""
    from bail.collect import CollectConfig, checkpoint_path, collect_to_file

    out = Path(args.out)
    if out.exists() and not args.resume:
        raise ConfigError(f"{out}: already exists; choose another --out")
    checkpoint = checkpoint_path(out)
    if args.resume and not checkpoint.exists():
        print(f"no checkpoint {checkpoint}: starting from the beginning", file=sys.stderr)
    from bail.config import apply_overrides

    config = apply_overrides(CollectConfig(), given_config(args), where="command line")
    again = _command([*(a for a in args.argv if a != "--resume"), "--resume"])
    args.on_interrupt = lambda: (f"progress is saved in {checkpoint}; continue with: {again}" if checkpoint.exists()
                                 else f"nothing was saved yet (the first checkpoint comes after "
                                      f"{args.checkpoint_every} steps); start again with: {again}")
    batch = collect_to_file(config, out, progress=not args.quiet, checkpoint_every=args.checkpoint_every,
                            resume=args.resume,
                            command=" ".join(["bail", *(a for a in args.argv if a != "--resume")]))
    a = batch.attrs
    start = (1.0 - config.final_fraction) * a["steps"]
    n = max(1, sum(s >= start for s in a["eval_steps"]))  # final_policy_stats' window
    spread = "" if n < 2 else f" ± {a['final_policy_std']:.1f}"
    print(f"wrote {len(batch)} transitions to {out}; final policy {a['final_policy_mean']:.1f}{spread} "
          f"(over {plural(n, 'evaluation')} of {plural(config.eval_episodes, 'episode')} at the end of the "
          "collection)")


def cmd_sweep(args) -> None:
    """`bail sweep`: run (or resume) every unfinished cell of a sweep file, or with --status list their states."""
    from bail.sweep.grid import read_sweep
    from bail.sweep.runner import raise_on_failures, run_sweep, sweep_status

    if args.address and args.backend != "ray":
        raise ConfigError("--address is the Ray cluster to run on: it needs --backend ray")
    sweep = read_sweep(args.config, args.out)
    if args.batch or args.seed is not None or args.algo:
        sweep = sweep.only(args.batch, args.seed, args.algo)
    out = Path(args.out) if args.out else Path("runs") / sweep.name
    if args.status:
        rows = sweep_status(sweep, out)
        width = max((len(state) for state, _ in rows), default=0)
        for state, label in rows:
            print(f"{state:<{width}}  {label}")
        counts = {s: sum(state.startswith(s) for state, _ in rows) for s in ("done", "started", "refused", "to do")}
        refused = f"{counts['refused']} refused, " if counts["refused"] else ""
        print(f"sweep {sweep.name} in {out}: {counts['done']} done, {counts['started']} started, {refused}"
              f"{counts['to do']} to do, of {len(rows)} cells")
        return
    args.on_interrupt = lambda: (f"finished cells are saved in {out} (half-done ones resume from their checkpoints); "
                                 f"continue with: {_command(args.argv)}")
    summary = run_sweep(sweep, out, backend=args.backend, workers=args.workers, address=args.address,
                        log=lambda line: print(line, flush=True))
    print(f"sweep {sweep.name}: ran {plural(summary.ran, 'cell')}, {summary.skipped} "
          f"{'was' if summary.skipped == 1 else 'were'} already finished; "
          f"results in {out} (make the table and figures with: bail report {out})")
    raise_on_failures(summary)


def cmd_report(args) -> None:
    """`bail report`: Table 1 and the figures of a sweep directory, or of run directories."""
    from bail.report import report, report_runs

    dirs = [Path(d) for d in args.experiment]
    if len(dirs) == 1 and ((dirs[0] / "runs").is_dir() or (dirs[0] / "sweep.json").is_file()):
        written = report(dirs[0], args.out)
    else:
        written = report_runs(dirs, args.out or "report")
    print(f"wrote {len(written)} files to {written[0].parent}:")
    for path in written:
        print(f"  {path.name}")


def cmd_info(args) -> None:
    """`bail info`: what a batch holds and how it was collected, or what a run directory holds."""
    import json

    from bail.data import load_batch, shipped_batch_path
    from bail.info import describe_batch, describe_run, format_description, format_run
    from bail.rundir import RunDir

    run = RunDir(args.dataset)
    if run.path.is_dir() and run.started:
        described = describe_run(run.stored(), run.metrics(), str(run.path))
        print(json.dumps(described, indent=2) if args.json else format_run(described))
        return
    source = str(shipped_batch_path()) if args.dataset == "shipped" else args.dataset
    description = describe_batch(load_batch(source), source)
    print(json.dumps(description, indent=2) if args.json else format_description(description))


def cmd_export(args) -> None:
    """`bail export`: write a batch as a local Minari dataset."""
    from bail.data import export_minari, load_batch

    batch = load_batch(args.dataset)
    export_minari(batch, args.minari, env_id=args.env, overwrite=args.overwrite, author=args.author)
    print(f"wrote {len(batch)} transitions as local Minari dataset {args.minari}; "
          f"load it with --dataset minari:{args.minari}")
