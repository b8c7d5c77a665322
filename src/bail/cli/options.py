"""The options of ``bail``'s commands: the parser class, the options generated from config
dataclasses, and the run configuration they give."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NoReturn

from bail.errors import ConfigError

CONFIG_DEST = "config:"  # argparse dest prefix of the options generated from config dataclasses
RUN_SHORT = {  # the short options of the run fields
    "dataset": ("--dataset",), "algo": ("--algo",), "env_id": ("--env",), "updates": ("--updates",),
    "eval_every": ("--eval-every",), "eval_episodes": ("--episodes",), "seed": ("--seed",),
    "clip_actions": ("--clip-actions",),
}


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
    short names in ``negative``); ``types`` and ``choices`` refine the parsing of some fields (a
    field whose dataclass names its values takes those by itself). The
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
            if f.path in choices or f.choices:
                kwargs.update(choices=list(choices.get(f.path) or f.choices or ()), metavar=None)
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


positive = _int_at_least(1, "positive")
non_negative = _int_at_least(0, "non-negative")


def short_options() -> dict[str, tuple[str, ...]]:
    """The short options of ``bail train``: the run fields', and the registered aliases
    (``Algorithm.aliases``) of the algorithms' settings that are not switches (see
    :func:`negative_options`)."""
    from bail.algos.registry import aliases

    switches = _switches()
    return {**RUN_SHORT, **{path: ("--" + short,) for short, path in aliases().items() if path not in switches}}


def negative_options() -> dict[str, tuple[str, ...]]:
    """The aliases of the boolean settings, as the negations they are given as: ``--no-clip``
    for ``clip`` (a default on)."""
    from bail.algos.registry import aliases

    switches = _switches()
    return {path: ("--no-" + short,) for short, path in aliases().items() if path in switches}


def _switches() -> set[str]:
    from bail.algos.registry import algorithms
    from bail.config import config_fields

    return {f.path for a in algorithms() for f in config_fields(a.config) if f.type is bool}


def option_of(path: str) -> str:
    """How ``bail train`` spells the setting ``path``: its short option, else its long one."""
    return (short_options().get(path) or (_option_name(path),))[0]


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


def default_out(dataset: str | None, algo: str, seed: int) -> Path:
    """The run directory of a run without --out: runs/<dataset>-<algo>-s<seed>, numbered on when taken."""
    from bail.rundir import RunDir

    stem = "shipped" if dataset is None else Path(dataset.replace("minari:", "")).stem
    base = Path("runs") / f"{stem}-{algo}-s{seed}"
    out, i = base, 1
    while RunDir(out).started:
        out, i = Path(f"{base}-{i}"), i + 1
    return out


def train_config(args):
    """The run's TrainConfig (of ``bail train``, ``envelope`` or ``select``): its algorithm's
    defaults (or, with --resume, the run's own config.json), then the --config file, then the
    options given on the command line; a setting the algorithm does not read is refused."""
    from bail.algos.registry import RECORD_KEYS, algorithm, configure, read_stored
    from bail.config import read_table_file
    from bail.rundir import RunDir

    resume = getattr(args, "resume", False)
    if resume and not args.out:
        raise ConfigError("--resume needs --out, the run directory to continue")
    stored = RunDir(args.out).config() if resume else None
    layers: list = []
    if args.config:
        table = read_table_file(args.config)
        if "bail_version" in table:  # a run's config.json: the settings its run read
            stored_config = read_stored(table, args.config)
            table = algorithm(stored_config.algo).stored(stored_config)
        layers.append(({k: v for k, v in table.items() if k not in RECORD_KEYS}, args.config))
    layers.append((given_config(args), "command line", option_of))
    return configure(*layers, base=stored)


