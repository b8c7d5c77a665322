"""What one worker does with one cell. Imports nothing heavy at module level, so a worker process
can pin itself to a core before JAX is imported (docs/design.md §3: the XLA thread flags do not pin)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path


def batch_info_path(out: Path, batch: str) -> Path:
    """Where a sweep stores a batch's attributes: ``<out>/batches/<batch>.json``."""
    return out / "batches" / f"{batch}.json"


def batch_info(batch: str, dataset: str) -> dict:
    """A batch's attributes (env, agent, final-policy statistics, evaluation curve), stored as
    ``batches/<batch>.json`` so that the report reads them without opening the batch itself."""
    from bail.data import load_batch
    from bail.files import json_default

    b = load_batch(dataset)
    return json.loads(json.dumps({"batch": batch, "dataset": dataset, "transitions": len(b), **b.attrs},
                                 default=json_default))


def pin_to_core(cores) -> None:
    """Process-pool initializer: take one core id from the ``cores`` queue and run on it alone."""
    core = cores.get()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})


def run_cell(cell) -> tuple[bool, str, float]:
    """Run a CollectCell or TrainCell to completion, resuming whatever an interrupted attempt left.

    Returns (succeeded, one-line summary or error, seconds). Errors are returned, not raised, so
    one bad cell does not stop a sweep and every backend reports failures the same way.
    """
    from bail.errors import BailError
    from bail.files import one_line
    from bail.sweep.grid import CollectCell

    start = time.perf_counter()
    try:
        summary = _collect(cell) if isinstance(cell, CollectCell) else _train(cell)
        return True, summary, time.perf_counter() - start
    except BailError as e:
        return False, one_line(e), time.perf_counter() - start
    except Exception as e:  # noqa: BLE001 - a bug, not bad input: still only this cell's failure
        return False, f"{type(e).__name__}: {one_line(e)}", time.perf_counter() - start


def _collect(cell) -> str:
    """Collect the batch, then store its attributes beside it (``<batch>.json``, what the report
    reads), so that a cell run without :func:`run_sweep` leaves the same files."""
    from bail.collect import collect_to_file
    from bail.files import write_json

    batch = collect_to_file(cell.config, cell.path, resume=True, progress=False)
    write_json(cell.path.with_suffix(".json"), batch_info(cell.batch, str(cell.path)))
    return (f"{len(batch)} transitions, final policy {batch.attrs['final_policy_mean']:.1f} ± "
            f"{batch.attrs['final_policy_std']:.1f}")


def _train(cell) -> str:
    from bail.train import train

    # a shorter run is extended to the cell's config; train refuses it if anything else differs
    config = cell.config if cell.shorter or not cell.started else None
    result = train(config, cell.out, progress=False, resume=cell.started)
    last = result.metrics[-1]
    if last["return_mean"] is None:
        return f"{last['update']} updates (no evaluation)"
    return f"return {last['return_mean']:.1f} ± {last['return_std']:.1f} after {last['update']} updates"
