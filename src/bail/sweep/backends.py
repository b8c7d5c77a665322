"""Where a sweep's cells run (docs/design.md §8): in this process, in N local worker processes each
pinned to a core, or as Ray tasks. Each backend takes cells with ``submit``, hands back the next
finished one with ``wait_one`` as (cell, (ok, summary, seconds)), and runs at most ``slots`` at once;
a cell whose worker process died is run again up to RETRIES times, resuming from its checkpoints."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from bail.errors import ConfigError
from bail.files import one_line
from bail.sweep.cells import CollectCell, TrainCell
from bail.sweep.worker import pin_to_core, run_cell

RETRIES = 3  # runs of a cell whose worker process died (local pool or Ray), after the first


class Inline:
    """Runs each cell in this process when it is submitted."""

    slots = 1

    def __init__(self) -> None:
        self.done: list[tuple[object, tuple]] = []

    def submit(self, cell):
        """Start ``cell``."""
        self.done.append((cell, run_cell(cell)))

    def wait_one(self):
        """The next finished cell and its (ok, summary, seconds)."""
        return self.done.pop(0)

    def close(self):
        """Release the workers."""
        pass


class Pool:
    """N spawned worker processes, each pinned to its own core (fork deadlocks under JAX).

    A worker process that dies (killed, out of memory) breaks the whole process pool and every
    cell in flight with it: the pool is started anew and those cells are submitted again, up to
    RETRIES times each, resuming from their checkpoints; a cell that still fails is reported as
    failed, like any other.
    """

    def __init__(self, workers: int, log: Callable[[str], None]):
        self.slots = workers
        self.log = log
        self.futures: dict[Future, CollectCell | TrainCell] = {}  # future → its cell
        self.tries: dict[str, int] = {}  # cell label → runs lost to a dead worker
        self.lost: list[tuple[CollectCell | TrainCell, tuple]] = []  # cells out of retries, reported one by one
        self._start()

    def _start(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        cores = ctx.Queue()
        available = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
        for i in range(self.slots):
            cores.put(available[i % len(available)])
        self.pool = ProcessPoolExecutor(self.slots, mp_context=ctx, initializer=pin_to_core, initargs=(cores,))

    def submit(self, cell):
        """Start ``cell``."""
        self.futures[self.pool.submit(run_cell, cell)] = cell

    def wait_one(self):
        """The next finished cell and its (ok, summary, seconds)."""
        while not self.lost:
            done, _ = wait(self.futures, return_when=FIRST_COMPLETED)
            future = next(iter(done))
            try:
                result = future.result()
            except BrokenProcessPool:
                self._restart()
                continue
            return self.futures.pop(future), result
        return self.lost.pop(0)

    def _restart(self) -> None:
        """Start a new pool and resubmit the cells the broken one lost (not those it had finished)."""
        self.pool.shutdown(wait=True, cancel_futures=True)
        finished = {f: c for f, c in self.futures.items()
                    if not f.cancelled() and not isinstance(f.exception(), BrokenProcessPool)}
        cells = [c for f, c in self.futures.items() if f not in finished]
        self.log(f"a worker process died: restarting the pool and resubmitting {len(cells)} cell(s)")
        self.futures = finished
        self._start()
        for cell in cells:
            tries = self.tries[cell.label] = self.tries.get(cell.label, 0) + 1
            if tries > RETRIES:
                self.lost.append((cell, (False, f"its worker process died {tries} times", 0.0)))
            else:
                self.submit(cell)

    def close(self):
        """Release the workers."""
        self.pool.shutdown(cancel_futures=True)


class Ray:
    """One Ray task per cell on the cluster at ``address`` (None starts a local Ray instance).

    A task whose worker process dies (killed, out of memory, its node lost) is run again, up to
    RETRIES times, and resumes from the checkpoint its cell left; a cell that still fails is
    reported as failed, like any other.
    """

    slots = 1 << 30  # Ray queues the tasks itself

    def __init__(self, address: str | None, workers: int):
        try:
            import ray
        except ImportError:
            raise ConfigError("--backend ray needs Ray: pip install 'bail[ray]'") from None
        self.ray = ray
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {} if address else {"num_cpus": workers}
            try:
                ray.init(address=address, include_dashboard=False, log_to_driver=False, **kwargs)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise ConfigError(f"cannot connect to the Ray cluster at {address}: {e}") from None
        self.task = ray.remote(num_cpus=1, max_retries=RETRIES)(run_cell)
        self.refs: dict[Any, object] = {}  # Ray object ref → its cell

    def submit(self, cell):
        """Start ``cell``."""
        self.refs[self.task.remote(cell)] = cell

    def wait_one(self):
        """The next finished cell and its (ok, summary, seconds)."""
        (ref,), _ = self.ray.wait(list(self.refs), num_returns=1)
        cell = self.refs.pop(ref)
        try:
            return cell, self.ray.get(ref)
        except self.ray.exceptions.RayError as e:  # the worker died on every try, or Ray failed
            return cell, (False, f"Ray: {type(e).__name__}: {one_line(e)}", 0.0)

    def close(self):
        """Release the workers."""
        pass
