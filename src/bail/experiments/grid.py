"""Sweep specification (DESIGN 8): a TOML file → batch cells and training cells.

A sweep is a grid of batches (collected with a behaviour agent, or existing files) × algorithm
variants × training seeds. Its directory holds

    sweep.json                              the parsed specification (a sweep resumes only into its own)
    batches/<batch>.h5, batches/<batch>.json  collected batches and every batch's attributes
    runs/<batch>/<variant>/s<seed>/         one `bail train` run directory per training cell

Example (``experiments/quick.toml``)::

    name = "quick"
    seeds = [0, 1, 2]
    algos = ["bail", "bcq", "bc", "no-clip"]      # algorithm names or [variants] names

    [train]                                       # TrainConfig fields shared by every cell
    updates = 20000
    eval_every = 2000

    [variants]                                    # named ablations of an algorithm
    no-clip = { algo = "bail", clip = false }
    bcq = { algo = "bcq", seeds = [0] }           # a variant's own seeds replace the top-level list

    [[batches]]                                   # a batch collected by the sweep
    env = "Walker2d-v5"
    agent = "ddpg"
    noise = 0.5
    steps = 200000
    seeds = [0]                                   # one batch per seed

    [[batches]]                                   # an existing file ("shipped" = the packaged batch)
    env = "Hopper-v5"                             # or minari:<id>; paths are relative to the
    dataset = "shipped"                           # working directory, like bail train --dataset
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from bail.agents import AGENTS
from bail.algos.bail import SelectionConfig
from bail.collect import CollectConfig
from bail.envs import env_spaces
from bail.errors import ConfigError
from bail.train import ALGOS, TrainConfig, shipped_batch_path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

TRAIN_KEYS = ("updates", "eval_every", "eval_episodes", "clip_actions")
VARIANT_KEYS = ("algo", "clip", "augment", "fraction", "seeds")
BATCH_KEYS = ("env", "agent", "noise", "steps", "seeds", "start_steps", "dataset", "name")


@dataclass(frozen=True)
class Variant:
    """A named algorithm setting: one column of the results."""

    name: str
    algo: str
    clip: bool = True  # appendix B.3 clipping of the envelope
    augment: str = "concat"  # §4.1 augmentation
    fraction: float = 0.25  # p of §4.2
    seeds: tuple[int, ...] | None = None  # training seeds of this variant; None: the sweep's seeds

    def train_config(self, base: TrainConfig) -> TrainConfig:
        """``base`` with this variant's algorithm and selection settings."""
        selection = SelectionConfig(fraction=self.fraction, augment=self.augment,
                                    envelope=replace(base.selection.envelope, clip=self.clip))
        return replace(base, algo=self.algo, selection=selection)


@dataclass(frozen=True)
class CollectCell:
    """Generate one batch with ``bail collect``; done when ``path`` exists."""

    batch: str
    config: CollectConfig
    path: Path

    @property
    def label(self) -> str:
        return f"collect {self.batch}"


@dataclass(frozen=True)
class TrainCell:
    """One ``bail train`` run; done when ``out/policy.safetensors`` exists."""

    batch: str
    variant: str
    seed: int
    config: TrainConfig
    out: Path
    needs: str | None  # the CollectCell.batch it trains on, or None for an existing file

    @property
    def label(self) -> str:
        return f"train {self.batch}/{self.variant}/s{self.seed}"


@dataclass(frozen=True)
class Sweep:
    name: str
    spec: dict[str, Any]  # the TOML contents, as stored in sweep.json
    collect: tuple[CollectCell, ...]
    train: tuple[TrainCell, ...]
    batch_sources: dict[str, str] = field(default_factory=dict)  # batch name → dataset path


def _table(d: Any, where: str, keys: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(d, dict):
        raise ConfigError(f"{where} must be a table")
    unknown = sorted(set(d) - set(keys))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(keys)}")
    return d


def _int_list(x: Any) -> bool:
    return isinstance(x, list) and bool(x) and all(isinstance(i, int) and not isinstance(i, bool) for i in x)


def _batch_name(b: dict[str, Any], seed: int | None) -> str:
    if "name" in b:
        return str(b["name"]) + ("" if seed is None else f"-b{seed}")
    if seed is None:
        return f"{b['env']}-{Path(str(b['dataset'])).stem}"
    return f"{b['env']}-{b.get('agent', 'ddpg')}-sigma{b.get('noise', 0.5)}-b{seed}"


def _unique(name: str, taken: dict[str, str]) -> str:
    if name in taken:
        raise ConfigError(f"two [[batches]] entries are both named {name!r}; set name = ... on one")
    return name


def sweep_from_spec(spec: dict[str, Any], out: str | Path) -> Sweep:
    """The cells of a parsed sweep specification, with paths under ``out``; raises ConfigError
    naming the offending key for anything malformed."""
    out = Path(out)
    _table(spec, "sweep", ("name", "seeds", "algos", "train", "variants", "batches"))
    seeds = spec.get("seeds", [0])
    if not _int_list(seeds):
        raise ConfigError("seeds must be a non-empty list of integers")
    variants = {a: Variant(a, a) for a in ALGOS}
    vspec = spec.get("variants", {})
    if not isinstance(vspec, dict):
        raise ConfigError("[variants] must be a table")
    for name, v in vspec.items():
        v = dict(_table(v, f"[variants.{name}]", VARIANT_KEYS))
        if v.get("algo") not in ALGOS:
            raise ConfigError(f"[variants.{name}]: algo must be one of {', '.join(ALGOS)}")
        if "seeds" in v:
            if not _int_list(v["seeds"]):
                raise ConfigError(f"[variants.{name}]: seeds must be a non-empty list of integers")
            v["seeds"] = tuple(v["seeds"])
        try:
            variants[name] = Variant(name, **v)
        except TypeError as e:
            raise ConfigError(f"[variants.{name}]: {e}") from None
    algos = spec.get("algos", ["bail"])
    if not isinstance(algos, list) or not algos or any(a not in variants for a in algos):
        raise ConfigError(f"algos must list names from {', '.join(variants)}")
    try:
        base = TrainConfig(**_table(spec.get("train", {}), "[train]", TRAIN_KEYS))
    except TypeError as e:
        raise ConfigError(f"[train]: {e}") from None
    batches = spec.get("batches")
    if not isinstance(batches, list) or not batches:
        raise ConfigError("a sweep needs at least one [[batches]] entry")

    collect, sources, train = [], {}, []
    for i, b in enumerate(batches):
        b = _table(b, f"[[batches]] #{i + 1}", BATCH_KEYS)
        if "env" not in b:
            raise ConfigError(f"[[batches]] #{i + 1}: env is required")
        env_spaces(b["env"])  # an unknown env id fails here, not hours later in a cell
        if b.get("agent", "ddpg") not in AGENTS:
            raise ConfigError(f"[[batches]] #{i + 1}: agent must be one of {', '.join(AGENTS)}")
        if "dataset" in b:
            if any(k in b for k in ("agent", "noise", "steps", "seeds", "start_steps")):
                raise ConfigError(f"[[batches]] #{i + 1}: a dataset entry takes no collection keys")
            name = _unique(_batch_name(b, None), sources)
            dataset = str(shipped_batch_path()) if b["dataset"] == "shipped" else str(b["dataset"])
            sources[name] = dataset
            entries = [(name, dataset, None)]
        else:
            entries, batch_seeds = [], b.get("seeds", [0])
            if not _int_list(batch_seeds):
                raise ConfigError(f"[[batches]] #{i + 1}: seeds must be a non-empty list of integers")
            for seed in batch_seeds:
                name = _unique(_batch_name(b, seed), sources)
                path = out / "batches" / f"{name}.h5"
                try:
                    config = CollectConfig(env_id=b["env"], agent=b.get("agent", "ddpg"),
                                           noise=float(b.get("noise", 0.5)), steps=int(b.get("steps", 1_000_000)),
                                           seed=int(seed), start_steps=b.get("start_steps"))
                except (TypeError, ValueError) as e:
                    raise ConfigError(f"[[batches]] #{i + 1}: {e}") from None
                collect.append(CollectCell(name, config, path))
                sources[name] = str(path)
                entries.append((name, str(path), name))
        for name, dataset, needs in entries:
            for algo in algos:
                for seed in variants[algo].seeds or seeds:
                    config = replace(variants[algo].train_config(base), dataset=dataset, env_id=b["env"], seed=seed)
                    train.append(TrainCell(name, algo, seed, config, out / "runs" / name / algo / f"s{seed}", needs))
    return Sweep(str(spec.get("name", out.name)), spec, tuple(collect), tuple(train), sources)


def read_sweep(path: str | Path, out: str | Path | None = None) -> Sweep:
    """Parse a sweep TOML file; ``out`` defaults to ``runs/<name>``."""
    path = Path(path)
    try:
        spec = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: sweep file does not exist") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"{path}: not a readable TOML file ({e})") from None
    return sweep_from_spec(spec, out or Path("runs") / str(spec.get("name", path.stem)))
