"""Sweep specification (docs/design.md §8): a TOML file → batch cells and training cells.

A sweep is a grid of batches (collected with a behaviour agent, or existing files) × algorithm
variants × training seeds. Its directory holds

    sweep.json                              the parsed specification (a sweep resumes only into its own)
    batches/<batch>.h5, batches/<batch>.json  collected batches and every batch's attributes
    runs/<batch>/<variant>/s<seed>/         one `bail train` run directory per training cell

Example (``experiments/quick.toml``)::

    name = "quick"
    seeds = [0, 1, 2]
    algos = ["bail", "bcq", "bc", "no-clip"]      # algorithm names or [variants] names
    baseline = "bail"                             # the report's reference column (default bail)

    [train]                                       # TrainConfig fields shared by every cell
    updates = 20000                               # (any key of a run's config.json but the cell's
    eval_every = 2000                             # own dataset, env_id, algo and seed)
    bc.batch_size = 256                           # nested tables too: [train.bc] batch_size = 256

    [variants]                                    # named ablations of an algorithm
    no-clip = { algo = "bail", clip = false }     # an algorithm's aliases (clip, fraction, ...) stand for its keys
    bcq = { algo = "bcq", seeds = [0] }           # a variant's own seeds replace the top-level list
    big-k = { algo = "bail", selection = { envelope = { K = 100000 } } }  # any [train] key

    [[batches]]                                   # a batch collected by the sweep
    env = "Walker2d-v5"
    agent = "ddpg"
    noise = 0.5
    steps = 200000
    seeds = [0]                                   # one batch per seed
    # ddpg_output_init = "torch"                  # as bail collect --ddpg-output-init; the name gains -torch

    [[batches]]                                   # an existing file ("shipped" = the packaged batch)
    env = "Hopper-v5"                             # or minari:<id>; paths are relative to the
    dataset = "shipped"                           # working directory, like bail train --dataset;
                                                  # ~ is the home directory
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from bail.agents import AGENTS
from bail.algos.registry import RUN_KEYS, TrainConfig, algorithm, algorithms, aliases, configure, readers
from bail.collect import CollectConfig
from bail.config import leaf_paths, merge, nest, read_table_file
from bail.data import shipped_batch_path
from bail.envs import env_spaces
from bail.errors import ConfigError
from bail.sweep.cells import CollectCell, TrainCell

CELL_KEYS = ("dataset", "env_id", "algo", "seed")  # TrainConfig fields every cell sets itself


def train_keys() -> tuple[str, ...]:
    """The keys of [train] and of a variant: the run fields a cell does not set itself and the
    tables of every registered algorithm."""
    tables = dict.fromkeys(name for a in algorithms() for name, _ in a.tables)
    return (*(k for k in RUN_KEYS if k not in CELL_KEYS), *tables)


def _read_by(table: dict[str, Any], algo: str, prefix: str = "") -> dict[str, Any]:
    """The part of the nested ``table`` that algorithm ``algo`` reads."""
    spec = algorithm(algo)
    out = {}
    for key, value in table.items():
        path = prefix + key
        if spec.reads_path(path):
            out[key] = _read_by(value, algo, path + ".") if isinstance(value, dict) else value
    return out


COLLECT_KEYS = ("agent", "noise", "steps", "seeds", "start_steps", "ddpg_output_init")
BATCH_KEYS = ("env", *COLLECT_KEYS, "dataset", "name")


@dataclass(frozen=True)
class Variant:
    """A named algorithm setting: one column of the results."""

    name: str
    algo: str
    seeds: tuple[int, ...] | None = None  # training seeds of this variant; None: the sweep's seeds
    overrides: dict[str, Any] = field(default_factory=dict)  # its TrainConfig keys, nested (aliases expanded)

    def train_config(self, shared: dict[str, Any]) -> TrainConfig:
        """The configuration of this variant's cells: its algorithm's defaults, the settings of
        the sweep's [train] table ``shared`` that its algorithm reads, then its own settings."""
        return configure((_read_by(shared, self.algo), "[train]"),
                         ({**self.overrides, "algo": self.algo}, f"[variants.{self.name}]"))


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep: its specification, collection cells, training cells and each batch's dataset."""

    name: str
    spec: dict[str, Any]  # the TOML contents, as stored in sweep.json
    collect: tuple[CollectCell, ...]
    train: tuple[TrainCell, ...]
    batch_sources: dict[str, str] = field(default_factory=dict)  # batch name → dataset path

    def only(self, batches: list[str] | None = None, seeds: list[int] | None = None,
             algos: list[str] | None = None) -> Sweep:
        """The same sweep with the cells of the named batches, training seeds and ``algos`` columns
        alone (None: all of them; its specification, and so its ``sweep.json``, is the whole
        sweep's): a part runs while other batches are not there yet, one seed of every column
        first, or the cheap columns before the costly ones. The collections of the kept batches
        stay, as their training cells need them. An unknown name or seed raises ConfigError
        listing the sweep's."""
        batches = list(self.batch_sources) if batches is None else batches
        unknown = [b for b in batches if b not in self.batch_sources]
        if unknown:
            raise ConfigError(f"no batch {unknown[0]!r} in sweep {self.name}; its batches are "
                              f"{', '.join(self.batch_sources)}")
        own = sorted({t.seed for t in self.train})
        missing = [s for s in seeds or () if s not in own]
        if missing:
            raise ConfigError(f"no training seed {missing[0]} in sweep {self.name}; its seeds are "
                              f"{', '.join(map(str, own))}")
        columns = list(dict.fromkeys(t.variant for t in self.train))
        absent = [a for a in algos or () if a not in columns]
        if absent:
            raise ConfigError(f"no column {absent[0]!r} in sweep {self.name}; its algos are "
                              f"{', '.join(columns)}")
        keep = set(batches)
        train = tuple(t for t in self.train if t.batch in keep and (seeds is None or t.seed in seeds)
                      and (algos is None or t.variant in algos))
        return replace(self, collect=tuple(c for c in self.collect if c.batch in keep), train=train,
                       batch_sources={k: v for k, v in self.batch_sources.items() if k in keep})


def _table(d: Any, where: str, keys: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise ConfigError(f"{where} must be a table")
    unknown = sorted(set(d) - set(keys))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(keys)}")
    return d


def _no_cell_keys(table: Any, where: str) -> None:
    """ConfigError for a [train] or [variants] key that the sweep sets per cell."""
    given = [k for k in CELL_KEYS if isinstance(table, dict) and k in table]
    if given:
        raise ConfigError(f"{where}: {given[0]} is set by the sweep for each cell (dataset and env_id "
                          "by [[batches]], algo by algos or [variants], seed by seeds); remove it")


def _int_list(x: Any) -> bool:
    return isinstance(x, list) and bool(x) and all(isinstance(i, int) and not isinstance(i, bool) for i in x)


def _batch_name(b: dict[str, Any], seed: int | None) -> str:
    if "name" in b:
        return str(b["name"]) + ("" if seed is None else f"-b{seed}")
    if seed is None:
        return f"{b['env']}-{Path(str(b['dataset'])).stem}"
    init = b.get("ddpg_output_init", "small")
    tail = "" if init == "small" else f"-{init}"
    return f"{b['env']}-{b.get('agent', 'ddpg')}-sigma{b.get('noise', 0.5)}{tail}-b{seed}"


def _unique(name: str, taken: dict[str, str]) -> str:
    if name in taken:
        raise ConfigError(f"two [[batches]] entries are both named {name!r}; set name = ... on one")
    return name


def sweep_from_spec(spec: dict[str, Any], out: str | Path) -> Sweep:
    """The cells of a parsed sweep specification, with paths under ``out``; raises ConfigError
    naming the offending key for anything malformed."""
    out = Path(out)
    _table(spec, "sweep", ("name", "seeds", "algos", "baseline", "train", "variants", "batches"))
    seeds = spec.get("seeds", [0])
    if not _int_list(seeds):
        raise ConfigError("seeds must be a non-empty list of integers")
    shared = spec.get("train", {})
    if not isinstance(shared, dict):
        raise ConfigError("[train] must be a table")
    _no_cell_keys(shared, "[train]")
    for leaf in leaf_paths(shared):
        if not readers(leaf):
            raise ConfigError(f"[train]: unknown key {leaf!r}; no algorithm reads it (the keys: "
                              f"{', '.join(train_keys())})")
    variants = _variants(spec.get("variants", {}), shared)
    algos = _columns(spec, variants, shared)
    configs = {a: variants[a].train_config(shared) for a in algos}
    batches = spec.get("batches")
    if not isinstance(batches, list) or not batches:
        raise ConfigError("a sweep needs at least one [[batches]] entry")
    collect, train = [], []
    sources: dict[str, str] = {}  # batch name → dataset path
    for i, b in enumerate(batches):
        cells, entries = _batch_entries(b, f"[[batches]] #{i + 1}", out, sources)
        collect += cells
        for name, dataset, needs in entries:
            for algo in algos:
                for seed in variants[algo].seeds or seeds:
                    cfg = replace(configs[algo], dataset=dataset, env_id=b["env"], seed=seed)
                    train.append(TrainCell(name, algo, seed, cfg, out / "runs" / name / algo / f"s{seed}", needs))
    return Sweep(str(spec.get("name", out.name)), spec, tuple(collect), tuple(train), sources)


def _variants(vspec: Any, shared: dict[str, Any]) -> dict[str, Variant]:
    """Every algorithm as the variant of its name, and the [variants] table's (aliases expanded)."""
    known = tuple(a.name for a in algorithms())
    variants = {a: Variant(a, a) for a in known}
    if not isinstance(vspec, dict):
        raise ConfigError("[variants] must be a table")
    short = aliases()
    for name, v in vspec.items():
        where = f"[variants.{name}]"
        _no_cell_keys({k: x for k, x in v.items() if k != "algo"} if isinstance(v, dict) else v, where)
        v = dict(_table(v, where, ("algo", "seeds", *short, *train_keys())))
        if "algo" not in v:
            raise ConfigError(f"{where}: algo is required (one of {', '.join(known)})")
        if v["algo"] not in known:
            raise ConfigError(f"{where}: algo must be one of {', '.join(known)}, got {v['algo']!r}")
        if "seeds" in v and not _int_list(v["seeds"]):
            raise ConfigError(f"{where}: seeds must be a non-empty list of integers")
        algo, own_seeds = v.pop("algo"), v.pop("seeds", None)
        given = {k: v.pop(k) for k in short if k in v}
        long = set(leaf_paths(v))
        for key in given:  # an alias and its long form both set
            if any(p == short[key] or p.startswith(short[key] + ".") for p in long):
                raise ConfigError(f"{where}: {key} and {short[key]} set the same field; keep one")
        overrides = merge(v, nest({short[k]: x for k, x in given.items()}))
        variant = Variant(name, algo, tuple(own_seeds) if own_seeds else None, overrides)
        variant.train_config(shared)  # a malformed setting fails here, naming its variant
        variants[name] = variant
    return variants


def _columns(spec: dict[str, Any], variants: dict[str, Variant], shared: dict[str, Any]) -> list[str]:
    """The sweep's ``algos``: its columns, each a variant, checked with its baseline and [train]."""
    algos = spec.get("algos", [TrainConfig.algo])
    if not isinstance(algos, list) or not algos:
        raise ConfigError(f"algos must list names from {', '.join(variants)}")
    for a in algos:
        if a not in variants:
            raise ConfigError(f"algos must list names from {', '.join(variants)} (or define them in "
                              f"[variants]); got unknown {a!r}")
    if "baseline" in spec and spec["baseline"] not in algos:
        raise ConfigError(f"baseline, the column the report compares the others with, must be one of algos "
                          f"({', '.join(algos)}); got {spec['baseline']!r}")
    for leaf in leaf_paths(shared):
        if not any(algorithm(variants[a].algo).reads_path(leaf) for a in algos):
            raise ConfigError(f"[train]: {leaf} is read by none of this sweep's algorithms ({', '.join(algos)})")
    return algos


def _batch_entries(b: Any, where: str, out: Path, sources: dict[str, str]
                   ) -> tuple[list[CollectCell], list[tuple[str, str, str | None]]]:
    """One [[batches]] entry's collection cells and its batches, each (name, dataset, the
    collection cell it needs or None); ``sources`` gains each batch's dataset."""
    b = _table(b, where, BATCH_KEYS)
    if "env" not in b:
        raise ConfigError(f"{where}: env is required")
    env_spaces(b["env"])  # an unknown env id fails here, not hours later in a cell
    if b.get("agent", "ddpg") not in AGENTS:
        raise ConfigError(f"{where}: agent must be one of {', '.join(AGENTS)}")
    if "dataset" in b:
        if any(k in b for k in COLLECT_KEYS):
            raise ConfigError(f"{where}: a dataset entry takes no collection keys")
        name = _unique(_batch_name(b, None), sources)
        dataset = str(b["dataset"])
        if dataset == "shipped":
            dataset = str(shipped_batch_path())
        elif not dataset.startswith("minari:"):
            dataset = str(Path(dataset).expanduser())  # "~/bail-study/batches/..." as a shell would
        sources[name] = dataset
        return [], [(name, dataset, None)]
    cells, batch_seeds = [], b.get("seeds", [0])
    entries: list[tuple[str, str, str | None]] = []
    if not _int_list(batch_seeds):
        raise ConfigError(f"{where}: seeds must be a non-empty list of integers")
    for seed in batch_seeds:
        name = _unique(_batch_name(b, seed), sources)
        batch_path = out / "batches" / f"{name}.h5"
        try:
            config = CollectConfig(env_id=b["env"], agent=b.get("agent", "ddpg"), noise=float(b.get("noise", 0.5)),
                                   steps=int(b.get("steps", 1_000_000)), seed=int(seed),
                                   start_steps=b.get("start_steps"),
                                   ddpg_output_init=b.get("ddpg_output_init", "small"))
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{where}: {e}") from None
        cells.append(CollectCell(name, config, batch_path))
        sources[name] = str(batch_path)
        entries.append((name, str(batch_path), name))
    return cells, entries


def read_sweep(path: str | Path, out: str | Path | None = None) -> Sweep:
    """Parse a sweep TOML file; ``out`` defaults to ``runs/<name>``."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: sweep file does not exist")
    spec = read_table_file(path)
    try:
        return sweep_from_spec(spec, out or Path("runs") / str(spec.get("name", path.stem)))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
