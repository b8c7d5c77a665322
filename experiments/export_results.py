"""Copy the small files of a sweep's finished cells into a results directory for git.

    python experiments/export_results.py ~/bail-study docs/results/paper_cpu

Copies ``sweep.json``, ``sweep.log``, ``batches/*.json`` and, for every finished training cell
(``policy.safetensors`` present; a ``d3rlpy-*`` run of ``bench/d3rlpy_offline.py`` has no policy
file and is finished once its ``metrics.csv``, written last, exists), ``config.json``,
``metrics.csv``, ``timings.csv``, ``envelope.json`` and the ``envelope.png`` of each batch's first
BAIL seed — never batches or checkpoints — then runs ``bail report`` on the copy, so that its
report is made from exactly the committed files, and writes ``wall_times.md``: each finished
cell's wall time (the last ``wall_time_s`` of its ``timings.csv``).
"""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

from bail.cli import Parser
from bail.errors import BailError
from bail.files import check_writable
from bail.report import report

SMALL = ("config.json", "metrics.csv", "timings.csv", "envelope.json")


def export(sweep: Path, dest: Path) -> int:
    """Copy the small files; returns the number of finished cells copied."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("sweep.json", "sweep.log"):
        if (sweep / name).is_file():
            shutil.copyfile(sweep / name, dest / name)
    (dest / "batches").mkdir(exist_ok=True)
    for info in sorted(sweep.glob("batches/*.json")):
        shutil.copyfile(info, dest / "batches" / info.name)
    cells = 0
    for run in sorted(p.parent for p in sweep.glob("runs/*/*/s*/metrics.csv")):
        if not (run / "policy.safetensors").is_file() and not run.parent.name.startswith("d3rlpy-"):
            continue
        target = dest / run.relative_to(sweep)
        target.mkdir(parents=True, exist_ok=True)
        for name in SMALL:
            if (run / name).is_file():
                shutil.copyfile(run / name, target / name)
        first_bail = run.parent.name == "bail" and run.name == min(p.name for p in run.parent.glob("s*"))
        if first_bail and (run / "envelope.png").is_file():
            shutil.copyfile(run / "envelope.png", target / "envelope.png")
        cells += 1
    return cells


def wall_times(dest: Path) -> Path:
    """Write ``dest/wall_times.md``: one row per finished cell, its wall time in seconds."""
    rows = ["| cell | wall time (s) |", "|---|---|"]
    for timings in sorted(dest.glob("runs/*/*/s*/timings.csv")):
        with open(timings, newline="") as f:
            last = list(csv.DictReader(f))[-1]
        rows.append(f"| {timings.parent.relative_to(dest / 'runs')} | {float(last['wall_time_s']):.0f} |")
    path = dest / "wall_times.md"
    path.write_text("# Wall time of each finished training cell\n\n" + "\n".join(rows) + "\n")
    return path


def main() -> None:
    ap = Parser(prog="export_results", description=__doc__.split("\n")[0])
    ap.add_argument("sweep", type=Path, help="the sweep directory (bail sweep --out)")
    ap.add_argument("dest", type=Path, help="the results directory to copy into")
    args = ap.parse_args()
    source = args.sweep.expanduser()
    if not (source / "runs").is_dir():
        ap.error(f"{args.sweep}: no runs/ folder (not a sweep directory)")
    try:
        check_writable(args.dest, directory=True)
        n = export(source, args.dest)
        written = [*report(args.dest), wall_times(args.dest)] if n else []
    except BailError as e:
        ap.error(str(e))
    print(f"copied {n} finished cells to {args.dest}; report: {len(written)} files")


if __name__ == "__main__":
    main()
