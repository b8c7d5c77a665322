"""One training run of a registered algorithm: dataset → (selection) → program → evaluations → run directory.

The algorithm (``bail.algos.registry``) gives the program and, for a selecting one, the pairs;
this module owns the run directory and the loop around them. A run directory (docs/design.md
§5) holds ``config.json`` (written as soon as the dataset has loaded, enough to reproduce the run
with the dataset: the run fields, the algorithm's own tables, the evaluation seed and the
versions), ``metrics.csv`` (one row per evaluation;
deterministic for a given seed), ``timings.csv`` (wall-clock seconds spent on the run up to each
evaluation, kept apart so metrics stay reproducible), ``state.safetensors`` (the training state
after the last evaluation), ``policy.safetensors`` (written last: its presence means the run
finished), for selecting algorithms ``selection.safetensors`` (the selected pairs, with a digest
of the batch and settings they were selected from) and, where the selection fits an envelope,
``envelope.json`` and ``envelope.png``.

Stopping and resuming: every file is written atomically, in the order config.json → envelope files
→ selection → per evaluation metrics, timings, state → policy, and ``--resume`` continues from the
files a stopped run (killed, or failed to write: disk full) left. Killed while loading its
dataset, a run has saved nothing but its empty directory: ``bail train --resume`` then starts it,
saying so (``train(resume=True)`` says to start it without ``resume``). Killed during the envelope
fit, it fits again; later, it reuses the saved selection and continues from the last saved state,
so it ends with the metrics and parameters of an uninterrupted run. A start that fails on its
inputs during the selection (too few rows, a bad option) removes the config.json it wrote: a
failed start leaves no run directory. On resuming, ``timings.csv`` continues from the seconds
saved with the last state (or with the selection); the time an interruption lost (work after the
last save, reloading) is not counted.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import time
import warnings
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import bail
from bail.algos.bail import Selection
from bail.algos.registry import Algorithm, TrainConfig, algorithm, configure, read_stored
from bail.data import Batch, load_batch, validate_batch
from bail.data.batch import KEYS
from bail.envelope import envelope_stats
from bail.envs import env_spaces
from bail.errors import BailError, CheckpointError, ConfigError, WriteError
from bail.evaluate import evaluate
from bail.files import check_writable, one_line, plural, write_json, write_text
from bail.host import host
from bail.loggers import TensorBoardLogger, WandbLogger, check_available
from bail.loop import TrainState, run_program
from bail.memory import release_freed_memory
from bail.nets import load_tensors, save_tensors
from bail.plots import plot_envelope
from bail.seeds import evaluation_seed
from bail.selection import effective_fraction

SHIPPED_BATCH = "hopper_ddpg_sigma0.5.h5"
IN_MEMORY = "<in-memory Batch>"  # the dataset a run records when it trained on a Batch it was given
EVAL_FIELDS = ("update", "return_mean", "return_std", "normalized_mean", "normalized_std")


def versions() -> dict[str, Any]:
    """What decides a run's numbers besides its settings and data: the versions of Python, bail
    and the libraries it computes with, JAX's devices and the host (bail.host: a run is
    deterministic for its seed on the same CPU and number of cores)."""
    import platform
    from importlib import metadata

    import jax

    def version(package: str) -> str | None:
        try:
            return metadata.version(package)
        except metadata.PackageNotFoundError:
            return None
    return {"python": platform.python_version(), "bail": bail.__version__,
            **{p: version(p) for p in ("jax", "jaxlib", "numpy", "gymnasium", "mujoco")},
            "devices": [str(d) for d in jax.devices()], **host()}


def shipped_batch_path() -> Path:
    """Path of the Hopper-v5 batch that ships inside the package (DDPG, σ = 0.5)."""
    return Path(str(resources.files("bail") / "datasets" / SHIPPED_BATCH))


def read_config(out: Path) -> TrainConfig:
    """The TrainConfig stored in a run directory (CheckpointError when it is missing, unreadable or
    names an algorithm or settings this bail does not have)."""
    try:
        return read_stored(json.loads((out / "config.json").read_text()), str(out / "config.json"))
    except ConfigError as e:
        raise CheckpointError(f"cannot resume: {e}") from None
    except FileNotFoundError:
        if not out.is_dir():
            raise CheckpointError(f"{out}: no such run directory, nothing to resume") from None
        raise CheckpointError(f"{out}: no config.json, nothing to resume (a run stopped while loading its "
                              "dataset saved nothing): run the same command again without --resume") from None
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{out / 'config.json'}: unreadable ({e})") from None


def _read_rows(path: Path, upto: int | None = None) -> list[dict]:
    """Rows of a CSV written by this module with update <= upto (all rows when upto is None)."""
    try:
        with open(path, newline="") as f:
            rows = [(int(row["update"]), row) for row in csv.DictReader(f)]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{path}: unreadable ({e})") from None
    return [row for update, row in rows if upto is None or update <= upto]


@dataclass
class RunResult:
    """What a training run returns: its directory, configuration, metrics rows, the number of
    pairs it learned from and the policy."""

    out: Path
    config: TrainConfig
    metrics: list[dict]  # the rows of metrics.csv as numbers (update and selected int, the rest float or None)
    selected: int
    policy: Any  # the algorithm's policy class


def _csv(rows: list[dict], fields: tuple[str, ...]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _numbers(row: dict[str, str]) -> dict[str, int | float | None]:
    """A metrics.csv row with numbers for its strings: None where the run did not evaluate."""
    return {k: None if v == "" else int(v) if k in ("update", "selected") else float(v) for k, v in row.items()}


def _fmt(x: float | None) -> str:
    return "" if x is None else repr(float(x))


def load_policy(path: str | Path):
    """The policy saved in a run directory (its ``policy.safetensors``) or in a policy file, of
    the class its algorithm registered (the metadata's ``algo``): a callable from a batch of
    observations to a batch of actions. CheckpointError for a run that has not finished (saying
    how to continue it) or an algorithm this bail does not have."""
    path = Path(path)
    if path.is_dir():
        if not (path / "policy.safetensors").exists() and (path / "config.json").exists():
            done = [r["update"] for r in _read_rows(path / "metrics.csv")] if (
                path / "metrics.csv").exists() else []
            where = f"after {done[-1]} updates" if done else "before its first evaluation"
            snapshot = (f", or evaluate the state it saved then with: bail evaluate --policy {path} --snapshot"
                        if (path / "state.safetensors").exists() else "")
            raise CheckpointError(f"{path}: the run stopped {where} and has no final policy yet; finish it with: "
                                  f"bail train --resume --out {path}{snapshot}")
        path = path / "policy.safetensors"
    _, meta = load_tensors(path)
    name = meta.get("algo") or ("bcq" if meta.get("policy") == "bcq" else "bc")
    try:
        spec = algorithm(name)
    except ConfigError:
        raise CheckpointError(f"{path}: a policy of algorithm {name!r}, which this bail does not have") from None
    return spec.policy.load(path)


def prepare_batch(dataset: str | None, env_id: str | None, clip_actions: bool = False,
                  batch: Batch | None = None) -> tuple[Batch, str | None, np.ndarray, np.ndarray]:
    """Load (or, given ``batch``, take) a batch and validate it against its environment.

    Returns (batch, env id or None, action low, action high). Without an env the action bounds
    are the data's own per-dimension range.
    """
    if batch is None:
        source = dataset or str(shipped_batch_path())
        batch = load_batch(source)  # validated as it loads
    else:
        if not isinstance(batch, Batch):
            raise ConfigError(f"expected a bail.data.Batch, got {type(batch).__name__}")
        source = IN_MEMORY
    other_env = env_id is not None and batch.env_id is not None and env_id != batch.env_id
    env_id = env_id or batch.env_id
    if env_id is None:
        if source == IN_MEMORY:
            batch = validate_batch(batch, source=source)
        return batch, None, batch.actions.min(0), batch.actions.max(0)
    obs_dim, low, high = env_spaces(env_id)
    batch = validate_batch(batch, source=source, obs_dim=obs_dim, act_low=low, act_high=high,
                           clip_actions=clip_actions)
    if other_env:  # warned once the environment exists and fits the batch, so bad input stays one line
        warnings.warn(f"the batch was collected in {batch.env_id}, but the run evaluates in {env_id}: its "
                      "returns will not be comparable with the batch's", stacklevel=2)
    return batch, env_id, low, high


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
    out = Path(out)
    check_writable(out, directory=True)
    for module, wanted in (("tensorboardX", tensorboard), ("wandb", wandb)):
        if wanted is not None:
            check_available(module)
    if config is not None and type(config) is TrainConfig:  # the run fields only: the algorithm's default tables
        config = configure((asdict(config), "config"))
    stored = None
    if resume:
        stored = read_config(out)
        _check_state_kept(out)
        config = stored if config is None else _resumed_config(stored, config, out)
        if batch is None and _recorded_dataset(out) == IN_MEMORY:
            raise ConfigError(f"{out}: this run trained on a batch in memory: pass the same batch again to resume it")
    elif (out / "config.json").exists():
        raise ConfigError(f"{out}: run directory already holds a run; choose another --out or pass --resume")
    elif config is None:
        raise ConfigError("train needs a config unless it resumes a run (resume=True)")
    if batch is not None and config.dataset is not None:
        raise ConfigError("give either a batch in memory or config.dataset, not both")
    spec = algorithm(config.algo)
    if type(config) is not spec.config:
        raise ConfigError(f"the configuration's tables are not those of --algo {config.algo}: build it with "
                          "bail.algos.registry.configure")
    start = time.perf_counter()
    source_is_memory = batch is not None
    # The run directory exists from here on: one killed while its dataset loads is left empty,
    # and `bail train --resume` starts the run there; bad input removes it again.
    created = not resume and not out.exists()
    if created:
        try:
            out.mkdir(parents=True)
        except OSError as e:
            raise WriteError(f"{out}: cannot create the run directory ({one_line(e)})") from None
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
                out.rmdir()
        raise
    if isinstance(selected_by, dict) and selected_by.get("rule") == "weighted":
        warnings.warn(f"this batch holds the pairs `bail select --algo {selected_by.get('algo')}` kept; --algo "
                      f"{config.algo} trains on them without their weights (bail-weighted on the source batch uses "
                      "them)", stacklevel=2)
    if not resume:  # the dataset has loaded: from here on a stopped run can be resumed
        write_json(out / "config.json", {**spec.stored(config), "resolved_env_id": env_id,
                                         "resolved_dataset": IN_MEMORY if source_is_memory
                                         else config.dataset or str(shipped_batch_path()),
                                         "evaluation_seed": evaluation_seed(config.seed),
                                         "bail_version": bail.__version__, "versions": versions()})
    title = f"Upper envelope, {env_id or 'batch'} ({len(batch)} transitions)"
    try:
        program, selected, saved_seconds = _program(spec, config, batch, low, high, progress, out, resume, start,
                                                    title)
    except BailError as e:
        if not resume and not isinstance(e, WriteError):  # bad inputs: leave no run directory
            (out / "config.json").unlink(missing_ok=True)
            if created:
                with contextlib.suppress(OSError):
                    out.rmdir()
        raise
    # Training needs only program.data (a selection's rows are copies of their own): let the
    # batch go before the training program compiles.
    del batch
    release_freed_memory()
    digest = _data_digest(program.data)

    metric_fields = (*EVAL_FIELDS, *(f"{name}_{f}" for name in program.others for f in EVAL_FIELDS[1:]),
                     *program.losses, "selected")
    state, metrics, timings = None, [], []
    spent = time.perf_counter() - start if saved_seconds is None else saved_seconds
    if resume and (out / "state.safetensors").exists():
        state = _saved_state(out, digest)
        metrics = _read_rows(out / "metrics.csv", state.update)
        timings = _read_rows(out / "timings.csv", state.update)
        if len(metrics) != -(-state.update // config.eval_every):
            raise CheckpointError(f"{out / 'metrics.csv'}: rows do not match the saved state")
        if timings:
            try:
                spent = float(timings[-1]["wall_time_s"])
            except (KeyError, ValueError, TypeError):
                raise CheckpointError(f"{out / 'timings.csv'}: unreadable") from None
        if config.updates > state.update and state.update % config.eval_every:
            raise ConfigError(f"{out}: cannot extend a run that stopped after {state.update} updates, "
                              f"off its evaluation schedule (every {config.eval_every}): a longer run "
                              "would not have evaluated there")
    if stored is not None and config.updates != stored.updates:
        _extend_run(out, config)
    # wall_time_s continues from the saved seconds: time lost to an interruption is not counted.
    clock_zero = time.perf_counter() - spent
    loggers: list[TensorBoardLogger | WandbLogger] = []
    if tensorboard is not None:
        loggers.append(TensorBoardLogger(Path(tensorboard) / out.name))  # one per run
    if wandb is not None:
        loggers.append(WandbLogger(wandb, out, spec.stored(config)))
    bar = tqdm(total=config.updates, initial=state.update if state else 0,
               desc=f"{config.algo} updates", disable=not progress)
    done = state.update if state else 0
    if progress and done >= config.updates:
        bar.write(f"{out}: the run is finished ({config.updates} updates): nothing to train")
    elif progress:  # the bar moves once per evaluation: say so, and that the first one also compiles
        if done:
            bar.write(f"resuming at update {done} of {config.updates}")
        bar.write(f"training {config.algo} on {selected} pairs for {config.updates} updates, "
                  + (f"evaluating every {config.eval_every} on {plural(config.eval_episodes, 'episode')}"
                     if env_id else "without evaluation (no environment known)"))
        stretch = min(config.eval_every - done % config.eval_every, config.updates - done)
        bar.set_postfix_str(f"compiling, then {stretch} updates to the next evaluation")

    meta = {"env_id": env_id or "", "algo": config.algo, "bail_version": bail.__version__}

    def on_eval(update: int, policy, losses: dict[str, float], snapshot: TrainState, **others) -> None:
        row = {"update": str(update), "selected": str(selected), **{k: repr(v) for k, v in losses.items()}}
        if env_id is not None:
            for prefix, evaluated in (("", policy), *((f"{name}_", p) for name, p in others.items())):
                res = evaluate(evaluated, env_id, episodes=config.eval_episodes, seed=evaluation_seed(config.seed))
                row.update({prefix + "return_mean": _fmt(res.mean), prefix + "return_std": _fmt(res.std),
                            prefix + "normalized_mean": _fmt(res.normalized_mean),
                            prefix + "normalized_std": _fmt(res.normalized_std)})
            bar.set_postfix(ret=f"{float(row['return_mean']):.0f}", **{k: f"{v:.3g}" for k, v in losses.items()})
        else:
            bar.set_postfix({k: f"{v:.3g}" for k, v in losses.items()})
        metrics.append({k: row.get(k, "") for k in metric_fields})
        for logger in loggers:
            logger.log(metrics[-1], update)
        timings.append({"update": update, "wall_time_s": f"{time.perf_counter() - clock_zero:.2f}"})
        write_text(out / "metrics.csv", _csv(metrics, metric_fields))
        write_text(out / "timings.csv", _csv(timings, ("update", "wall_time_s")))
        save_tensors(out / "state.safetensors", snapshot.tensors(), {"data_sha256": digest})
        if update == config.updates:  # the final policy's siblings, before it: its file means finished
            for name, other in others.items():
                other.save(out / f"policy_{name}.safetensors", {**meta, "export": name})
        bar.update(update - bar.n)

    try:
        policy = run_program(program, config.updates, config.eval_every, config.seed, on_eval, state)
    finally:
        bar.close()
        for logger in loggers:
            logger.close()
    policy.save(out / "policy.safetensors", meta)
    return RunResult(out, config, [_numbers(row) for row in metrics], selected, policy)


def _saved_state(out: Path, digest: str) -> TrainState:
    """The training state ``out`` saved at its last evaluation; CheckpointError when it was
    reached on other training data (digest) or is damaged."""
    tensors, meta = load_tensors(out / "state.safetensors")
    if meta.get("data_sha256") != digest:
        raise CheckpointError(f"{out}: the dataset or code gives other training data than the saved run had")
    try:
        return TrainState.from_tensors(tensors)
    except KeyError as e:
        raise CheckpointError(f"{out / 'state.safetensors'}: missing tensor {e}") from None


def snapshot_policy(out: str | Path) -> tuple[Any, int]:
    """The policy of the training state a run saved at its last evaluation (``state.safetensors``)
    and the update it saved it at: for a run that has not finished, whose final policy does not
    exist yet. The program is rebuilt from the run's dataset and saved selection, so nothing is
    fitted or trained. CheckpointError when the run saved no state yet or trained on a batch in
    memory (which is not at hand again)."""
    out = Path(out)
    config = read_config(out)
    if not (out / "state.safetensors").exists():
        raise CheckpointError(f"{out}: no state.safetensors: a run saves its state at each evaluation, and this one "
                              "has not reached its first")
    if _recorded_dataset(out) == IN_MEMORY:
        raise CheckpointError(f"{out}: the run trained on a batch in memory, which its snapshot's program needs")
    spec = algorithm(config.algo)
    if spec.select is not None and not (out / "selection.safetensors").exists():
        raise CheckpointError(f"{out}: a state without the selection.safetensors it was trained on")
    batch, _, low, high = prepare_batch(config.dataset, config.env_id, config.clip_actions)
    program, _, _ = _program(spec, config, batch, low, high, False, out, True, time.perf_counter(), "")
    state = _saved_state(out, _data_digest(program.data))
    return run_program(program, state.update, config.eval_every, config.seed, None, state), state.update


def evaluations_without_state(out: Path) -> int:
    """The number of evaluations ``out``'s metrics.csv records when it has no
    ``state.safetensors`` to resume them from, 0 when it has one or no metrics. A run saves its
    state after each evaluation's row, so without the state at most the first row can exist; more
    is a copy of a run's small files (an export under docs/results) or a run whose state was
    deleted, which training from the start there would overwrite."""
    if (out / "state.safetensors").exists() or not (out / "metrics.csv").exists():
        return 0
    return len(_read_rows(out / "metrics.csv"))


def _check_state_kept(out: Path) -> None:
    """CheckpointError when ``out`` records evaluations but not the state they were reached with."""
    if (n := evaluations_without_state(out)) > 1:
        raise CheckpointError(f"{out}: metrics.csv records {n} evaluations but there is no "
                              "state.safetensors to resume them from (a copy of a run's small files?); "
                              "train the run again in another --out")


def _recorded_dataset(out: Path) -> str | None:
    """The ``resolved_dataset`` a run directory's config.json records (None if absent)."""
    try:
        return json.loads((out / "config.json").read_text()).get("resolved_dataset")
    except (OSError, ValueError, AttributeError):
        return None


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


def _extend_run(out: Path, config: TrainConfig) -> None:
    """Store the larger ``updates`` in ``out/config.json``; the run is unfinished again."""
    try:
        stored = json.loads((out / "config.json").read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{out / 'config.json'}: unreadable ({e})") from None
    write_json(out / "config.json", {**stored, "updates": config.updates})
    (out / "policy.safetensors").unlink(missing_ok=True)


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
             progress: bool, out: Path, resume: bool, start: float, title: str) -> tuple[Any, int, float | None]:
    """The algorithm's training program, the number of pairs it learns from, and the seconds the
    run had spent when it saved the selection it reuses (None when none is reused: no selection,
    or one made by this call)."""
    if spec.select is None:
        return spec.program(config, batch, low, high, None), len(batch), None
    selection, saved_seconds = _selection(spec, config, batch, out, progress, resume, start, title)
    return spec.program(config, batch, low, high, selection), int(selection.mask.sum()), saved_seconds


def _selection(spec: Algorithm, config: TrainConfig, batch: Batch, out: Path, progress: bool, resume: bool,
               start: float, title: str) -> tuple[Any, float | None]:
    """The algorithm's selection of the pairs it learns from, and the seconds the run had spent
    when it saved it (None when made by this call).

    The selection is saved, after ``envelope.json`` and ``envelope.png`` where it fits an
    envelope, as ``selection.safetensors`` with a digest of the batch and settings it was made
    from, so a resumed run reuses it rather than fitting the envelope again.
    """
    path = out / "selection.safetensors"
    if resume and path.exists():
        tensors, meta = load_tensors(path)
        mask = tensors.get("mask")
        if meta.get("input_sha256") != _selection_digest(batch, config) or mask is None or mask.shape != (len(batch),):
            raise CheckpointError(f"{path}: made from another dataset or configuration than this run's")
        try:
            return Selection(mask.astype(bool), "saved", weights=tensors.get("weights")), float(meta["seconds"])
        except (KeyError, ValueError):
            raise CheckpointError(f"{path}: damaged selection (no seconds)") from None
    assert spec.select is not None  # _program calls this for selecting algorithms only
    selection = spec.select(config, batch, progress)
    if selection.envelope is not None:
        _write_envelope(out, selection, int(selection.mask.sum()), title)
    saved = {"mask": selection.mask} if selection.weights is None else {"mask": selection.mask,
                                                                        "weights": selection.weights}
    save_tensors(path, saved, {"input_sha256": _selection_digest(batch, config),
                               "seconds": repr(time.perf_counter() - start)})
    return selection, None


def _selection_digest(batch: Batch, config: TrainConfig) -> str:
    """SHA-256 of what a selection depends on: the batch's arrays, the algorithm, the seed and
    the selection settings (the [selection] table; an algorithm without one: all its tables)."""
    tables = ({"selection": asdict(config.selection)} if hasattr(config, "selection")
              else {k: v for k, v in asdict(config).items() if isinstance(v, dict)})
    settings = json.dumps({"algo": config.algo, "seed": config.seed, **tables}, sort_keys=True)
    return _data_digest((*(getattr(batch, k) for k in KEYS), np.frombuffer(settings.encode(), np.uint8)))
