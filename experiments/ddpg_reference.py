"""bail's DDPG collection beside the code that made the BAIL paper's batches: a table and the curves.

    python experiments/ddpg_reference.py DIR [--out DIR]

``DIR`` holds, per task and seed, ``reference-<env>-s<seed>.json`` (bench/reference_ddpg.py) and
``bail-<env>-s<seed>.json`` (a batch's attributes as JSON, or the batch file
``bail-<env>-s<seed>.h5`` itself, whose attributes are read), and ``bail-torch-...``
for bail's collections with ``--ddpg-output-init torch``. Writes ``table.md`` (each
run's final-policy figure, the mean of the evaluations over the last 10 % of the steps, and the
mean over all its evaluations, the area under its curve) and ``curves.png`` (one panel per task,
each run's evaluations against the steps) into ``--out`` (default ``DIR``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from bail.cli import Parser
from bail.data.io import batch_header
from bail.errors import BailError
from bail.files import write_text

STYLE = {"bail": ("-", "bail"), "bail-torch": (":", "bail, --ddpg-output-init torch"),
         "reference": ("--", "authors' code")}
FIELDS = ("eval_steps", "eval_returns", "final_policy_mean", "final_policy_std")  # what a run file must hold
NAME = re.compile(r"^(reference|bail-torch|bail)-(.+)-s(\d+)\.(json|h5)$")


def read_runs(folder: Path) -> dict[tuple[str, str, int], dict]:
    """(code, env id, seed) → the run's attributes, for every run file in ``folder`` (a batch's
    JSON before the batch itself)."""
    runs: dict[tuple[str, str, int], dict] = {}
    for path in sorted(folder.iterdir(), key=lambda p: (p.suffix != ".json", p.name)):
        match = NAME.match(path.name)
        if not match:
            continue
        code, env_id, seed, suffix = match.group(1), match.group(2), int(match.group(3)), match.group(4)
        if (code, env_id, seed) in runs:
            continue
        attrs = json.loads(path.read_text()) if suffix == "json" else batch_header(path)[0]
        missing = [k for k in FIELDS if k not in attrs]
        if missing:
            raise KeyError(f"{path.name} has no {', '.join(missing)}")
        runs[code, env_id, seed] = attrs
    return runs


def table(runs: dict[tuple[str, str, int], dict]) -> str:
    """The Markdown table: per task and seed, each code's final-policy figure and its mean over
    every evaluation."""
    lines = ["| task | seed | code | final policy (last 10 %) | mean of all evaluations | evaluations |",
             "|---|---|---|---|---|---|"]
    for (code, env_id, seed), a in sorted(runs.items(), key=lambda kv: (kv[0][1], kv[0][2], kv[0][0])):
        returns = np.asarray(a["eval_returns"], float)
        lines.append(f"| {env_id} | {seed} | {code} | {a['final_policy_mean']:.1f} ± {a['final_policy_std']:.1f} "
                     f"| {returns.mean():.1f} | {len(returns)} |")
    return "\n".join(lines) + "\n"


def plot(runs: dict[tuple[str, str, int], dict], path: Path) -> None:
    """One panel per task: every run's evaluations against the steps, a line style per code (STYLE)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({env for _, env, _ in runs})
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for (code, env_id, seed), a in sorted(runs.items()):
            if env_id == env:
                ax.plot(np.asarray(a["eval_steps"]) / 1000, a["eval_returns"], STYLE[code][0], color=f"C{seed}",
                        label=f"{STYLE[code][1]}, seed {seed}")
        ax.set(title=f"DDPG, σ 0.5: {env}", xlabel="steps (thousands)", ylabel="return (10 episodes)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)


def main() -> None:
    ap = Parser(prog="ddpg_reference", description=__doc__.split("\n")[0])
    ap.add_argument("runs", type=Path, help="the folder of run files")
    ap.add_argument("--out", type=Path, help="output folder (default: the runs' folder)")
    args = ap.parse_args()
    if not args.runs.is_dir():
        ap.error(f"{args.runs}: no such folder")
    try:
        runs = read_runs(args.runs)
    except (BailError, OSError, ValueError, KeyError) as e:
        ap.error(f"{args.runs}: unreadable run file ({e})")
    if not runs:
        ap.error(f"{args.runs}: no reference-*.json or bail-*.json/.h5 run files")
    out = args.out or args.runs
    write_text(out / "table.md", table(runs))
    plot(runs, out / "curves.png")
    print(table(runs), end="")
    print(f"wrote {out / 'table.md'} and {out / 'curves.png'}")


if __name__ == "__main__":
    main()
