"""The ``bail`` command (docs/design.md §6). Thin: parse arguments into configs, call the library.

Every project error (BailError) becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import os

# NumPy's small-matrix products in roll-outs are fastest single-threaded (docs/design.md §3); this only
# takes effect if set before NumPy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import re  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Mapping  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, NoReturn  # noqa: E402

from bail.errors import BailError, CheckpointError, ConfigError  # noqa: E402
from bail.files import plural  # noqa: E402


class Parser(argparse.ArgumentParser):
    """argparse's parser as bail and its scripts use it: a bad argument, or any refusal passed to
    ``error``, prints one line ``PROG: error: ...`` and exits with status 2 (argparse's own parser
    prints its usage line first), and every option's help shows its default."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _DefaultsFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        """Exits with status 2 after one line, ``PROG: error: message`` (a subcommand's ``bail train``
        writes ``bail``)."""
        self.exit(2, f"{self.prog.split()[0]}: error: {message}\n")


class _DefaultsFormatter(argparse.HelpFormatter):
    """Appends "(default: X)" to every option's help that has a default and does not show it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("default" not in text and action.option_strings and action.nargs != 0
                and action.default not in (None, argparse.SUPPRESS)):
            text += " (default: %(default)s)"
        return text


ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")  # terminal colour and cursor codes
CONFIG_DEST = "config:"  # argparse dest prefix of the options generated from config dataclasses


class _Flag(argparse.Action):
    """A boolean config field: its option strings in ``negative`` turn it off, the others on."""

    def __init__(self, option_strings, dest, negative=(), **kwargs):
        self.negative = tuple(negative)
        super().__init__(option_strings, dest, nargs=0, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, option_string not in self.negative)


def _or_none(parse):
    """An argparse type for an optional field: ``none`` gives None, anything else ``parse``."""
    def parse_or_none(text: str):
        return None if text.lower() == "none" else parse(text)
    parse_or_none.__name__ = getattr(parse, "__name__", "value")
    return parse_or_none


def _option_name(path: str) -> str:
    return "--" + ".".join(part.replace("_", "-") for part in path.split("."))


def _negative_name(path: str) -> str:
    *parents, leaf = path.split(".")
    return _option_name(".".join([*parents, "no_" + leaf]))


def add_config_options(parser: argparse.ArgumentParser, classes: list[type],
                       short: Mapping[str, tuple[str, ...]] | None = None, types: dict | None = None,
                       choices: dict | None = None, negative: Mapping[str, tuple[str, ...]] | None = None,
                       groups: dict[str, str] | None = None, only=None, helps: dict[str, str] | None = None) -> None:
    """One option per leaf field of the config dataclasses ``classes`` (nested ones included; a
    field several of them have, once), generated from the dataclasses (bail.config.config_fields),
    so that new fields appear by themselves.

    A field ``a.b_c`` is ``--a.b-c``; ``short`` adds the older short names of a field (``--fraction``
    for ``selection.fraction``); a boolean field is a flag with a ``--a.no-b-c`` negation (and the
    short names in ``negative``); ``types`` and ``choices`` refine the parsing of some fields. The
    help text is the field's docstring entry and its default. Values land in the namespace only when
    given, under ``CONFIG_DEST + path`` (see :func:`given_config`). ``only(path)``, if given,
    picks the fields to offer; ``helps`` replaces the help text of some fields.
    """
    from bail.config import config_fields, format_default

    short, types, choices = short or {}, types or {}, choices or {}
    negative, groups = negative or {}, groups or {}
    made: dict[str, argparse._ActionsContainer] = {}
    every = {f.path: f for cls in classes for f in config_fields(cls)}
    for f in every.values():
        if only is not None and not only(f.path):
            continue
        table = f.path.rpartition(".")[0]
        if table not in made:
            title = groups.get(table, f"[{table}] settings" if table else None)
            made[table] = parser.add_argument_group(title) if title else parser
        where = made[table]
        names = list(dict.fromkeys([*short.get(f.path, ()), _option_name(f.path)]))
        doc = ((helps or {}).get(f.path) or f.help or f.path).replace("%", "%%")  # argparse expands %(...)s in help
        common: dict[str, Any] = dict(dest=CONFIG_DEST + f.path, default=argparse.SUPPRESS)
        if f.type is bool:
            off = (_negative_name(f.path), *negative.get(f.path, ()))
            action = where.add_argument(*names, *off, action=_Flag, negative=off,
                                        help=f"{doc} (default: {format_default(f.default)})", **common)
        else:
            from bail.config import strip_optional

            base, optional = strip_optional(f.type)
            nargs = None
            if getattr(base, "__origin__", None) is tuple:
                base, nargs = base.__args__[0], "+"
            parse = types.get(f.path, {int: int, float: float, str: str}.get(base, str))
            kwargs = dict(type=_or_none(parse) if optional else parse, nargs=nargs,
                          metavar=f.path.rpartition(".")[2].upper())
            if f.path in choices:
                kwargs.update(choices=list(choices[f.path]), metavar=None)
            action = where.add_argument(*names, help=f"{doc} (default: {format_default(f.default)})",
                                        **kwargs, **common)
        action.config_path, action.config_default = f.path, f.default  # type: ignore[attr-defined]


def given_config(args: argparse.Namespace) -> dict:
    """The config options given on the command line, as a nested table (bail.config.nest)."""
    from bail.config import nest

    return nest({k[len(CONFIG_DEST):]: v for k, v in vars(args).items() if k.startswith(CONFIG_DEST)})


def _int_at_least(minimum: int, what: str):
    """An argparse type: an integer ≥ ``minimum``, else a one-line error naming ``what``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {text!r}")
        return value
    return parse


_positive = _int_at_least(1, "positive")
_non_negative = _int_at_least(0, "non-negative")


def _default_out(dataset: str | None, algo: str, seed: int) -> Path:
    stem = "shipped" if dataset is None else Path(dataset.replace("minari:", "")).stem
    base = Path("runs") / f"{stem}-{algo}-s{seed}"
    out, i = base, 1
    while (out / "config.json").exists():
        out, i = Path(f"{base}-{i}"), i + 1
    return out


def option_of(path: str) -> str:
    """How ``bail train`` spells the setting ``path``: its short option, else its long one."""
    return (TRAIN_SHORT.get(path) or (_option_name(path),))[0]


def train_config(args):
    """The run's TrainConfig (of ``bail train``, ``envelope`` or ``select``): its algorithm's
    defaults (or, with --resume, the run's own config.json), then the --config file, then the
    options given on the command line; a setting the algorithm does not read is refused."""
    from bail.algos.registry import RECORD_KEYS, algorithm, configure
    from bail.config import read_table_file
    from bail.train import read_config

    resume = getattr(args, "resume", False)
    if resume and not args.out:
        raise ConfigError("--resume needs --out, the run directory to continue")
    stored = read_config(Path(args.out)) if resume else None
    layers: list = []
    if args.config:
        table = read_table_file(args.config)
        if "bail_version" in table:  # a run's config.json: older ones stored every algorithm's tables
            own = {f for f in algorithm(table.get("algo", "bail")).config.__dataclass_fields__}
            table = {k: v for k, v in table.items() if k in own}
        layers.append(({k: v for k, v in table.items() if k not in RECORD_KEYS}, args.config))
    given = given_config(args)
    if stored is not None and given.get("algo", stored.algo) != stored.algo:
        raise ConfigError(f"{args.out}: --resume continues the run with its own settings, which differ: "
                          f"algo = {stored.algo!r}, not {given['algo']!r}")
    layers.append((given, "command line", option_of))
    return configure(*layers, base=stored)


def cmd_train(args) -> None:
    """`bail train`: one run into its run directory; prints where it is and the final evaluation."""
    if not args.quiet:  # importing JAX and reading the batch take seconds before the first bar
        print("bail train: loading JAX and the batch…", flush=True)
    from bail.train import train

    if args.resume and args.out and Path(args.out).is_dir() and not any(Path(args.out).iterdir()):
        # a run killed while loading its dataset left its directory empty: the same command starts it
        print(f"bail train: nothing is saved in {args.out} yet: starting the run", file=sys.stderr)
        args.resume = False
    config = train_config(args)
    out = Path(args.out) if args.out else _default_out(config.dataset, config.algo, config.seed)

    def where_to_continue() -> str:
        again = f"bail train --resume --out {shlex.quote(str(out))}"
        if (out / "state.safetensors").exists():
            return f"training progress is saved in {out} (up to its last evaluation); continue with: {again}"
        if (out / "selection.safetensors").exists():
            return f"the selection is saved in {out} (no training yet); continue with: {again}"
        if (out / "config.json").exists():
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
    from bail.algos.bail import selected_batch
    from bail.algos.registry import algorithm
    from bail.data import save_batch
    from bail.data.io import check_new_dataset
    from bail.data.minari_io import check_new_minari, export_minari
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
    from bail.algos.bail import batch_returns, upper_envelope
    from bail.envelope import EnvelopeEnsemble, envelope_stats
    from bail.plots import check_figure_path, plot_envelope
    from bail.train import prepare_batch

    check_figure_path(args.out)
    config = train_config(args)
    batch, env_id, _, _ = prepare_batch(config.dataset, config.env_id, config.clip_actions)
    G = batch_returns(batch, config.selection)
    env, V = upper_envelope(batch, G, config.selection, seed=config.seed, progress=not args.quiet)
    plot_envelope(V, G, env.clip, args.out, title=f"Upper envelope, {env_id or 'batch'} ({len(batch)} transitions)")
    members = env.members if isinstance(env, EnvelopeEnsemble) else [env]
    if isinstance(env, EnvelopeEnsemble) and len(members) > 1:
        chosen = "" if env.chosen is None else f" (the best: member {env.chosen})"
        print(f"ensemble of {len(members)} envelopes combined by {env.rule}{chosen}")
    for k, m in enumerate(members):
        last = m.history[-1] if m.history else {"epoch": 0, "updates": 0}
        who = f"member {k}: " if len(members) > 1 else ""
        print(f"{who}fitted on {len(batch)} transitions: best at update {m.best_update} (epoch {m.best_epoch}) "
              f"of {last['updates']} ({last['epoch']} epochs), validation loss {m.val_loss:.4g}")
    stats = envelope_stats(V, G, env.clip)
    print(f"tightness: mean V − G {stats['mean_gap']:.3f}; fraction at or below the envelope (G ≤ V) "
          f"{stats['fraction_at_or_below']:.4f}")
    print(f"fraction of points above the envelope (G > V): {stats['fraction_above']:.4f}; "
          f"points with min(V, C) ≤ 0: {stats['nonpositive_values']}")
    print("clipping value C: " + ("off" if env.clip is None else f"{env.clip:.3f}"))
    print(f"plot: {args.out}")


def cmd_evaluate(args) -> None:
    """`bail evaluate`: roll out a saved policy and print its return (and normalised score)."""
    import json

    from bail.envs import env_spaces
    from bail.evaluate import evaluate
    from bail.nets import load_tensors
    from bail.seeds import evaluation_seed
    from bail.train import load_policy, snapshot_policy

    path = Path(args.policy)
    if args.snapshot:
        if not path.is_dir():
            raise ConfigError(f"{path}: --snapshot evaluates a run directory's saved state; give the run directory")
        policy, update = snapshot_policy(path)
        ckpt, what = path / "state.safetensors", f" (the state saved after {update} updates)"
    else:
        policy, what = load_policy(path), ""
        ckpt = path / "policy.safetensors" if path.is_dir() else path
    run: dict = {}  # the run's config.json, when the policy is in a run directory
    if (ckpt.parent / "config.json").is_file():
        try:
            run = json.loads((ckpt.parent / "config.json").read_text())
        except (OSError, ValueError):
            raise CheckpointError(f"{ckpt.parent / 'config.json'}: unreadable run config") from None
        if not isinstance(run, dict):
            raise CheckpointError(f"{ckpt.parent / 'config.json'}: not a run config")
    env_id = args.env or load_tensors(ckpt)[1].get("env_id") or run.get("resolved_env_id") or None
    # By default the run's own evaluation episodes: its last evaluation, replayed.
    episodes = args.episodes or run.get("eval_episodes") or 10
    seed = args.seed
    if seed is None:
        seed = run.get("evaluation_seed", evaluation_seed(run["seed"]) if isinstance(run.get("seed"), int) else 0)
    if not env_id:
        raise ConfigError(f"{ckpt}: no environment stored with the policy; pass --env")
    obs_dim, _, _ = env_spaces(env_id)
    if policy.obs_dim != obs_dim:
        raise CheckpointError(f"{ckpt}: policy takes {policy.obs_dim}-dim observations "
                              f"but {env_id} has {obs_dim}")
    res = evaluate(policy, env_id, episodes=episodes, seed=seed)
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
    """`bail info`: what a batch holds and how it was collected."""
    import csv
    import json

    from bail.data import load_batch
    from bail.info import describe_batch, format_description
    from bail.train import shipped_batch_path

    run = Path(args.dataset)
    if run.is_dir() and (run / "config.json").is_file():  # a run directory
        from bail.info import describe_run, format_run

        try:
            config = json.loads((run / "config.json").read_text())
            with open(run / "metrics.csv", newline="") if (run / "metrics.csv").exists() else open(os.devnull) as f:
                metrics = list(csv.DictReader(f))
        except (OSError, ValueError) as e:
            raise CheckpointError(f"{run}: unreadable run directory ({e})") from None
        described = describe_run(config, metrics, str(run))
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


TRAIN_SHORT = {  # the older short options of bail train and the config fields they set
    "dataset": ("--dataset",), "algo": ("--algo",), "env_id": ("--env",), "updates": ("--updates",),
    "eval_every": ("--eval-every",), "eval_episodes": ("--episodes",), "seed": ("--seed",),
    "clip_actions": ("--clip-actions",), "selection.fraction": ("--fraction",),
    "selection.augment": ("--augment",), "selection.envelope.ensemble": ("--ensemble",),
    "selection.envelope.ensemble_rule": ("--ensemble-rule",), "selection.weight_beta": ("--weight-beta",),
    "selection.weight_fraction": ("--weight-fraction",),
}
COLLECT_SHORT = {"env_id": ("--env",)}
SELECTION_TYPES = {"selection.envelope.ensemble": _positive}


def selecting() -> tuple[str, ...]:
    """The algorithms that select pairs (``bail select --algo``)."""
    from bail.algos.registry import algorithms

    return tuple(a.name for a in algorithms() if a.select is not None)


def table_titles() -> dict[str, str]:
    """The option group title of every config table: the table and the algorithms that read it."""
    from bail.algos.registry import algorithms, readers
    from bail.config import config_fields

    tables = {f.path.rpartition(".")[0] for a in algorithms() for f in config_fields(a.config)} - {""}
    return {t: f"[{t}] settings (--algo {', '.join(readers(t))})" for t in sorted(tables)}


# Every subcommand: its one-line help (the command list) and its description (its --help).
COMMANDS = {
    "train": ("train a policy from a batch (BAIL and its variants, BC, BCQ, ...)",
              "Train a policy from a batch. Every setting of the chosen algorithm's run configuration is "
              "an option below (grouped by table, each group naming the algorithms that read it) and a "
              "key of --config; the options given override the file; a setting the algorithm does not "
              "read is refused."),
    "envelope": ("fit the upper envelope, print fit statistics, plot Figure 1",
                 "Fit the upper envelope as bail train would for BAIL, with the [selection] settings of the "
                 "options below or of --config (a run file), print where the fit stopped, its tightness and "
                 "the clipping value C, and plot the envelope over the returns (paper Figure 1)."),
    "select": ("write the selected best actions as a dataset (D4RL HDF5 or Minari)",
               "Select the pairs as bail train would for --algo, with the [selection] settings of the "
               "options below or of --config, and write them as a dataset with their returns, envelope "
               "values, weights and source rows."),
    "evaluate": ("roll out a saved policy",
                 "Roll out a saved policy in its environment; by default with the run's own evaluation "
                 "seeds and episode count, which replays the run's last evaluation."),
    "collect": ("train a behaviour agent and record its replay buffer",
                "Train a behaviour agent (DDPG, SAC or TD3) in a Gymnasium MuJoCo task and write its whole "
                "ordered replay buffer as a batch, with the command and the final policy's statistics."),
    "sweep": ("run a grid of batches × algorithms × seeds (resumable)",
              "Run every unfinished cell of a sweep file (batches × algorithm variants × seeds) into one "
              "directory, locally or on Ray; running it again resumes."),
    "report": ("tables and the paper's figures from a sweep directory",
               "Write Table 1, the tables of every algorithm and the figures of a sweep directory, from its "
               "small files alone."),
    "plot": ("learning curves of run directories (seeds of one setting as mean ± std)",
             "Draw the learning curves of run directories in one PNG; runs that differ only in their seed "
             "are drawn as their mean ± std."),
    "info": ("describe a batch (transitions, episodes, returns, collection) or a run directory",
             "Describe a batch: its transitions, episodes, returns and how it was collected; or a run "
             "directory: its algorithm, data, seeds, progress and the versions it ran with."),
    "export": ("write a batch as a local Minari dataset",
               "Write a batch as a local Minari dataset, loadable with --dataset minari:<id>."),
}


def selection_choices() -> dict[str, tuple[str, ...]]:
    """The choices of the selection settings that take one of a few names."""
    from bail.envelope import ENSEMBLE_RULES
    from bail.returns import AUGMENT_MODES

    return {"selection.augment": AUGMENT_MODES, "selection.envelope.ensemble_rule": ENSEMBLE_RULES}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The `bail` argument parser: every subcommand, each with its options, or with ``command``
    the options of that subcommand only (the others listed by name), so that ``bail --version``,
    ``bail --help`` and a command's parsing import only what they use (JAX only where needed)."""
    from bail import __version__

    p = Parser(prog="bail", description="Best-Action Imitation Learning for batch deep RL.")
    p.add_argument("--version", action="version", version=f"bail {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    made = {name: sub.add_parser(name, help=line, description=text) for name, (line, text) in COMMANDS.items()}
    for name, parser in made.items():
        if command in (None, name):
            OPTIONS[name](parser)
    return p


def _train_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail train`."""
    from bail.algos.registry import algorithms, names

    p.add_argument("--config", metavar="FILE",
                   help="TOML file of settings with the nested keys of a run's config.json, e.g. "
                        "updates = 20000, [bc] batch_size = 256, [selection.envelope] K = 1000 "
                        "(a run's config.json itself is accepted too) (default: none)")
    p.add_argument("--out", help="run directory (default: runs/<dataset>-<algo>-s<seed>)")
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted run in --out with the settings of its config.json; "
                        "a larger --updates extends a finished run (refused where a schedule spans the run, "
                        "as IQL's cosine does), any other changed setting is refused")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--tensorboard", metavar="DIR", help="also log every evaluation (returns, normalised "
                   "scores, losses, pairs) as TensorBoard scalars in DIR; needs bail[tensorboard] (default: none)")
    p.add_argument("--wandb", metavar="PROJECT", help="also log every evaluation to the Weights & Biases project "
                   "PROJECT, offline unless WANDB_MODE says otherwise (written under WANDB_DIR, default ./wandb; "
                   "`wandb sync` uploads); needs bail[wandb] (default: none)")
    add_config_options(
        p, [a.config for a in algorithms()], short=TRAIN_SHORT,
        types={"updates": _positive, "eval_every": _positive, "eval_episodes": _positive, **SELECTION_TYPES},
        choices={"algo": names(), **selection_choices()},
        negative={"selection.envelope.clip": ("--no-clip",)},
        groups={"": "run settings", **table_titles()})
    p.set_defaults(func=cmd_train)


def _envelope_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail envelope`."""
    from bail.algos.registry import algorithm

    p.add_argument("--config", metavar="FILE", help="TOML run file, as for bail train --config (default: none)")
    p.add_argument("--out", default="envelope.png", help="plot file (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_config_options(
        p, [algorithm("bail").config], short={**TRAIN_SHORT, "env_id": ("--env",)},
        types=SELECTION_TYPES, choices=selection_choices(), helps=DATA_ENV_HELP,
        negative={"selection.envelope.clip": ("--no-clip",)}, groups={"": "data"},
        only=lambda path: path in ("dataset", "env_id", "seed", "clip_actions") or path.startswith("selection."))
    p.set_defaults(func=cmd_envelope)


def _select_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail select`."""
    from bail.algos.registry import algorithm

    p.add_argument("--config", metavar="FILE", help="TOML run file, as for bail train --config (default: none)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", help="output file: .h5/.hdf5 (D4RL layout) or .npz (default: none; give --out "
                       "or --minari)")
    where.add_argument("--minari", help="new local Minari dataset id, e.g. bail/hopper-selected-v0 (default: none)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file or --minari dataset "
                   "(never the input batch)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_config_options(
        p, [algorithm(name).config for name in selecting()], short=TRAIN_SHORT, types=SELECTION_TYPES,
        choices={"algo": selecting(), **selection_choices()}, helps=DATA_ENV_HELP,
        negative={"selection.envelope.clip": ("--no-clip",)}, groups={"": "data", **table_titles()},
        only=lambda path: path in ("dataset", "env_id", "algo", "seed", "clip_actions") or (
            "." in path and any(algorithm(name).selects_with(path) for name in selecting())))
    p.set_defaults(func=cmd_select)


def _evaluate_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail evaluate`."""
    p.add_argument("--policy", required=True, help="run directory or policy.safetensors (required)")
    p.add_argument("--env", help="Gymnasium env id (default: the one stored with the policy)")
    p.add_argument("--episodes", type=_positive, help="evaluation episodes (default: the run's eval_episodes, "
                   "else 10)")
    p.add_argument("--seed", type=int, help="episode i resets its environment with seed SEED + i (default: the "
                   "run's evaluation seed, so that the run's last evaluation is replayed; else 0)")
    p.add_argument("--snapshot", action="store_true", help="evaluate the training state an unfinished run saved "
                   "at its last evaluation (state.safetensors) instead of its final policy")
    p.set_defaults(func=cmd_evaluate)


def _collect_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail collect`."""
    from bail.agents import AGENTS
    from bail.collect import CollectConfig

    p.add_argument("--out", required=True, help="output file (.h5, .hdf5 or .npz) (required)")
    p.add_argument("--checkpoint-every", type=_positive, default=20_000,
                   help="steps between checkpoints (written to OUT.ckpt, removed at the end)")
    p.add_argument("--resume", action="store_true", help="continue from OUT.ckpt after an interruption")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_config_options(p, [CollectConfig], short=COLLECT_SHORT,
                       types={"steps": _positive, "start_steps": _non_negative, "eval_every": _positive,
                              "eval_episodes": _positive},
                       choices={"agent": AGENTS}, groups={"": "collection settings"})
    p.set_defaults(func=cmd_collect)


def _sweep_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail sweep`."""
    p.add_argument("--config", required=True,
                   help="sweep TOML file, e.g. experiments/quick.toml (required)")
    p.add_argument("--out", help="sweep directory (default: runs/<name>)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="where the cells run: this machine's processes, or Ray tasks")
    p.add_argument("--workers", type=_positive, default=1,
                   help="local worker processes, each pinned to a core (default: 1, this process)")
    p.add_argument("--address", help="Ray cluster address, only with --backend ray "
                                     "(default: a local Ray instance)")
    p.add_argument("--batch", action="append", metavar="NAME",
                   help="run (or list) only the cells of this batch, as `--status` names it; repeatable "
                        "(default: every batch)")
    p.add_argument("--seed", action="append", type=int, metavar="N",
                   help="run (or list) only the training cells of this seed; repeatable (default: every seed)")
    p.add_argument("--algo", action="append", metavar="NAME",
                   help="run (or list) only the training cells of this column, a name of the sweep file's "
                        "algos; repeatable (default: every column)")
    p.add_argument("--status", action="store_true",
                   help="list every cell as done, started or to do, and run nothing (safe while the sweep runs)")
    p.set_defaults(func=cmd_sweep)


def _report_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail report`."""
    p.add_argument("experiment", nargs="+", metavar="DIR", help="a sweep directory (e.g. runs/quick), or run "
                   "directories of bail train")
    p.add_argument("--out", help="output directory (default: SWEEP/report; for run directories, ./report)")
    p.set_defaults(func=cmd_report)


def _plot_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail plot`."""
    p.add_argument("runs", nargs="+", metavar="RUN", help="bail train run directories")
    p.add_argument("--out", default="curves.png", help="PNG file (default: curves.png)")
    p.add_argument("--normalised", "--normalized", action="store_true",
                   help="D4RL-normalised scores instead of returns (Hopper, Walker2d, HalfCheetah, Ant)")
    p.set_defaults(func=cmd_plot)


def _info_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail info`."""
    p.add_argument("dataset", help="batch file (.h5/.hdf5/.npz), minari:<id>, 'shipped', or a run directory")
    p.add_argument("--json", action="store_true", help="print the description as one JSON object")
    p.set_defaults(func=cmd_info)


def _export_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail export`."""
    p.add_argument("--dataset", required=True, help="batch file (.h5/.npz) (required)")
    p.add_argument("--minari", required=True, help="new dataset id, e.g. bail/hopper-ddpg-v0 (required)")
    p.add_argument("--env", help="Gymnasium env id whose spaces to store (default: the batch's)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset of that id")
    p.add_argument("--author", help="the dataset's author (default: the batch's author, else 'bail <version>')")
    p.set_defaults(func=cmd_export)


OPTIONS = {"train": _train_options, "envelope": _envelope_options, "select": _select_options,
           "evaluate": _evaluate_options, "collect": _collect_options, "sweep": _sweep_options,
           "report": _report_options, "plot": _plot_options, "info": _info_options, "export": _export_options}
# bail envelope and bail select use the env to check the batch's dimensions and action bounds.
DATA_ENV_HELP = {"env_id": "Gymnasium env id whose observation and action spaces the batch must fit; none = "
                           "the env id stored with the dataset"}


def main(argv: list[str] | None = None) -> int:
    """Run the `bail` command on ``argv``; returns the exit status (2 for bad input, 130 on Ctrl-C)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else "")
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse has printed its one line (or the help text)
        return int(e.code or 0)
    if args.command is None:  # no command: the usage and the list of commands
        parser.print_help(sys.stderr)
        return 2
    args.argv = argv
    # one line per warning, without the colour codes some libraries (Gymnasium) put in theirs
    warnings.formatwarning = lambda msg, *_args, **_kw: f"bail: warning: {ANSI.sub('', str(msg))}\n"
    try:
        args.func(args)
        sys.stdout.flush()  # here, so that a closed pipe is caught below and not at exit
    except BrokenPipeError:  # the reader stopped early (bail info | head): quietly, as the docs of signal advise
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except BailError as e:
        print(f"bail: error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        hint = getattr(args, "on_interrupt", None)
        print(f"\nbail: interrupted{'; ' + hint() if hint else ''}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
