"""Running a sweep (docs/design.md §8): in this process, in N local worker processes, or as Ray tasks.

Cells that are already finished are skipped, so running a sweep again resumes it; a training cell
starts as soon as the batch it needs exists, and a cell an interruption left half done resumes
from its own checkpoint. Every backend runs the same :func:`bail.sweep.worker.run_cell`.
"""

from __future__ import annotations

import fcntl
import json
import os
import warnings
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from bail.algos.registry import algorithm
from bail.errors import BailError, ConfigError, WriteError
from bail.files import check_writable, json_default, one_line, plural, write_json
from bail.host import cores
from bail.rundir import RunDir
from bail.sweep.backends import Inline, Pool, Ray
from bail.sweep.cells import CollectCell, TrainCell
from bail.sweep.grid import Sweep
from bail.sweep.worker import batch_info, batch_info_path

BACKENDS = ("local", "ray")
LOCK_FILE = "sweep.lock"  # held by the sweep running in a directory
def _schedule(sweep: Sweep) -> Callable[[CollectCell | TrainCell], tuple]:
    """Sort key of the cells to run: batch by batch in the sweep file's order — a batch's
    collection, then its training cells, costliest first. On a few local workers whole batches
    finish early (instead of every batch being collected before any training starts), and a long
    cell does not begin last while the other workers idle."""
    rank = {name: i for i, name in enumerate(sweep.batch_sources)}

    def key(cell: CollectCell | TrainCell) -> tuple:
        if isinstance(cell, CollectCell):
            return rank[cell.batch], 0, 0.0
        return rank[cell.batch], 1, -algorithm(cell.config.algo).cost_of(cell.config)
    return key


@dataclass
class SweepSummary:
    """What one `run_sweep` call did."""

    ran: int  # cells run by this call
    skipped: int  # cells already finished before it
    failed: list[tuple[str, str]]  # (cell label, error) of the cells that failed or could not start


def _new_spec(sweep: Sweep, out: Path) -> dict | None:
    """The specification to store as ``sweep.json``, or None when ``out`` already holds this same
    sweep; raises ConfigError when it holds another one."""
    path = out / "sweep.json"
    spec = json.loads(json.dumps(sweep.spec, default=json_default))
    if not path.exists():
        return spec
    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: unreadable ({e})") from None
    if stored != spec:
        key, was, now = _first_difference(stored, spec)
        raise ConfigError(f"{out}: holds a different sweep: {key} is {was} in its sweep.json but {now} "
                          "in the sweep file; choose another --out")
    return None


@contextmanager
def sweep_lock(out: Path):
    """Hold ``out/sweep.lock`` (an exclusive ``flock``, the file holding this process id) while
    the block runs; raises ConfigError naming the directory and the holder's process id when
    another sweep holds it. The kernel releases the lock of a process that died, so a stale
    lock file is simply taken over; the file is removed on leaving the block."""
    path = out / LOCK_FILE
    try:
        out.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise ConfigError(f"{out}: another sweep (process {holder}) is running in this directory; "
                                  "wait for it to finish or stop it") from None
            try:  # the lock counts only if the file is still the one at path (not removed by its holder)
                if os.path.samestat(os.fstat(fd), os.stat(path)):
                    break
            except FileNotFoundError:
                pass
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
    except OSError as e:  # a read-only directory, a file system without locks
        raise WriteError(f"{path}: cannot take the sweep lock ({one_line(e)})") from e
    try:
        yield
    finally:
        os.unlink(path)  # while still holding it, so no one else can have taken it
        os.close(fd)


_MISSING = object()


def _first_difference(a, b, where: str = "") -> tuple[str, str, str]:
    """(dotted key, value in ``a``, value in ``b``) of the first place nested ``a`` and ``b`` differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in [*a, *(k for k in b if k not in a)]:
            if a.get(k, _MISSING) != b.get(k, _MISSING):
                return _first_difference(a.get(k, _MISSING), b.get(k, _MISSING), f"{where}.{k}" if where else k)
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            if x != y:
                return _first_difference(x, y, f"{where}[{i}]")
    return where or "the specification", _show(a), _show(b)


def _show(value) -> str:
    return "absent" if value is _MISSING else repr(value)


def _check_extensions(cells: tuple[TrainCell, ...]) -> None:
    """ConfigError for the first run copied in with fewer updates than its cell's that cannot be
    extended to the run started with the cell's (see ``Algorithm.horizon``)."""
    for cell in cells:
        if cell.shorter and (span := algorithm(cell.config.algo).spans_run(cell.config)):
            raise ConfigError(f"{cell.out}: this run began with fewer updates than the cell's {cell.config.updates} "
                              f"and cannot be extended to them: {span}; move it away and the sweep trains the "
                              "cell afresh")


def _check_batches(sweep: Sweep) -> None:
    """ConfigError for the first existing batch whose observations or actions do not fit the env
    its cells evaluate in (a collected batch fits by construction)."""
    from bail.data.io import batch_header
    from bail.envs import env_spaces

    collected = {c.batch for c in sweep.collect}
    for name, dataset in sweep.batch_sources.items():
        envs = {t.config.env_id for t in sweep.train if t.batch == name and t.config.env_id is not None}
        if name in collected or not envs:
            continue
        _, obs, act = batch_header(dataset)
        for env_id in sorted(envs):
            obs_dim, low, _ = env_spaces(env_id)
            for what, have, want in (("observations", obs, obs_dim), ("actions", act, len(low))):
                if have is not None and have != want:
                    raise ConfigError(f"batch {name} ({dataset}): {have}-dim {what}, but {env_id}, which its "
                                      f"cells evaluate in, has {want}-dim {what}")


def run_sweep(sweep: Sweep, out: str | Path, backend: str = "local", workers: int = 1,
              address: str | None = None, log: Callable[[str], None] = print) -> SweepSummary:
    """Run every unfinished cell of ``sweep`` under ``out``; returns what ran, was skipped or failed.

    ``workers`` is the number of local processes (1: this process) or, with ``backend="ray"`` and
    no ``address``, the CPUs of the local Ray instance.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; choose from {', '.join(BACKENDS)}")
    if workers < 1:
        raise ConfigError("--workers must be positive")
    if backend == "local" and workers > cores():
        warnings.warn(f"--workers {workers} on {plural(cores(), 'core')}: workers share cores (each is pinned to "
                      "one), so cells run slower and their wall times mean less", stacklevel=2)
    out = Path(out)
    check_writable(out, directory=True)
    _new_spec(sweep, out)  # a different sweep fails here, before any batch is read
    _check_extensions(sweep.train)
    _check_batches(sweep)
    collected = {c.batch: c for c in sweep.collect}
    # Read every existing batch before writing anything: a missing or malformed one leaves no
    # sweep directory behind.
    infos = {name: batch_info(name, dataset) for name, dataset in sweep.batch_sources.items()
             if (name not in collected or collected[name].done)
             and not batch_info_path(out, name).exists()}
    with sweep_lock(out):
        return _run_locked(sweep, out, backend, workers, address, log, infos)


def _run_locked(sweep: Sweep, out: Path, backend: str, workers: int, address: str | None,
                log: Callable[[str], None], infos: dict[str, dict]) -> SweepSummary:
    """:func:`run_sweep` once it holds the sweep directory's lock."""
    spec = _new_spec(sweep, out)  # again: another sweep may have finished in the directory meanwhile
    if spec is not None:
        write_json(out / "sweep.json", spec)
    for name, info in infos.items():
        write_json(batch_info_path(out, name), info)

    todo_collect = [c for c in sweep.collect if not c.done]
    todo_train = [t for t in sweep.train if not t.done]
    skipped = len(sweep.collect) + len(sweep.train) - len(todo_collect) - len(todo_train)
    missing = {c.batch for c in todo_collect}
    ready: list[CollectCell | TrainCell] = todo_collect + [t for t in todo_train if t.needs not in missing]
    schedule = _schedule(sweep)
    ready.sort(key=schedule)
    waiting = [t for t in todo_train if t.needs in missing]
    total = len(ready) + len(waiting)
    log(f"sweep {sweep.name}: {plural(total, 'cell')} to run, {skipped} already finished ({backend} backend)")
    if total == 0:
        return SweepSummary(0, skipped, [])

    executor: Inline | Pool | Ray
    if backend == "ray":
        executor = Ray(address, workers)
    else:
        executor = Inline() if workers == 1 else Pool(workers, log)
    ran, failed, in_flight = 0, [], 0
    try:
        while ready or in_flight:
            while ready and in_flight < executor.slots:
                executor.submit(ready.pop(0))
                in_flight += 1
            cell, (ok, summary, seconds) = executor.wait_one()
            in_flight -= 1
            ran += 1
            log(f"[{ran}/{total}] {cell.label}: {'' if ok else 'FAILED: '}{summary} ({seconds:.0f} s)")
            if not ok:
                failed.append((cell.label, summary))
            if isinstance(cell, CollectCell):
                if ok:
                    ready += [t for t in waiting if t.needs == cell.batch]
                    ready.sort(key=schedule)
                else:
                    failed += [(t.label, f"its batch {cell.batch} failed") for t in waiting if t.needs == cell.batch]
                    ran += sum(t.needs == cell.batch for t in waiting)
                waiting = [t for t in waiting if t.needs != cell.batch]
    finally:
        executor.close()
    return SweepSummary(ran, skipped, failed)


def _steps_done(checkpoint: Path) -> int | None:
    """The environment steps recorded in a collection checkpoint's header (its tensors are not
    read), or None if it cannot be read."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(checkpoint), "np") as f:
            return int((f.metadata() or {})["t"])
    except (SafetensorError, OSError, ValueError, KeyError):
        return None


def sweep_status(sweep: Sweep, out: str | Path) -> list[tuple[str, str]]:
    """(state, cell label) of every cell, in the order :func:`run_sweep` would run them; the state
    is ``done``, ``started`` (a checkpoint it resumes from, with the steps or updates done),
    ``refused`` (evaluations without the state to resume them, which running the cell refuses:
    :meth:`bail.rundir.RunDir.evaluations_without_state`) or ``to do``. Reads only file names,
    ``metrics.csv`` and checkpoint headers: safe beside a running sweep. Raises ConfigError when
    ``out`` holds a different sweep."""
    _new_spec(sweep, Path(out))
    cells: list[CollectCell | TrainCell] = [*sweep.collect, *sweep.train]
    rows = []
    for cell in sorted(cells, key=_schedule(sweep)):
        if cell.done:
            state = "done"
        elif isinstance(cell, CollectCell) and cell.checkpoint.exists():
            steps = _steps_done(cell.checkpoint)
            state = "started" if steps is None else f"started, {steps} of {cell.config.steps} steps"
        elif (isinstance(cell, TrainCell) and cell.started
              and (lost := RunDir(cell.out).evaluations_without_state()) > 1):
            state = f"refused, {lost} evaluations without their state.safetensors (a copy of a run's small files?)"
        elif isinstance(cell, TrainCell) and cell.started:
            done = RunDir(cell.out).last_update()
            state = "started" if done is None else f"started, {done} of {cell.config.updates} updates"
        else:
            state = "to do"
        rows.append((state, cell.label))
    return rows


def raise_on_failures(summary: SweepSummary) -> None:
    """Raise a BailError naming the first failure if any cell failed."""
    if summary.failed:
        label, error = summary.failed[0]
        raise BailError(f"{len(summary.failed)} cell(s) failed; first: {label}: {error}")
