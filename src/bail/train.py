"""One training run of a registered algorithm: dataset → (selection) → program → evaluations → run directory.

The algorithm (``bail.algos.registry``) gives the program and, for a selecting one, the pairs;
this module runs the loop around them and writes the run directory (:class:`bail.rundir.RunDir`,
docs/design.md §5): config.json, then where the selection fits an envelope ``envelope.json`` and
``envelope.png``, the selection, per evaluation the metrics, timings and state, and last the policy.

Stopping and resuming: ``resume`` continues from the files a stopped run (killed, or failed to
write: disk full) left. Killed while loading its dataset, a run has saved nothing but its empty
directory: ``bail train --resume`` then starts it, saying so (``train(resume=True)`` says to start
it without ``resume``). Killed during the envelope fit, it fits again; later, it reuses the saved
selection and continues from the last saved state, so it ends with the metrics and parameters of
an uninterrupted run. A start that fails on its inputs during the selection (too few rows, a bad
option) removes the config.json it wrote: a failed start leaves no run directory. On resuming,
``timings.csv`` continues from the seconds saved with the last state (or with the selection); the
time an interruption lost (work after the last save, reloading) is not counted.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

import bail
from bail.algos.registry import Algorithm, TrainConfig, algorithm, configure
from bail.data import IN_MEMORY, Batch, prepare_batch, shipped_batch_path
from bail.data.batch import KEYS
from bail.envelope import envelope_stats
from bail.errors import BailError, CheckpointError, ConfigError, WriteError
from bail.evaluations import Evaluations
from bail.files import check_writable, one_line, write_json
from bail.host import versions
from bail.loggers import check_available
from bail.loop import Program, run_program
from bail.memory import release_freed_memory
from bail.plots import plot_envelope
from bail.rundir import RunDir
from bail.seeds import evaluation_seed
from bail.selection import effective_fraction


@dataclass
class RunResult:
    """What a training run returns: its directory, configuration, metrics rows, the number of
    pairs it learned from and the policy."""

    out: Path
    config: TrainConfig
    metrics: list[dict]  # the rows of metrics.csv as numbers (update and selected int, the rest float or None)
    selected: int
    policy: Any  # the algorithm's policy class


def train(config: TrainConfig | None, out: str | Path, progress: bool = True, resume: bool = False,
          batch: Batch | None = None, tensorboard: str | Path | None = None, wandb: str | None = None) -> RunResult:
    """Run ``config.algo`` on the dataset and write the run directory ``out``; returns the
    RunResult (metrics rows, number of pairs learned from, the trained policy).

    ``batch`` trains on a Batch in memory instead of ``config.dataset`` (which must then be None);
    the run directory records it as an in-memory batch, and resuming such a run needs the same
    batch passed again (its digests are checked). ``tensorboard`` also logs every evaluation to
    that TensorBoard directory (:class:`bail.loggers.TensorBoardLogger`), ``wandb`` to that
    Weights & Biases project, offline by default (:class:`bail.loggers.WandbLogger`).

    Evaluates every ``eval_every`` updates when an environment is known; otherwise the run
    trains and saves the policy and reports that evaluation was skipped. With ``resume`` the
    configuration comes from ``out/config.json`` and the run continues from what it saved (see
    the module docstring), ending with the same metrics and parameters as a run that was never
    interrupted. A ``config`` given with ``resume`` must equal the stored one except for a larger
    ``updates``, which extends the run to the result of a run started with that many updates.
    """
    run = RunDir(out)
    check_writable(run.path, directory=True)
    for module, wanted in (("tensorboardX", tensorboard), ("wandb", wandb)):
        if wanted is not None:
            check_available(module)
    config, stored = _run_config(config, run, resume, batch)
    spec = algorithm(config.algo)
    start = time.perf_counter()
    in_memory, created = batch is not None, not resume and not run.path.exists()
    batch, env_id, low, high = _load(spec, config, run, created, batch)
    if not resume:  # the dataset has loaded: from here on a stopped run can be resumed
        run.write_config({**spec.stored(config), "resolved_env_id": env_id,
                          "resolved_dataset": IN_MEMORY if in_memory else config.dataset or str(shipped_batch_path()),
                          "evaluation_seed": evaluation_seed(config.seed),
                          "bail_version": bail.__version__, "versions": versions()})
    program, selected, saved_seconds = _started_program(spec, config, batch, low, high, progress, run, resume,
                                                        created, start, f"Upper envelope, {env_id or 'batch'} "
                                                        f"({len(batch)} transitions)")
    # Training needs only program.data (a selection's rows are copies of their own): let the
    # batch go before the training program compiles.
    del batch
    release_freed_memory()
    log = Evaluations(run, config, env_id, selected, program, progress)
    state = log.resume(_data_digest(program.data), time.perf_counter() - start if saved_seconds is None
                       else saved_seconds, stored)
    if stored is not None and config.updates != stored.updates:
        run.extend(config.updates)
    log.open(tensorboard, wandb, spec.stored(config))
    try:
        policy = run_program(program, config.updates, config.eval_every, config.seed, log, state)
    finally:
        log.close()
    policy.save(run.policy_file(), log.meta)
    return RunResult(run.path, config, [_numbers(row) for row in log.metrics], selected, policy)


def _run_config(config: TrainConfig | None, run: RunDir, resume: bool,
                batch: Batch | None) -> tuple[TrainConfig, TrainConfig | None]:
    """The run's configuration, and with ``resume`` the one its config.json stores; ConfigError
    for a configuration that cannot start or continue the run."""
    if config is not None and type(config) is TrainConfig:  # the run fields only: the algorithm's default tables
        config = configure((asdict(config), "config"))
    stored = None
    if resume:
        stored = run.config()
        run.check_state_kept()
        config = stored if config is None else _resumed_config(stored, config, run.path)
        if batch is None and run.recorded("resolved_dataset") == IN_MEMORY:
            raise ConfigError(f"{run.path}: this run trained on a batch in memory: pass the same batch again to "
                              "resume it")
    elif run.started:
        raise ConfigError(f"{run.path}: run directory already holds a run; choose another --out or pass --resume")
    elif config is None:
        raise ConfigError("train needs a config unless it resumes a run (resume=True)")
    if batch is not None and config.dataset is not None:
        raise ConfigError("give either a batch in memory or config.dataset, not both")
    if type(config) is not algorithm(config.algo).config:
        raise ConfigError(f"the configuration's tables are not those of --algo {config.algo}: build it with "
                          "bail.algos.registry.configure")
    return config, stored


def _load(spec: Algorithm, config: TrainConfig, run: RunDir, created: bool,
          batch: Batch | None) -> tuple[Batch, str | None, np.ndarray, np.ndarray]:
    """:func:`bail.data.prepare_batch` for the run, in its directory, which exists from here on:
    one killed while its dataset loads is left empty, and ``bail train --resume`` starts the run
    there; bad input removes it again. ConfigError for a batch of selected pairs (not episodes)
    given to an algorithm that computes returns over episodes."""
    if created:
        try:
            run.path.mkdir(parents=True)
        except OSError as e:
            raise WriteError(f"{run.path}: cannot create the run directory ({one_line(e)})") from None
    try:
        batch, env_id, low, high = prepare_batch(config.dataset, config.env_id, config.clip_actions, batch)
        selected_by = batch.attrs.get("selection")
        if isinstance(selected_by, dict) and spec.episodes:
            raise ConfigError(f"{config.dataset or 'the batch'}: holds the pairs `bail select --algo "
                              f"{selected_by.get('algo')}` kept, which are not episodes, and --algo {config.algo} "
                              f"computes returns over episodes: train it on the batch they came from "
                              f"({batch.attrs.get('source', 'its source')}), or --algo bc on these pairs")
    except BailError:
        if created:
            with contextlib.suppress(OSError):
                run.path.rmdir()
        raise
    if isinstance(selected_by, dict) and "effective_fraction" in selected_by:  # drawn by their weights
        warnings.warn(f"this batch holds the pairs `bail select --algo {selected_by.get('algo')}` kept; --algo "
                      f"{config.algo} trains on them without their weights (the weighted selection on the source "
                      "batch uses them)", stacklevel=3)
    return batch, env_id, low, high


def _started_program(spec: Algorithm, config: TrainConfig, batch: Batch, low: np.ndarray, high: np.ndarray,
                     progress: bool, run: RunDir, resume: bool, created: bool, start: float,
                     title: str) -> tuple[Program, int, float | None]:
    """:func:`_program`; on bad inputs it removes the config.json a new run wrote, and the directory
    where the run ``created`` it, so that a failed start leaves no run directory."""
    try:
        return _program(spec, config, batch, low, high, progress, run, resume, start, title)
    except BailError as e:
        if not resume and not isinstance(e, WriteError):
            run.config_file.unlink(missing_ok=True)
            if created:
                with contextlib.suppress(OSError):
                    run.path.rmdir()
        raise


def _numbers(row: dict[str, str]) -> dict[str, int | float | None]:
    """A metrics.csv row with numbers for its strings: None where the run did not evaluate."""
    return {k: None if v == "" else int(v) if k in ("update", "selected") else float(v) for k, v in row.items()}


def snapshot_policy(out: str | Path) -> tuple[Any, int]:
    """The policy of the training state a run saved at its last evaluation (``state.safetensors``)
    and the update it saved it at: for a run that has not finished, whose final policy does not
    exist yet. The program is rebuilt from the run's dataset and saved selection, so nothing is
    fitted or trained. CheckpointError when the run saved no state yet or trained on a batch in
    memory (which is not at hand again)."""
    run = RunDir(out)
    config = run.config()
    if not run.state_file.exists():
        raise CheckpointError(f"{run.path}: no state.safetensors: a run saves its state at each evaluation, and this "
                              "one has not reached its first")
    if run.recorded("resolved_dataset") == IN_MEMORY:
        raise CheckpointError(f"{run.path}: the run trained on a batch in memory, which its snapshot's program needs")
    spec = algorithm(config.algo)
    if spec.select is not None and not run.selection_file.exists():
        raise CheckpointError(f"{run.path}: a state without the selection.safetensors it was trained on")
    batch, _, low, high = prepare_batch(config.dataset, config.env_id, config.clip_actions)
    program, _, _ = _program(spec, config, batch, low, high, False, run, True, time.perf_counter(), "")
    state = run.saved_state(_data_digest(program.data))
    return run_program(program, state.update, config.eval_every, config.seed, None, state), state.update


def _resumed_config(stored: TrainConfig, config: TrainConfig, out: Path) -> TrainConfig:
    """``config`` for resuming the run ``out`` stored with ``stored``: the same settings, except
    ``updates``, which may grow; ConfigError naming every other changed setting."""
    from bail.config import changed_fields, get_path

    if config.algo != stored.algo:
        raise ConfigError(f"{out}: --resume continues the run with its own settings, which differ: "
                          f"algo = {stored.algo!r}, not {config.algo!r}")
    changed = [p for p in changed_fields(stored, config) if p != "updates"]
    if changed:
        what = "; ".join(f"{p} = {get_path(stored, p)!r}, not {get_path(config, p)!r}" for p in changed)
        raise ConfigError(f"{out}: --resume continues the run with its own settings, which differ: {what}")
    if config.updates < stored.updates:
        raise ConfigError(f"{out}: --resume cannot shorten the run from {stored.updates} to "
                          f"{config.updates} updates")
    if config.updates > stored.updates and (span := algorithm(stored.algo).spans_run(stored)):
        raise ConfigError(f"{out}: cannot extend this run of {stored.updates} updates to the run started with "
                          f"{config.updates}: {span}; train a new run with --updates {config.updates} in another --out")
    return config


def _data_digest(data: tuple) -> str:
    """SHA-256 of the training data's bytes, array after array, read in place (no copies).

    Not ``cache.digest`` (which also hashes dtypes, shapes and settings): this value is the
    ``data_sha256`` of every saved run's checkpoint, so another hash would stop them resuming."""
    h = hashlib.sha256()
    for d in data:
        h.update(np.ascontiguousarray(d))  # type: ignore[arg-type]  # numpy's stubs: __buffer__ only on 3.12+
    return h.hexdigest()


def _write_envelope(out: Path, sel, selected: int, title: str) -> None:
    """``envelope.json`` (clipping value, where the fit stopped (per member for an ensemble),
    ``envelope_stats``: the fit's tightness) and the Figure-1 ``envelope.png``."""
    env = sel.envelope
    assert env is not None and sel.values is not None  # the caller checked; its values come with it
    write_json(out / "envelope.json", {
        "clip": env.clip, **env.summary(),
        **({} if sel.weights is None else {"weight_beta": sel.beta,
                                            "effective_fraction": effective_fraction(sel.weights)}),
        **envelope_stats(sel.values, sel.returns, env.clip), "selected": selected})
    plot_envelope(sel.values, sel.returns, env.clip, out / "envelope.png", title=title)


def _program(spec: Algorithm, config: TrainConfig, batch: Batch, low: np.ndarray, high: np.ndarray,
             progress: bool, run: RunDir, resume: bool, start: float, title: str) -> tuple[Program, int, float | None]:
    """The algorithm's training program, the number of pairs it learns from, and the seconds the
    run had spent when it saved the selection it reuses (None when none is reused: no selection,
    or one made by this call)."""
    if spec.select is None:
        return spec.program(config, batch, low, high, None), len(batch), None
    selection, saved_seconds = _selection(spec, config, batch, run, progress, resume, start, title)
    return spec.program(config, batch, low, high, selection), int(selection.mask.sum()), saved_seconds


def _selection(spec: Algorithm, config: TrainConfig, batch: Batch, run: RunDir, progress: bool, resume: bool,
               start: float, title: str) -> tuple[Any, float | None]:
    """The algorithm's selection of the pairs it learns from, and the seconds the run had spent
    when it saved it (None when made by this call).

    The selection is saved, after ``envelope.json`` and ``envelope.png`` where it fits an
    envelope, as ``selection.safetensors`` with a digest of the batch and settings it was made
    from, so a resumed run reuses it rather than fitting the envelope again.
    """
    from bail.selection import Selection

    digest = _selection_digest(batch, config)
    if resume and run.selection_file.exists():
        mask, weights, seconds = run.saved_selection(digest, len(batch))
        return Selection(mask, "saved", weights=weights), seconds
    assert spec.select is not None  # _program calls this for selecting algorithms only
    selection = spec.select(config, batch, progress)
    if selection.envelope is not None:
        _write_envelope(run.path, selection, int(selection.mask.sum()), title)
    run.save_selection(selection.mask, selection.weights, digest, time.perf_counter() - start)
    return selection, None


def _selection_digest(batch: Batch, config: TrainConfig) -> str:
    """SHA-256 of what a selection depends on: the batch's arrays, the algorithm, the seed and
    the settings it reads (the tables ``select`` reads)."""
    tables = ({"selection": asdict(config.selection)} if hasattr(config, "selection")
              else {k: v for k, v in asdict(config).items() if isinstance(v, dict)})
    settings = json.dumps({"algo": config.algo, "seed": config.seed, **tables}, sort_keys=True)
    return _data_digest((*(getattr(batch, k) for k in KEYS), np.frombuffer(settings.encode(), np.uint8)))
