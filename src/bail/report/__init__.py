"""`bail report`: Table 1 and Figures 1–3 of the paper (§5) from a sweep directory.

Reads only small files — each run's ``config.json`` and ``metrics.csv`` and each batch's
``batches/<batch>.json`` — so the same report can be regenerated from a copy of a sweep without
its batches or checkpoints. A run counts once its metrics reach the configured number of updates;
its result is the return at the last evaluation. The runs are read by ``runs``, the statistics
are ``stats``', the tables ``tables``' and the figures ``figures``'.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Sequence
from pathlib import Path

from bail.algos.registry import paper
from bail.data.io import batch_header
from bail.errors import BailError, ConfigError
from bail.files import check_writable, write_text
from bail.report.figures import envelopes, learning_curves, legend, plot_runs
from bail.report.runs import Run, normalised, read_batches, read_evaluations, read_runs, setting_labels
from bail.report.stats import (
    behaviour_stats,
    improvement_probability,
    iqm_ci,
    relative_difference,
    second_half,
    second_half_trend,
    steadiness,
)
from bail.report.tables import layout, table1_csv, table1_md

__all__ = ["Run", "behaviour_stats", "improvement_probability", "iqm_ci", "legend", "normalised", "plot_runs",
           "read_batches", "read_evaluations", "read_runs", "relative_difference", "report", "report_runs",
           "second_half", "second_half_trend", "setting_labels", "steadiness", "write_report"]


def report(exp: str | Path, out: str | Path | None = None) -> list[Path]:
    """Write Table 1 (Markdown and CSV), the learning-curve figures and the envelope plots of
    sweep directory ``exp`` into ``out`` (default ``exp/report``); returns the files written."""
    exp = Path(exp)
    if not exp.is_dir():
        raise ConfigError(f"{exp}: not a directory")
    out = Path(out) if out else exp / "report"
    check_writable(out, directory=True)
    runs, batches = read_runs(exp), read_batches(exp)
    if not runs:
        raise ConfigError(f"{exp}: no finished runs under {exp / 'runs'} yet (bail sweep --status lists the cells)")
    try:
        spec = json.loads((exp / "sweep.json").read_text())
    except (OSError, ValueError):
        spec = {}
    return write_report(runs, batches, spec.get("algos", []), spec.get("name", exp.name), out, spec.get("baseline"))


def report_runs(run_dirs: Sequence[str | Path], out: str | Path) -> list[Path]:
    """:func:`report`'s tables and figures for run directories that are not a sweep's: each run's
    batch is its dataset's file name, its column its algorithm and the settings in which it differs
    from other runs of that algorithm (:func:`setting_labels`), and its batch's final behaviour
    policy what the batch file records, where it can be read; unfinished runs are refused."""
    out = Path(out)
    check_writable(out, directory=True)
    read = []
    for d in map(Path, run_dirs):
        config, updates, returns = read_evaluations(d)
        if not isinstance(config, dict) or "algo" not in config:
            raise ConfigError(f"{d}: not a readable run directory (config.json names no algo)")
        if not len(updates) or updates[-1] < int(config.get("updates", 0)):
            raise ConfigError(f"{d}: the run has not finished its evaluations (finish it with bail train --resume)")
        read.append((d, config, updates, returns))
    runs, batches = [], {}
    for (d, config, updates, returns), label in zip(read, setting_labels([(d, c) for d, c, *_ in read])):
        dataset = config.get("resolved_dataset")
        batch = Path(str(dataset or "batch")).stem
        readable = isinstance(dataset, str) and (dataset.startswith("minari:") or Path(dataset).is_file())
        if readable and batch not in batches:
            with contextlib.suppress(BailError):  # the batch's own record of its behaviour, where it can be read
                batches[batch] = batch_header(str(dataset))[0]
        env_id = config.get("resolved_env_id") or "no env"
        runs.append(Run(batch, label, int(config.get("seed", 0)), env_id, updates, returns, d))
    return write_report(runs, batches, [], "runs", out)


def write_report(runs: list[Run], batches: dict[str, dict], order: list[str], name: str, out: Path,
                 baseline: str | None = None) -> list[Path]:
    """Write the tables and figures of ``runs`` into ``out`` (``baseline``: the column the others
    are compared with, default ``Paper.baseline``); returns the files written."""
    lay = layout(runs, batches, order)
    write_text(out / "table1.md", table1_md(lay, name, paper().baseline if baseline is None else baseline))
    write_text(out / "table1.csv", table1_csv(lay))
    return [out / "table1.md", out / "table1.csv", *learning_curves(lay, out), *envelopes(lay, out)]
