"""The algorithm registry (docs/design.md §4.0): every algorithm joins bail with one module.

An algorithm module describes itself once, as an :class:`Algorithm` passed to :func:`register`:
its name, its config tables, the builder of its training :class:`bail.loop.Program`, its policy
class, its relative cost per update, its report label, and whether it selects pairs (and fits an
envelope to do so). ``bail train`` and its generated options, ``bail select``, the sweep, the
report and the shared conformance test (tests/test_algorithms.py) read this registry and nothing
else, so an algorithm added here appears in all of them.

A run's configuration is a :class:`TrainConfig`: the shared run fields, plus the tables of its
algorithm, and only those (``config_class`` makes one frozen dataclass per algorithm). Settings
the algorithm does not read are refused by :func:`configure`, naming them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, is_dataclass, make_dataclass
from typing import Any

from bail.config import apply_overrides, check_ranges, config_fields, leaf_paths
from bail.errors import ConfigError

# Keys of a run's config.json that record what a run resolved and ran with, not settings.
RECORD_KEYS = ("resolved_env_id", "resolved_dataset", "bail_version", "evaluation_seed", "versions")


@dataclass(frozen=True)
class TrainConfig:
    """The settings every run shares (``bail train``), stored at the top of its ``config.json``
    and read from ``bail train --config run.toml``; the algorithm's own tables follow them.

    Attributes:
        dataset: batch file (.h5/.npz) or minari:<id>; None = the shipped batch
        algo: the algorithm: a name in the registry (bail train --help lists them)
        env_id: Gymnasium env id to evaluate in; None = the env id stored with the dataset
        updates: policy updates (BC steps; BCQ or progressive iterations); our CPU-sized
            default: the paper's Table 1 reports 1 M updates (§5)
        eval_every: updates between evaluations; our choice (the paper does not say how often it evaluated)
        eval_episodes: evaluation episodes; paper §5: "the test return averaged over 10 episodes"
        seed: the run's seed; every seed it derives (envelope split and initialisation, minibatch
            draws, evaluation episodes) is bail.seeds'
        clip_actions: clip out-of-bound actions (with a warning) instead of failing
    """

    dataset: str | None = None
    algo: str = "bail"
    env_id: str | None = None
    updates: int = 100_000
    eval_every: int = 5_000
    eval_episodes: int = 10
    seed: int = 0
    clip_actions: bool = False

    def __post_init__(self) -> None:
        check_ranges(self, positive=("updates", "eval_every", "eval_episodes"), nonnegative=("seed",))

    def __reduce__(self):
        # The per-algorithm classes are made at run time: pickle (a sweep's worker processes)
        # rebuilds one from the registry by its algorithm's name.
        return _rebuild, (type(self) is TrainConfig, {f.name: getattr(self, f.name) for f in fields(self)})


def _rebuild(bare: bool, values: dict[str, Any]) -> TrainConfig:
    return TrainConfig(**values) if bare else algorithm(values["algo"]).config(**values)


RUN_KEYS = tuple(f.name for f in fields(TrainConfig))


@dataclass(frozen=True)
class Algorithm:
    """One registered algorithm.

    Attributes:
        name: its ``--algo`` name
        label: its name in report tables and figure legends
        tables: (table name, config dataclass) of the run config's tables, e.g. (("bcq", BCQConfig),)
        program: ``program(config, batch, act_low, act_high, selection) -> Program``: the training
            program on the batch (``selection``: the pairs ``select`` kept, or None)
        policy: the class of the exported policy: ``policy.load(path)`` reads a saved one
        reads: the dotted paths (tables or fields) within ``tables`` that the algorithm reads;
            None: all of them. Only these are settable and stored in config.json
        cost: a run's cost per update relative to a BC update, for the sweep's schedule: a
            number, or ``cost(config) -> float`` where the settings change it
        select: ``select(config, batch, progress) -> Selection``: the pairs it imitates, saved by
            the run and written by ``bail select``; None: it trains on the whole batch
        envelope: where ``select`` fits an upper envelope (the run writes envelope.json and
            envelope.png, the report draws Figure 1), ``envelope(config, batch, progress) ->
            (envelope, V, G)``: that fit alone, with its unclipped values V and the returns G it
            was fitted to (``bail envelope``); None: no envelope
        select_reads: the dotted paths (tables or fields) that ``select`` reads, the settings of
            ``bail select --algo NAME``; None: every setting the algorithm reads
        episodes: whether it computes returns over the batch's episodes, so that a batch of the
            pairs ``bail select`` kept (not episodes) is refused; None: whether it selects
        horizon: ``horizon(config) -> str | None``: what in a run of ``config`` spans its total
            ``updates`` (a schedule over the run), in words, or None when nothing does. A run
            with a horizon cannot be extended by ``--resume --updates N`` to the run started with
            N, so bail refuses to; None (the default): no setting ever gives one
        aliases: (short name, dotted setting) pairs: ``--fraction`` for ``selection.fraction``
            on the command line, ``fraction = 0.1`` in a sweep's variant (a boolean one also
            ``--no-clip``); one short name means one setting across the registry
        small: (dotted setting, values) pairs that make a run small and quick (small networks, a
            short envelope fit), as ``bail train`` options take them: what tests run with
    """

    name: str
    label: str
    tables: tuple[tuple[str, type], ...]
    program: Callable[..., Any]
    policy: Any  # a class with load(path)
    reads: tuple[str, ...] | None = None
    cost: float | Callable[[Any], float] = 1.0
    select: Callable[..., Any] | None = None
    envelope: Callable[..., Any] | None = None
    select_reads: tuple[str, ...] | None = None
    episodes: bool | None = None
    horizon: Callable[[Any], str | None] | None = None
    aliases: tuple[tuple[str, str], ...] = ()
    small: tuple[tuple[str, tuple[str, ...]], ...] = ()
    config: type = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "config", _config_class(self))
        if self.episodes is None:
            object.__setattr__(self, "episodes", self.select is not None)
        settable = {f.path for f in config_fields(self.config)}
        for path in self.reads or ():
            if not any(p == path or p.startswith(path + ".") for p in settable):
                raise ValueError(f"algorithm {self.name}: reads names {path!r}, which is no field of its tables")

    def cost_of(self, config: TrainConfig) -> float:
        """A run of ``config``'s cost per update relative to a BC update."""
        return self.cost(config) if callable(self.cost) else float(self.cost)

    def defaults(self) -> TrainConfig:
        """The default run configuration of this algorithm."""
        return self.config(algo=self.name)

    def spans_run(self, config: TrainConfig) -> str | None:
        """What in a run of ``config`` spans its total updates (see ``horizon``), or None: a run
        of ``config`` extended to N updates then equals the run started with N."""
        return None if self.horizon is None else self.horizon(config)

    def selects_with(self, path: str) -> bool:
        """Whether ``select`` reads the dotted setting ``path`` (a run field, or one of its tables')."""
        if self.select is None:
            return False
        if self.select_reads is None or path.split(".")[0] in RUN_KEYS:
            return self.reads_path(path)
        return any(path == r or path.startswith(r + ".") or r.startswith(path + ".") for r in self.select_reads)

    def reads_path(self, path: str) -> bool:
        """Whether the dotted setting ``path`` (a run field, or a field or table of its tables) is read."""
        if path.split(".")[0] in RUN_KEYS:
            return True
        if self.reads is None:
            return path.split(".")[0] in dict(self.tables)
        return any(path == r or path.startswith(r + ".") or r.startswith(path + ".") for r in self.reads)

    def stored(self, config: TrainConfig) -> dict[str, Any]:
        """``config`` as its config.json stores it: the run fields and the settings it reads."""
        def keep(table: dict, prefix: str) -> dict:
            out = {}
            for key, value in table.items():
                path = prefix + key
                if not self.reads_path(path):
                    continue
                read_whole = self.reads is None or any(path == r or path.startswith(r + ".") for r in self.reads)
                out[key] = value if read_whole or not isinstance(value, dict) else keep(value, path + ".")
            return out
        return keep(asdict(config), "")


def _config_class(algorithm: Algorithm) -> type:
    """The frozen TrainConfig subclass with ``algorithm``'s tables, documented for the generated options."""
    for name, cls in algorithm.tables:
        if name in RUN_KEYS or not (isinstance(cls, type) and is_dataclass(cls)):
            raise ValueError(f"algorithm {algorithm.name}: table {name!r} must be a new name and a dataclass")
    cls = make_dataclass(f"TrainConfig[{algorithm.name}]",
                         [(name, table, field(default_factory=table)) for name, table in algorithm.tables],
                         bases=(TrainConfig,), frozen=True)
    entries = "".join(f"\n    {name}: the [{name}] table ({table.__name__})" for name, table in algorithm.tables)
    cls.__doc__ = (TrainConfig.__doc__ or "").rstrip() + entries + "\n"
    cls.__module__ = __name__
    return cls


_REGISTRY: dict[str, Algorithm] = {}  # filled by the modules bail.algos imports


def register(algorithm: Algorithm) -> Algorithm:
    """Add ``algorithm`` to the registry (a second one of the same name replaces the first: a
    module imported again registers again) and return it; ValueError for a short name (alias)
    that another algorithm gives another setting."""
    known = aliases()
    for short, path in algorithm.aliases:
        if known.get(short, path) != path:
            raise ValueError(f"algorithm {algorithm.name}: alias {short!r} is {known[short]!r} elsewhere, not {path!r}")
    _REGISTRY[algorithm.name] = algorithm
    return algorithm


def aliases() -> dict[str, str]:
    """Every registered short name (``Algorithm.aliases``) and the dotted setting it stands for."""
    return {short: path for a in _REGISTRY.values() for short, path in a.aliases}


@dataclass(frozen=True)
class Paper:
    """How ``bail report`` lays out the paper's results, set by the module of the algorithm the
    paper is about (:func:`set_paper`), so that the report itself names no algorithm.

    Attributes:
        table1: the columns of the paper's Table 1 after the final behaviour policy, in order
        gain: (column, against): Table 1's last column, the gain of the one over the other
        figures: (file, what the paper calls it or None, the columns it compares or None for
            every column): the learning-curve figures, each drawn when at least two of its
            columns ran (the every-column one always)
        legends: the figure legends of the paper's named variants (sweep columns that are no
            algorithm's name; an algorithm's legend is its label)
        baseline: the column the report compares the others with, unless a sweep names one
        envelopes: the column whose first seed's envelope.png is each batch's Figure 1
    """

    table1: tuple[str, ...]
    gain: tuple[str, str]
    figures: tuple[tuple[str, str | None, tuple[str, ...] | None], ...]
    legends: dict[str, str]
    baseline: str
    envelopes: str


_PAPER: list[Paper] = []


def set_paper(paper: Paper) -> None:
    """Set the report's layout of the paper's results (see :class:`Paper`)."""
    _PAPER[:] = [paper]


def paper() -> Paper:
    """The report's layout of the paper's results."""
    return _PAPER[0]


def unregister(name: str) -> None:
    """Remove an algorithm (tests that register one of their own)."""
    _REGISTRY.pop(name, None)


def names() -> tuple[str, ...]:
    """The registered algorithm names, in registration order."""
    return tuple(_REGISTRY)


def algorithms() -> tuple[Algorithm, ...]:
    """The registered algorithms, in registration order."""
    return tuple(_REGISTRY.values())


def algorithm(name: Any) -> Algorithm:
    """The registered algorithm ``name``; ConfigError naming the choices when there is none."""
    if not isinstance(name, str) or name not in _REGISTRY:
        raise ConfigError(f"unknown algorithm {name!r}; choose from {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def policy_owner(meta: dict[str, str]) -> str:
    """The name of the algorithm that saved a policy file with metadata ``meta``: its ``algo``;
    the files of bail before the registry name none, and were BCQ's (``policy`` "bcq") or BC's."""
    return meta.get("algo") or ("bcq" if meta.get("policy") == "bcq" else "bc")


def readers(path: str) -> list[str]:
    """The algorithms that read the dotted setting ``path``."""
    return [a.name for a in algorithms() if a.reads_path(path)]


def configure(*layers: tuple, base: TrainConfig | None = None) -> TrainConfig:
    """The run configuration of the algorithm the layers name (the last ``algo`` given; else
    ``base``'s, else ``bail``): ``base`` (or the algorithm's defaults), then each layer's nested
    table, applied in order. A layer is (table, where it came from) or (table, where, name), with
    ``name(path)`` how the user wrote the setting ``path`` (an option, say), for messages.

    A setting the algorithm does not read raises ConfigError naming it and the algorithms that
    do read it; the checks of :func:`bail.config.apply_overrides` apply to the rest.
    """
    algo = base.algo if base is not None else "bail"
    for table, *_ in layers:
        if isinstance(table, dict) and "algo" in table:
            algo = table["algo"]
    spec = algorithm(algo)
    config = base if base is not None and base.algo == spec.name else spec.defaults()
    for table, where, *named in layers:
        name = named[0] if named else str
        for path in leaf_paths(table):
            if path and not spec.reads_path(path):
                others = [a for a in readers(path) if a != spec.name]
                if others:
                    raise ConfigError(f"{where}: {name(path)} is not a setting of --algo {spec.name} "
                                      f"(it is read by {', '.join(others)})")
        config = apply_overrides(config, table, where)
    return config


def read_stored(stored: dict[str, Any], where: str) -> TrainConfig:
    """The configuration stored in a run's config.json (``where``, for messages). Tables of other
    algorithms, which the config.json of bail before the registry held, are ignored: the run did
    not read them. ConfigError for an algorithm bail does not have, or malformed settings."""
    if not isinstance(stored, dict):
        raise ConfigError(f"{where}: does not describe a training run")
    spec = algorithm(stored.get("algo", "bail"))
    own = {f.name for f in fields(spec.config)}
    table = {k: v for k, v in stored.items() if k in own}
    return apply_overrides(spec.defaults(), table, where)


__all__ = ["RECORD_KEYS", "RUN_KEYS", "Algorithm", "Paper", "TrainConfig", "algorithm", "algorithms", "aliases",
           "configure", "names", "paper", "policy_owner", "read_stored", "readers", "register", "set_paper",
           "unregister"]
