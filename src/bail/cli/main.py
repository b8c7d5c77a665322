"""The ``bail`` command (docs/design.md §6): its parser and command table. Thin: the options are
parsed into configs (bail.cli.options) and each command calls the library (bail.cli.commands).

Every project error (BailError) becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import os

# NumPy's small-matrix products in roll-outs are fastest single-threaded (docs/design.md §3); this only
# takes effect if set before NumPy is first imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import difflib  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import warnings  # noqa: E402

from bail.cli.commands import (  # noqa: E402
    cmd_collect,
    cmd_envelope,
    cmd_evaluate,
    cmd_export,
    cmd_info,
    cmd_plot,
    cmd_report,
    cmd_select,
    cmd_sweep,
    cmd_train,
)
from bail.cli.options import (  # noqa: E402
    CONFIG_DEST,
    Parser,
    add_config_options,
    negative_options,
    non_negative,
    positive,
    selecting,
    short_options,
    table_titles,
)
from bail.errors import BailError  # noqa: E402

ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")  # terminal colour and cursor codes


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
        p, [a.config for a in algorithms()], short=short_options(),
        types={"updates": positive, "eval_every": positive, "eval_episodes": positive},
        choices={"algo": names()}, negative=negative_options(), groups={"": "run settings", **table_titles()})
    p.set_defaults(func=cmd_train)


def _envelope_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail envelope`."""
    from bail.algos.registry import algorithms

    spec = next(a for a in algorithms() if a.envelope is not None)  # the first that fits one: the paper's
    p.add_argument("--config", metavar="FILE", help="TOML run file, as for bail train --config (default: none)")
    p.add_argument("--out", default="envelope.png", help="plot file (PNG)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_config_options(
        p, [spec.config], short=short_options(), helps=DATA_ENV_HELP, negative=negative_options(),
        groups={"": "data"}, only=lambda path: path in DATA_FIELDS or ("." in path and spec.selects_with(path)))
    p.set_defaults(func=cmd_envelope, **{CONFIG_DEST + "algo": spec.name})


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
        p, [algorithm(name).config for name in selecting()], short=short_options(), choices={"algo": selecting()},
        helps=DATA_ENV_HELP, negative=negative_options(), groups={"": "data", **table_titles()},
        only=lambda path: path in (*DATA_FIELDS, "algo") or (
            "." in path and any(algorithm(name).selects_with(path) for name in selecting())))
    p.set_defaults(func=cmd_select)


def _evaluate_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail evaluate`."""
    p.add_argument("--policy", required=True, help="run directory or policy.safetensors (required)")
    p.add_argument("--env", help="Gymnasium env id (default: the one stored with the policy)")
    p.add_argument("--episodes", type=positive, help="evaluation episodes (default: the run's eval_episodes, "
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
    p.add_argument("--checkpoint-every", type=positive, default=20_000,
                   help="steps between checkpoints (written to OUT.ckpt, removed at the end)")
    p.add_argument("--resume", action="store_true", help="continue from OUT.ckpt after an interruption")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_config_options(p, [CollectConfig], short={"env_id": ("--env",)},
                       types={"steps": positive, "start_steps": non_negative, "eval_every": positive,
                              "eval_episodes": positive},
                       choices={"agent": AGENTS}, groups={"": "collection settings"})
    p.set_defaults(func=cmd_collect)


def _sweep_options(p: argparse.ArgumentParser) -> None:
    """The options of `bail sweep`."""
    p.add_argument("--config", required=True,
                   help="sweep TOML file, e.g. experiments/quick.toml (required)")
    p.add_argument("--out", help="sweep directory (default: runs/<name>)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="where the cells run: this machine's processes, or Ray tasks")
    p.add_argument("--workers", type=positive, default=1,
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
# The run fields of bail envelope and bail select: the data. They use the env to check the batch's
# dimensions and action bounds.
DATA_FIELDS = ("dataset", "env_id", "seed", "clip_actions")
DATA_ENV_HELP = {"env_id": "Gymnasium env id whose observation and action spaces the batch must fit; none = "
                           "the env id stored with the dataset"}


def main(argv: list[str] | None = None) -> int:
    """Run the `bail` command on ``argv``; returns the exit status (2 for bad input, 130 on Ctrl-C)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else "")
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:
            parser.error(_unrecognized(extra, parser, args.command))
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




def _unrecognized(extra: list[str], parser: argparse.ArgumentParser, command: str | None) -> str:
    """argparse's message for arguments no option takes, with the closest option of the command
    to the first unknown one ("did you mean --updates?")."""
    message = f"unrecognized arguments: {' '.join(extra)}"
    commands = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
    unknown = next((a.split("=")[0] for a in extra if a.startswith("--")), None)
    if commands is None or command is None or unknown is None:
        return message
    close = difflib.get_close_matches(unknown, list(commands.choices[command]._option_string_actions), n=1)
    return message + (f" (did you mean {close[0]}?)" if close else "")

