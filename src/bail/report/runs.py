"""The runs a report reads: each run directory's configuration and evaluations, each batch's
stored attributes, and the labels that tell runs of one algorithm with other settings apart."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bail.envs import normalized_score
from bail.errors import BailError, ConfigError
from bail.rundir import RunDir


@dataclass
class Run:
    """One finished, evaluated training run of a sweep, as the report reads it."""

    batch: str
    algo: str  # the sweep's variant name
    seed: int
    env_id: str
    updates: np.ndarray  # (evaluations,)
    returns: np.ndarray  # (evaluations,) mean return of each evaluation
    path: Path  # its run directory


def normalised(run: Run) -> float | None:
    """The D4RL-normalised score of a run's last evaluation (:func:`bail.envs.normalized_score`),
    None for an environment without reference scores."""
    return normalized_score(run.env_id, float(run.returns[-1]))


def read_evaluations(run_dir: Path) -> tuple[dict, np.ndarray, np.ndarray]:
    """A run directory's ``config.json`` and the updates and mean returns of its evaluated rows
    of ``metrics.csv``; ConfigError for a directory that is not a readable run."""
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir}: no such directory")
    run = RunDir(run_dir)
    if not run.started:
        raise ConfigError(f"{run_dir}: not a run directory (no config.json); give a sweep directory, with its "
                          "runs/, or run directories of bail train")
    if not run.metrics_file.exists():
        raise ConfigError(f"{run_dir}: the run has no evaluation yet (no metrics.csv)")
    try:
        return (run.stored(), *run.evaluations())
    except BailError as e:
        raise ConfigError(f"{run_dir}: not a readable run directory ({e})") from None


def read_runs(exp: Path, others: bool = False) -> list[Run]:
    """The finished, evaluated runs under ``exp/runs/<batch>/<algo>/s<seed>``, sorted; with
    ``others``, each other policy a run evaluates (:meth:`bail.rundir.RunDir.other_policies`)
    too, as a run of the column ``<algo>:<policy>`` (``bail-td3bc:averaged``)."""
    runs = []
    for run_dir in sorted(d for d in exp.glob("runs/*/*/s*") if RunDir(d).metrics_file.exists()):
        config, updates, returns = read_evaluations(run_dir)
        try:
            if not len(updates) or updates[-1] < int(config["updates"]):
                continue
            batch, algo, env_id = run_dir.parent.parent.name, run_dir.parent.name, config["resolved_env_id"]
            seed, run = int(config["seed"]), RunDir(run_dir)
            runs.append(Run(batch, algo, seed, env_id, updates, returns, run_dir))
            for policy in run.other_policies() if others else []:
                runs.append(Run(batch, f"{algo}:{policy}", seed, env_id, *run.evaluations(policy), run_dir))
        except (ValueError, KeyError, TypeError, BailError) as e:
            raise ConfigError(f"{run_dir}: unreadable run ({type(e).__name__}: {e})") from None
    return runs


def read_batches(exp: Path) -> dict[str, dict]:
    """Each batch's stored attributes (``batches/<batch>.json``), by batch name."""
    out = {}
    for path in sorted(exp.glob("batches/*.json")):
        try:
            out[path.stem] = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise ConfigError(f"{path}: unreadable ({e})") from None
    return out


# config.json keys that differ between the seeds of one setting, or between machines
UNGROUPED = ("seed", "evaluation_seed", "bail_version", "versions")
# config.json keys that say which batch a run is on: its panel, or its report row, not its label
BATCH_KEYS = ("dataset", "resolved_dataset", "env_id", "resolved_env_id")


def _flat(table: dict, prefix: str = "") -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = json.dumps(value)
    return out


def setting_labels(runs: Sequence[tuple[Path, dict]], name: Callable[[str], str] = str) -> list[str]:
    """A label for each (run directory, config.json) of ``runs``: ``name`` of its algorithm,
    followed, where runs of that algorithm differ in other settings, by the settings that
    differ (``bail (selection.fraction 0.1)``). Runs of one batch that share a label differ
    in their seed alone, so they are drawn or tabled together; two of them with the same seed
    raise ConfigError naming both."""
    flat = [_flat({k: v for k, v in c.items() if k not in UNGROUPED + BATCH_KEYS}) for _, c in runs]
    labels = []
    for i, (_, config) in enumerate(runs):
        peers = [j for j, (_, c) in enumerate(runs) if c.get("algo") == config.get("algo")]
        paths = sorted({p for j in peers for p in flat[j]})
        differ = [p for p in paths if p != "algo" and len({flat[j].get(p) for j in peers}) > 1]
        shown = ", ".join(f"{p} {flat[i].get(p, '—')}" for p in differ)
        labels.append(name(str(config.get("algo"))) + (f" ({shown})" if shown else ""))
    seen: dict[tuple, Path] = {}
    for (d, config), label in zip(runs, labels):
        key = (label, config.get("seed"), *(json.dumps(config.get(k)) for k in BATCH_KEYS))
        if key in seen:
            raise ConfigError(f"{seen[key]} and {d}: the same settings and seed {config.get('seed')}; give each "
                              "run once")
        seen[key] = d
    return labels
