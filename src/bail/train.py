"""One training run: dataset → selection → behavioural cloning → evaluations → run directory.

A run directory (docs/design.md §5) holds ``config.json`` (written as soon as the dataset has loaded,
enough to reproduce the run with the dataset), ``metrics.csv`` (one row per evaluation;
deterministic for a given seed), ``timings.csv`` (wall-clock seconds spent on the run up to each
evaluation, kept apart so metrics stay reproducible), ``state.safetensors`` (the training state
after the last evaluation), ``policy.safetensors`` (written last: its presence means the run
finished) and, for envelope-based algorithms, ``envelope.json``, ``envelope.png`` and
``selection.safetensors`` (the selected pairs, with a digest of the batch and settings they were
selected from).

Stopping and resuming: every file is written atomically, in the order config.json → envelope
files → selection → per evaluation metrics, timings, state → policy, and ``--resume`` continues
from the files a stopped run (killed, or failed to write: disk full) left. Killed while loading
its dataset, a run has saved nothing: the same command, without ``--resume``, starts it again
(``--resume`` says so). Killed during the envelope fit, it fits again; later, it reuses the saved
selection and continues from the last saved state, so it ends with the metrics and parameters
of an uninterrupted run. A start that fails on its inputs during the selection (too few rows, a
bad option) removes the config.json it wrote: a failed start leaves no run directory. On
resuming, ``timings.csv`` continues from the seconds saved with the last state (or with the
selection); the time an interruption lost (work after the last save, reloading) is not counted.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import time
import warnings
from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path

import numpy as np
from tqdm import tqdm

import bail
from bail.algos.bail import (
    SELECTION_OF,
    Selection,
    SelectionConfig,
    batch_returns,
    select_pairs,
)
from bail.algos.bcq import BCQConfig, BCQPolicy, bcq_program
from bail.algos.progressive import ProgressiveConfig, progressive_program
from bail.config import check_ranges
from bail.data import Batch, load_batch, validate_batch
from bail.data.batch import KEYS
from bail.envelope import EnvelopeConfig, envelope_stats
from bail.envs import env_spaces
from bail.errors import BailError, CheckpointError, ConfigError, WriteError
from bail.evaluate import evaluate
from bail.files import write_json, write_text
from bail.imitation import BCConfig, bc_program
from bail.loggers import TensorBoardLogger
from bail.loop import Program, TrainState, run_program
from bail.memory import aligned_rows, release_freed_memory
from bail.nets import Policy, load_tensors, save_tensors
from bail.plots import plot_envelope
from bail.selection import effective_fraction

SHIPPED_BATCH = "hopper_ddpg_sigma0.5.h5"
ALGOS = (*SELECTION_OF, "bcq", "progressive")
IN_MEMORY = "<in-memory Batch>"  # the dataset a run records when it trained on a Batch it was given
EVAL_FIELDS = ("update", "return_mean", "return_std", "normalized_mean", "normalized_std")


def shipped_batch_path() -> Path:
    """Path of the Hopper-v5 batch that ships inside the package (DDPG, σ = 0.5)."""
    return Path(str(resources.files("bail") / "datasets" / SHIPPED_BATCH))


@dataclass(frozen=True)
class TrainConfig:
    """One training run (``bail train``), as stored in its ``config.json`` and read from
    ``bail train --config run.toml`` (the same nested keys).

    Attributes:
        dataset: batch file (.h5/.npz) or minari:<id>; None = the shipped batch
        algo: the algorithm, one of ALGOS
        env_id: Gymnasium env id to evaluate in; None = the env id stored with the dataset
        updates: policy updates (BC steps; BCQ or progressive iterations); our CPU-sized
            default: the paper's Table 1 reports 1 M updates (§5)
        eval_every: updates between evaluations; our choice (the paper does not say how often it evaluated)
        eval_episodes: evaluation episodes; paper §5: "the test return averaged over 10 episodes"
        seed: seed of the envelope fit, the training and (offset) the evaluations
        clip_actions: clip out-of-bound actions (with a warning) instead of failing
        selection: returns, envelope and selection settings (SelectionConfig)
        bc: behavioural cloning settings (BCConfig)
        bcq: BCQ settings (BCQConfig)
        progressive: progressive BAIL settings (ProgressiveConfig)
    """

    dataset: str | None = None
    algo: str = "bail"
    env_id: str | None = None
    updates: int = 100_000
    eval_every: int = 5_000
    eval_episodes: int = 10
    seed: int = 0
    clip_actions: bool = False
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    bc: BCConfig = field(default_factory=BCConfig)
    bcq: BCQConfig = field(default_factory=BCQConfig)
    progressive: ProgressiveConfig = field(default_factory=ProgressiveConfig)

    def __post_init__(self) -> None:
        check_ranges(self, positive=("updates", "eval_every", "eval_episodes"), nonnegative=("seed",))


def config_from_dict(d: dict) -> TrainConfig:
    """Rebuild a TrainConfig from its config.json form (extra keys, such as resolved paths, ignored)."""
    nested = {"selection": SelectionConfig, "envelope": EnvelopeConfig, "bc": BCConfig,
              "bcq": BCQConfig, "progressive": ProgressiveConfig}

    def build(cls, values):
        kwargs = {}
        for f in fields(cls):
            if f.name in values:
                v = values[f.name]
                if f.name in nested:
                    v = build(nested[f.name], v)
                elif isinstance(v, list):
                    v = tuple(v)
                kwargs[f.name] = v
        return cls(**kwargs)
    try:
        return build(TrainConfig, d)
    except (TypeError, AttributeError) as e:
        raise CheckpointError(f"config.json does not describe a training run ({e})") from None


def read_config(out: Path) -> TrainConfig:
    """The TrainConfig stored in a run directory."""
    try:
        return config_from_dict(json.loads((out / "config.json").read_text()))
    except FileNotFoundError:
        raise CheckpointError(f"{out}: no config.json, nothing to resume (a run stopped while loading its "
                              "dataset saved nothing): run the same command again without --resume") from None
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{out / 'config.json'}: unreadable ({e})") from None


def _read_rows(path: Path, upto: int) -> list[dict]:
    """Rows of a CSV written by this module with update <= upto."""
    try:
        with open(path, newline="") as f:
            return [row for row in csv.DictReader(f) if int(row["update"]) <= upto]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"{path}: unreadable ({e})") from None


@dataclass
class RunResult:
    """What a training run returns: its directory, configuration, metrics rows, the number of
    pairs it learned from and the policy."""

    out: Path
    config: TrainConfig
    metrics: list[dict]  # the rows of metrics.csv
    selected: int
    policy: Policy | BCQPolicy


def _csv(rows: list[dict], fields: tuple[str, ...]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _fmt(x: float | None) -> str:
    return "" if x is None else repr(float(x))


def load_policy(path: str | Path) -> Policy | BCQPolicy:
    """The policy saved in a ``policy.safetensors``, of the kind its metadata names."""
    _, meta = load_tensors(path)
    return BCQPolicy.load(path) if meta.get("policy") == "bcq" else Policy.load(path)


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
    env_id = env_id or batch.env_id
    if env_id is None:
        if source == IN_MEMORY:
            batch = validate_batch(batch, source=source)
        return batch, None, batch.actions.min(0), batch.actions.max(0)
    obs_dim, low, high = env_spaces(env_id)
    batch = validate_batch(batch, source=source, obs_dim=obs_dim, act_low=low, act_high=high,
                           clip_actions=clip_actions)
    return batch, env_id, low, high


def train(config: TrainConfig | None, out: str | Path, progress: bool = True, resume: bool = False,
          batch: Batch | None = None, tensorboard: str | Path | None = None) -> RunResult:
    """Run ``config.algo`` on the dataset and write the run directory ``out``; returns the
    RunResult (metrics rows, number of pairs learned from, the trained policy).

    ``batch`` trains on a Batch in memory instead of ``config.dataset`` (which must then be None);
    the run directory records it as an in-memory batch, and resuming such a run needs the same
    batch passed again (its digests are checked). ``tensorboard`` also logs every evaluation to
    that TensorBoard directory (:class:`bail.loggers.TensorBoardLogger`).

    Evaluates every ``eval_every`` updates when an environment is known; otherwise the run
    trains and saves the policy and reports that evaluation was skipped. With ``resume`` the
    configuration comes from ``out/config.json`` and the run continues from what it saved (see
    the module docstring), ending with the same metrics and parameters as a run that was never
    interrupted. A ``config`` given with ``resume`` must equal the stored one except for a larger
    ``updates``, which extends the run to the result of a run started with that many updates.
    """
    out = Path(out)
    stored = None
    if resume:
        stored = read_config(out)
        config = stored if config is None else _resumed_config(stored, config, out)
        if batch is None and _recorded_dataset(out) == IN_MEMORY:
            raise ConfigError(f"{out}: this run trained on a batch in memory: pass the same batch again to resume it")
    elif (out / "config.json").exists():
        raise ConfigError(f"{out}: run directory already holds a run; choose another --out or pass --resume")
    elif config is None:
        raise ConfigError("train needs a config unless it resumes a run (resume=True)")
    if batch is not None and config.dataset is not None:
        raise ConfigError("give either a batch in memory or config.dataset, not both")
    if config.algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {config.algo!r}; choose from {', '.join(ALGOS)}")
    start = time.perf_counter()
    source_is_memory = batch is not None
    batch, env_id, low, high = prepare_batch(config.dataset, config.env_id, config.clip_actions, batch)
    selected_by = batch.attrs.get("selection")
    if isinstance(selected_by, dict) and selected_by.get("rule") == "weighted":
        warnings.warn(f"this batch holds the pairs `bail select --algo {selected_by.get('algo')}` kept; --algo "
                      f"{config.algo} trains on them without their weights (bail-weighted on the source batch uses "
                      "them)", stacklevel=2)
    if not resume:  # the dataset has loaded: from here on a stopped run can be resumed
        created = not out.exists()
        write_json(out / "config.json", {**asdict(config), "resolved_env_id": env_id,
                                         "resolved_dataset": IN_MEMORY if source_is_memory
                                         else config.dataset or str(shipped_batch_path()),
                                         "bail_version": bail.__version__})
    title = f"Upper envelope, {env_id or 'batch'} ({len(batch)} transitions)"
    try:
        program, selected, saved_seconds = _program(config, batch, low, high, progress, out, resume, start, title)
    except BailError as e:
        if not resume and not isinstance(e, WriteError):  # bad inputs: leave no run directory
            (out / "config.json").unlink(missing_ok=True)
            if created:
                with contextlib.suppress(OSError):
                    out.rmdir()
        raise
    # Training needs only program.data (BAIL's selected rows are copies of their own): let the
    # batch go before the training program compiles.
    del batch
    release_freed_memory()
    digest = _data_digest(program.data)

    metric_fields = (*EVAL_FIELDS, *program.losses, "selected")
    state, metrics, timings = None, [], []
    spent = time.perf_counter() - start if saved_seconds is None else saved_seconds
    if resume and (out / "state.safetensors").exists():
        tensors, meta = load_tensors(out / "state.safetensors")
        if meta.get("data_sha256") != digest:
            raise CheckpointError(f"{out}: the dataset or code gives other training data than the saved run had")
        try:
            state = TrainState.from_tensors(tensors)
        except KeyError as e:
            raise CheckpointError(f"{out / 'state.safetensors'}: missing tensor {e}") from None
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
    logger = None if tensorboard is None else TensorBoardLogger(tensorboard)
    bar = tqdm(total=config.updates, initial=state.update if state else 0,
               desc=f"{config.algo} updates", disable=not progress)

    def on_eval(update: int, policy, losses: dict[str, float], snapshot: TrainState) -> None:
        row = {"update": str(update), "selected": str(selected), **{k: repr(v) for k, v in losses.items()}}
        if env_id is not None:
            res = evaluate(policy, env_id, episodes=config.eval_episodes, seed=10_000 * (config.seed + 1))
            row.update(return_mean=_fmt(res.mean), return_std=_fmt(res.std),
                       normalized_mean=_fmt(res.normalized_mean), normalized_std=_fmt(res.normalized_std))
            bar.set_postfix(ret=f"{res.mean:.0f}", **{k: f"{v:.3g}" for k, v in losses.items()})
        else:
            bar.set_postfix({k: f"{v:.3g}" for k, v in losses.items()})
        metrics.append({k: row.get(k, "") for k in metric_fields})
        if logger is not None:
            logger.log(metrics[-1], update)
        timings.append({"update": update, "wall_time_s": f"{time.perf_counter() - clock_zero:.2f}"})
        write_text(out / "metrics.csv", _csv(metrics, metric_fields))
        write_text(out / "timings.csv", _csv(timings, ("update", "wall_time_s")))
        save_tensors(out / "state.safetensors", snapshot.tensors(), {"data_sha256": digest})
        bar.update(update - bar.n)

    try:
        policy = run_program(program, config.updates, config.eval_every, config.seed, on_eval, state)
    finally:
        bar.close()
        if logger is not None:
            logger.close()
    policy.save(out / "policy.safetensors", {"env_id": env_id or "", "algo": config.algo,
                                             "bail_version": bail.__version__})
    return RunResult(out, config, metrics, selected, policy)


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

    changed = [p for p in changed_fields(stored, config) if p != "updates"]
    if changed:
        what = "; ".join(f"{p} = {get_path(stored, p)!r}, not {get_path(config, p)!r}" for p in changed)
        raise ConfigError(f"{out}: --resume continues the run with its own settings, which differ: {what}")
    if config.updates < stored.updates:
        raise ConfigError(f"{out}: --resume cannot shorten the run from {stored.updates} to "
                          f"{config.updates} updates")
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
    """SHA-256 of the training data's bytes, array after array, read in place (no copies)."""
    h = hashlib.sha256()
    for d in data:
        h.update(np.ascontiguousarray(d))  # type: ignore[arg-type]  # numpy's stubs: __buffer__ only on 3.12+
    return h.hexdigest()


def _write_envelope(out: Path, sel: Selection, selected: int, title: str) -> None:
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


def _program(config: TrainConfig, batch: Batch, low: np.ndarray, high: np.ndarray, progress: bool,
             out: Path, resume: bool, start: float, title: str) -> tuple[Program, int, float | None]:
    """The algorithm's training program, the number of pairs it imitates or learns from, and the
    seconds the run had spent when it saved the selection it reuses (None when none is reused:
    no selection, or one made by this call)."""
    if config.algo == "bcq":
        return bcq_program(batch.observations, batch.actions, batch.rewards, batch.next_observations,
                           batch.terminals, low, high, config.bcq, seed=config.seed), len(batch), None
    if config.algo == "progressive":
        if config.selection.envelope.ensemble != 1:
            raise ConfigError("--ensemble applies to the selections with a fitted envelope, not to progressive")
        G = batch_returns(batch, config.selection)
        return progressive_program(batch.observations, batch.actions, G, low, high,
                                   config.selection.fraction, config.progressive,
                                   config.selection.envelope, config.bc), len(batch), None
    mask, weights, saved_seconds = _selection(config, batch, out, progress, resume, start, title)
    program = bc_program(aligned_rows(batch.observations, mask), aligned_rows(batch.actions, mask),
                         low, high, config.bc, None if weights is None else weights[mask])
    return program, int(mask.sum()), saved_seconds


def _selection(config: TrainConfig, batch: Batch, out: Path, progress: bool, resume: bool, start: float,
               title: str) -> tuple[np.ndarray, np.ndarray | None, float | None]:
    """The mask of the pairs to imitate, their imitation weights (``bail-weighted``; None
    otherwise), and the seconds the run had spent when it saved them (None when made by this
    call).

    An envelope-based selection is saved, after ``envelope.json`` and ``envelope.png``, as
    ``selection.safetensors`` with a digest of the batch and settings it was made from, so a
    resumed run reuses it rather than fitting the envelope again.
    """
    path = out / "selection.safetensors"
    if resume and path.exists():
        tensors, meta = load_tensors(path)
        mask = tensors.get("mask")
        if meta.get("input_sha256") != _selection_digest(batch, config) or mask is None or mask.shape != (len(batch),):
            raise CheckpointError(f"{path}: made from another dataset or configuration than this run's")
        try:
            return mask.astype(bool), tensors.get("weights"), float(meta["seconds"])
        except (KeyError, ValueError):
            raise CheckpointError(f"{path}: damaged selection (no seconds)") from None
    sel = select_pairs(batch, config.algo, config.selection, seed=config.seed, progress=progress)
    if sel.envelope is not None:
        _write_envelope(out, sel, int(sel.mask.sum()), title)
        saved = {"mask": sel.mask} if sel.weights is None else {"mask": sel.mask, "weights": sel.weights}
        save_tensors(path, saved, {"input_sha256": _selection_digest(batch, config),
                                   "seconds": repr(time.perf_counter() - start)})
    return sel.mask, sel.weights, None


def _selection_digest(batch: Batch, config: TrainConfig) -> str:
    """SHA-256 of what a selection depends on: the batch's arrays, the algorithm, seed and
    selection settings."""
    settings = json.dumps({"algo": config.algo, "seed": config.seed, "selection": asdict(config.selection)},
                          sort_keys=True)
    return _data_digest((*(getattr(batch, k) for k in KEYS), np.frombuffer(settings.encode(), np.uint8)))
