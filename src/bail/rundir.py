"""A run directory (docs/design.md §5), and the one reader and writer of its files.

``config.json`` is written as soon as the dataset has loaded, enough to reproduce the run with
the dataset: the run fields, the algorithm's own tables, the evaluation seed and the versions.
``metrics.csv`` has one row per evaluation, deterministic for a given seed; ``timings.csv`` the
wall-clock seconds spent on the run up to each evaluation, kept apart so that the metrics stay
reproducible. ``state.safetensors`` is the training state after the last evaluation,
``selection.safetensors`` (selecting algorithms) the selected pairs with a digest of the batch and
settings they were selected from, and ``policy.safetensors``, written last, the final policy: its
presence means the run finished. Every file is written atomically (bail.files).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from bail.algos.registry import TrainConfig, algorithm, policy_owner, read_stored
from bail.errors import CheckpointError, ConfigError
from bail.files import write_json, write_text
from bail.loop import TrainState
from bail.nets import load_tensors, save_tensors
from bail.seeds import evaluation_seed

EVAL_FIELDS = ("update", "return_mean", "return_std", "normalized_mean", "normalized_std")


class RunDir:
    """The run directory at ``path``; it need not exist yet."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    @property
    def config_file(self) -> Path:
        """config.json: the run's settings, written as soon as its dataset has loaded."""
        return self.path / "config.json"

    @property
    def metrics_file(self) -> Path:
        """metrics.csv: one row per evaluation."""
        return self.path / "metrics.csv"

    @property
    def state_file(self) -> Path:
        """state.safetensors: the training state after the last evaluation."""
        return self.path / "state.safetensors"

    @property
    def selection_file(self) -> Path:
        """selection.safetensors: the selected pairs, for a selecting algorithm."""
        return self.path / "selection.safetensors"

    def policy_file(self, name: str | None = None) -> Path:
        """The final policy's file, or that of the policy exported as ``name`` beside it."""
        return self.path / ("policy.safetensors" if name is None else f"policy_{name}.safetensors")

    @property
    def started(self) -> bool:
        """Whether the run began: its config.json is written."""
        return self.config_file.exists()

    @property
    def finished(self) -> bool:
        """Whether the run finished: its final policy is written."""
        return self.policy_file().exists()

    # config.json -------------------------------------------------------------------------------

    def stored(self) -> dict[str, Any]:
        """config.json as a table; CheckpointError when it is missing, unreadable or no table."""
        if not self.path.is_dir():
            raise CheckpointError(f"{self.path}: no such run directory")
        try:
            table = json.loads(self.config_file.read_text())
        except FileNotFoundError:
            raise CheckpointError(f"{self.path}: not a run directory (no config.json)") from None
        except (OSError, ValueError) as e:
            raise CheckpointError(f"{self.config_file}: unreadable ({e})") from None
        if not isinstance(table, dict):
            raise CheckpointError(f"{self.config_file}: not a run's config.json")
        return table

    def recorded(self, key: str) -> Any:
        """What config.json records under ``key``, None where it records nothing or is unreadable."""
        try:
            return self.stored().get(key)
        except CheckpointError:
            return None

    def config(self) -> TrainConfig:
        """The TrainConfig config.json stores (CheckpointError when it is missing, unreadable or
        names an algorithm or settings this bail does not have)."""
        if not self.path.is_dir():
            raise CheckpointError(f"{self.path}: no such run directory, nothing to resume")
        if not self.started:
            raise CheckpointError(f"{self.path}: no config.json, nothing to resume (a run stopped while loading its "
                                  "dataset saved nothing): run the same command again without --resume")
        try:
            return read_stored(self.stored(), str(self.config_file))
        except ConfigError as e:
            raise CheckpointError(f"cannot resume: {e}") from None

    def write_config(self, table: dict[str, Any]) -> None:
        """Write config.json (atomically)."""
        write_json(self.config_file, table)

    def extend(self, updates: int) -> None:
        """Store a larger ``updates`` in config.json; the run is unfinished again."""
        self.write_config({**self.stored(), "updates": updates})
        self.policy_file().unlink(missing_ok=True)

    def evaluation_defaults(self) -> tuple[str | None, int, int]:
        """The environment (None where none is recorded), episode count and first episode seed of
        the run's evaluations, with which ``bail evaluate`` replays its last evaluation; where the
        directory holds no run, 10 episodes from seed 0."""
        run = self.stored() if self.started else {}
        seed = run.get("evaluation_seed", evaluation_seed(run["seed"]) if isinstance(run.get("seed"), int) else 0)
        return run.get("resolved_env_id") or None, run.get("eval_episodes") or 10, seed

    # metrics.csv and timings.csv ---------------------------------------------------------------

    def _rows(self, name: str, upto: int | None) -> list[dict[str, str]]:
        path = self.path / name
        try:
            with open(path, newline="") as f:
                rows = [(int(row["update"]), row) for row in csv.DictReader(f)]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise CheckpointError(f"{path}: unreadable ({e})") from None
        return [row for update, row in rows if upto is None or update <= upto]

    def metrics(self, upto: int | None = None) -> list[dict[str, str]]:
        """The rows of metrics.csv with update ≤ ``upto`` (all when None; none without the file)."""
        return self._rows("metrics.csv", upto) if self.metrics_file.exists() else []

    def timings(self, upto: int | None = None) -> list[dict[str, str]]:
        """The rows of timings.csv with update ≤ ``upto`` (all when None; none without the file)."""
        return self._rows("timings.csv", upto) if (self.path / "timings.csv").exists() else []

    def write_metrics(self, rows: list[dict], fields: tuple[str, ...]) -> None:
        """Write metrics.csv: ``rows`` under the columns ``fields``."""
        write_text(self.metrics_file, _csv(rows, fields))

    def write_timings(self, rows: list[dict]) -> None:
        """Write timings.csv: each evaluation's update and wall-clock seconds."""
        write_text(self.path / "timings.csv", _csv(rows, ("update", "wall_time_s")))

    def evaluations(self, policy: str = "") -> tuple[np.ndarray, np.ndarray]:
        """The updates and mean returns of the evaluated rows of metrics.csv: of the run's policy,
        or of another policy it exports and evaluates (``policy``: its name, e.g. ``averaged``)."""
        column = f"{policy}_return_mean" if policy else "return_mean"
        rows = [r for r in self.metrics() if r.get(column)]
        try:
            return (np.array([int(r["update"]) for r in rows], np.int64),
                    np.array([float(r[column]) for r in rows]))
        except (ValueError, KeyError, TypeError) as e:
            raise CheckpointError(f"{self.metrics_file}: unreadable ({type(e).__name__}: {e})") from None

    def other_policies(self) -> list[str]:
        """The names of the other policies metrics.csv evaluates beside the run's own (``averaged``
        for ``--td3bc.averaged-actor``), from its ``<name>_return_mean`` columns."""
        rows = self.metrics()
        return [c.removesuffix("_return_mean") for c in (rows[0] if rows else {}) if c.endswith("_return_mean")]

    def last_update(self) -> int | None:
        """The last update metrics.csv records, None when it records none or is unreadable."""
        try:
            rows = self.metrics()
        except CheckpointError:
            return None
        return int(rows[-1]["update"]) if rows else None

    # state.safetensors and selection.safetensors ------------------------------------------------

    def evaluations_without_state(self) -> int:
        """The number of evaluations metrics.csv records when there is no state.safetensors to
        resume them from, 0 when there is one or no metrics. A run saves its state after each
        evaluation's row, so without the state at most the first row can exist; more is a copy
        of a run's small files (an export under docs/results) or a run whose state was deleted,
        which training from the start there would overwrite."""
        return 0 if self.state_file.exists() else len(self.metrics())

    def check_state_kept(self) -> None:
        """CheckpointError when metrics.csv records evaluations but not the state they were reached with."""
        if (n := self.evaluations_without_state()) > 1:
            raise CheckpointError(f"{self.path}: metrics.csv records {n} evaluations but there is no "
                                  "state.safetensors to resume them from (a copy of a run's small files?); "
                                  "train the run again in another --out")

    def save_state(self, state: TrainState, digest: str) -> None:
        """Save the training state, with the digest of the training data it was reached on."""
        save_tensors(self.state_file, state.tensors(), {"data_sha256": digest})

    def saved_state(self, digest: str) -> TrainState:
        """The training state saved at the last evaluation; CheckpointError when it was reached on
        other training data (``digest``) or is damaged."""
        tensors, meta = load_tensors(self.state_file)
        if meta.get("data_sha256") != digest:
            raise CheckpointError(f"{self.path}: the dataset or code gives other training data than the saved run had")
        try:
            return TrainState.from_tensors(tensors)
        except KeyError as e:
            raise CheckpointError(f"{self.state_file}: missing tensor {e}") from None

    def save_selection(self, mask: np.ndarray, weights: np.ndarray | None, digest: str, seconds: float) -> None:
        """Save the selection's mask and weights with the digest of its inputs and the seconds spent."""
        saved = {"mask": mask} if weights is None else {"mask": mask, "weights": weights}
        save_tensors(self.selection_file, saved, {"input_sha256": digest, "seconds": repr(seconds)})

    def saved_selection(self, digest: str, rows: int) -> tuple[np.ndarray, np.ndarray | None, float]:
        """The saved selection's mask and weights (None for none) over a batch of ``rows`` rows,
        and the seconds the run had spent when it saved them; CheckpointError when they were made
        from other inputs (``digest``) or are damaged."""
        tensors, meta = load_tensors(self.selection_file)
        mask = tensors.get("mask")
        if meta.get("input_sha256") != digest or mask is None or mask.shape != (rows,):
            raise CheckpointError(f"{self.selection_file}: made from another dataset or configuration than this run's")
        try:
            return mask.astype(bool), tensors.get("weights"), float(meta["seconds"])
        except (KeyError, ValueError):
            raise CheckpointError(f"{self.selection_file}: damaged selection (no seconds)") from None


def _csv(rows: list[dict], fields: tuple[str, ...]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def load_policy(path: str | Path):
    """The policy saved in a run directory (its ``policy.safetensors``) or in a policy file, of
    the class its algorithm registered (the metadata's ``algo``): a callable from a batch of
    observations to a batch of actions. CheckpointError for a run that has not finished (saying
    how to continue it) or an algorithm this bail does not have."""
    path = Path(path)
    if path.is_dir():
        run = RunDir(path)
        if not run.finished and run.started:
            done = run.metrics()
            where = f"after {done[-1]['update']} updates" if done else "before its first evaluation"
            snapshot = (f", or evaluate the state it saved then with: bail evaluate --policy {path} --snapshot"
                        if run.state_file.exists() else "")
            raise CheckpointError(f"{path}: the run stopped {where} and has no final policy yet; finish it with: "
                                  f"bail train --resume --out {path}{snapshot}")
        path = run.policy_file()
    name = policy_owner(load_tensors(path)[1])
    try:
        spec = algorithm(name)
    except ConfigError:
        raise CheckpointError(f"{path}: a policy of algorithm {name!r}, which this bail does not have") from None
    return spec.policy.load(path)
