"""`bail report`: Table 1 and Figures 1–3 of the paper (§5) from a sweep directory.

Reads only small files — each run's ``config.json`` and ``metrics.csv`` and each batch's
``batches/<batch>.json`` — so the same report can be regenerated from a copy of a sweep without
its batches or checkpoints. A run counts once its metrics reach the configured number of updates;
its result is the return at the last evaluation.
"""

from __future__ import annotations

import contextlib
import csv
import json
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import bootstrap, trim_mean

from bail.algos.registry import algorithm, names
from bail.data.io import batch_header
from bail.envs import D4RL_REF_SCORES, normalized_score, reference_scores
from bail.errors import BailError, ConfigError
from bail.files import check_writable, write_text
from bail.plots import Curve, plot_curves, tile_images

TABLE1 = ("bcq", "bc", "bail")  # the paper's Table 1 columns after the final behaviour policy, BC added
FIGURES = (  # file, what the paper calls it, algorithms compared (drawn when at least two of them ran;
    # None: every column, always drawn)
    ("fig2_learning_curves.png", "Figure 2", ("bail", "bcq", "bc")),
    ("fig3_selection.png", "Figure 3: all selections keep 25 %", ("bail", "highest", "recent")),
    ("ablation_clipping.png", "Figure 5: clipping ablation", ("bail", "no-clip")),
    ("ablation_augmentation.png", "Figure 6: augmentation ablation", ("bail", "no-augment")),
    ("bail_td_vs_border.png", "Figure 4: BAIL-TD", ("bail", "bail-td")),
    ("learning_curves.png", None, None),  # every column of the report
)
# Figure legends of the paper's ablation variants; the algorithms' own are their registered labels
# and any other variant keeps its name (label).
ABLATIONS = {"no-clip": "BAIL, no clipping", "no-augment": "BAIL, no augmentation"}


def legend(name: str) -> str:
    """The legend of a variant or algorithm name."""
    if name in ABLATIONS:
        return ABLATIONS[name]
    return algorithm(name).label if name in names() else name


@dataclass
class Run:
    """One finished, evaluated training run of a sweep, as the report reads it."""

    batch: str
    algo: str  # the sweep's variant name
    seed: int
    env_id: str
    updates: np.ndarray  # (evaluations,)
    returns: np.ndarray  # (evaluations,) mean return of each evaluation
    path: Path  # its run directory


def normalised(run: Run) -> float | None:
    """The D4RL-normalised score of a run's last evaluation (:func:`bail.envs.normalized_score`),
    None for an environment without reference scores."""
    return normalized_score(run.env_id, float(run.returns[-1]))


def read_evaluations(run_dir: Path) -> tuple[dict, np.ndarray, np.ndarray]:
    """A run directory's ``config.json`` and the updates and mean returns of its evaluated rows
    of ``metrics.csv``; ConfigError for a directory that is not a readable run."""
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir}: no such directory")
    if not (run_dir / "config.json").exists():
        raise ConfigError(f"{run_dir}: not a run directory (no config.json); give a sweep directory, with its "
                          "runs/, or run directories of bail train")
    if not (run_dir / "metrics.csv").exists():
        raise ConfigError(f"{run_dir}: the run has no evaluation yet (no metrics.csv)")
    try:
        config = json.loads((run_dir / "config.json").read_text())
        with open(run_dir / "metrics.csv", newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get("return_mean")]
        return (config, np.array([int(r["update"]) for r in rows], np.int64),
                np.array([float(r["return_mean"]) for r in rows]))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{run_dir}: not a readable run directory ({type(e).__name__}: {e})") from None


def read_runs(exp: Path) -> list[Run]:
    """The finished, evaluated runs under ``exp/runs/<batch>/<algo>/s<seed>``, sorted."""
    runs = []
    for metrics in sorted(exp.glob("runs/*/*/s*/metrics.csv")):
        run_dir = metrics.parent
        config, updates, returns = read_evaluations(run_dir)
        try:
            if not len(updates) or updates[-1] < int(config["updates"]):
                continue
            runs.append(Run(run_dir.parent.parent.name, run_dir.parent.name, int(config["seed"]),
                            config["resolved_env_id"], updates, returns, run_dir))
        except (ValueError, KeyError, TypeError) as e:
            raise ConfigError(f"{run_dir}: unreadable run ({type(e).__name__}: {e})") from None
    return runs


def read_batches(exp: Path) -> dict[str, dict]:
    """Each batch's stored attributes (``batches/<batch>.json``), by batch name."""
    out = {}
    for path in sorted(exp.glob("batches/*.json")):
        try:
            out[path.stem] = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise ConfigError(f"{path}: unreadable ({e})") from None
    return out


def behaviour_stats(infos: list[dict]) -> tuple[float, float] | None:
    """Mean ± std of the final behaviour policy over batches: the mean of the batches' final-policy
    means and the std of all their final evaluations pooled (law of total variance)."""
    stats = [(i["final_policy_mean"], i["final_policy_std"]) for i in infos if "final_policy_mean" in i]
    if not stats:
        return None
    means, stds = np.array(stats).T
    return float(means.mean()), float(np.sqrt(np.mean(stds**2 + means**2) - means.mean() ** 2))


def _final(runs: list[Run]) -> tuple[float, float, int] | None:
    """Mean, std (ddof 0) and number of the runs' returns at their last evaluation."""
    if not runs:
        return None
    finals = np.array([r.returns[-1] for r in runs])
    return float(finals.mean()), float(finals.std()), len(finals)


def iqm_ci(finals: np.ndarray, confidence: float = 0.95, resamples: int = 2000) -> tuple[float, float, float]:
    """Interquartile mean of the final returns (the mean of the middle 50 %, scipy's
    ``trim_mean(x, 0.25)``; Agarwal et al. 2021) and its percentile-bootstrap confidence
    interval over runs, with a fixed generator so that a report regenerates identically.
    Returns (IQM, low, high); with one run (or equal ones) the interval is that value."""
    x = np.asarray(finals, np.float64)
    iqm = float(trim_mean(x, 0.25))
    if len(x) < 2 or np.ptp(x) == 0:
        return iqm, iqm, iqm
    res = bootstrap((x,), lambda a, axis: trim_mean(a, 0.25, axis=axis), method="percentile",
                    confidence_level=confidence, n_resamples=resamples, rng=np.random.default_rng(0))
    return iqm, float(res.confidence_interval.low), float(res.confidence_interval.high)


def improvement_probability(x_by_task: Sequence[np.ndarray], y_by_task: Sequence[np.ndarray],
                            confidence: float = 0.95, resamples: int = 2000) -> tuple[float, float, float]:
    """rliable's probability of improvement of X over Y (Agarwal et al. 2021;
    ``rliable.metrics.probability_of_improvement``): on each task, the probability that a run of X
    ends above a run of Y, ties counted half (the Mann–Whitney U statistic over n_x·n_y), averaged
    over the tasks; with a percentile interval from rliable's stratified bootstrap, which
    resamples each algorithm's runs within each task, with a fixed generator. Returns (P, low, high)."""
    xs, ys = [np.asarray(x, np.float64) for x in x_by_task], [np.asarray(y, np.float64) for y in y_by_task]
    # per task, wins[i, j]: 1 where run i of X ends above run j of Y, ½ on a tie
    wins = [(x[:, None] > y[None, :]) + 0.5 * (x[:, None] == y[None, :]) for x, y in zip(xs, ys)]
    rng = np.random.default_rng(0)
    # ix[t][r], iy[t][r]: the runs of task t that resample r draws; each resample draws every
    # task's runs of X, then every task's runs of Y, in rng.choice's order
    ix = [np.empty((resamples, len(x)), np.int64) for x in xs]
    iy = [np.empty((resamples, len(y)), np.int64) for y in ys]
    for r in range(resamples):
        for i, x in zip(ix, xs):
            i[r] = rng.integers(0, len(x), len(x))
        for i, y in zip(iy, ys):
            i[r] = rng.integers(0, len(y), len(y))
    per_task = np.array([w[a[:, :, None], b[:, None, :]].mean(axis=(1, 2)) for w, a, b in zip(wins, ix, iy)])
    boots = per_task.mean(axis=0)  # each resample's mean over the tasks
    low, high = np.percentile(boots, [50 * (1 - confidence), 50 * (1 + confidence)])
    return float(np.mean([w.mean() for w in wins])), float(low), float(high)


def second_half(updates: np.ndarray, returns: np.ndarray) -> tuple[float, float]:
    """The mean and std (ddof 0) of one run's evaluation returns over the second half of its
    training (the evaluations after half its updates). The mean is a steadier figure than the
    last evaluation alone; the std is how much the policy still swings once it has learned, the
    paper's "stable over training" (§5) as a number."""
    late = returns[updates > updates[-1] / 2]
    return float(np.mean(late)), float(np.std(late))


def steadiness(updates: np.ndarray, returns: np.ndarray) -> tuple[float, float, float]:
    """One run's (last evaluation, mean over the second half of training, drop from the best
    evaluation to the last): the figures that say how much the policy a user ends with, which is
    the last one, lost against the run's best."""
    return float(returns[-1]), second_half(updates, returns)[0], float(np.max(returns) - returns[-1])


def second_half_trend(updates: np.ndarray, returns: np.ndarray) -> tuple[float, float]:
    """How much one run's return still changes over the second half of its training, and the
    standard error of that: the least-squares line through its evaluations after half its
    updates, its slope times half the updates (0 with fewer than two evaluations there), and
    √(Σ residual² / (k − 2) / Σ (x − x̄)²) times the same (NaN with fewer than three: no scatter
    to estimate). Near 0 where the curve has flattened; positive where it still rises, negative
    where it falls, so a comparison at this budget can say whether it compares converged runs."""
    late = updates > updates[-1] / 2
    if late.sum() < 2:
        return 0.0, float("nan")
    x, y, half = updates[late].astype(np.float64), returns[late], updates[-1] / 2
    slope, intercept = np.polyfit(x, y, 1)
    if len(x) < 3:
        return float(slope * half), float("nan")
    residual = y - (slope * x + intercept)
    error = np.sqrt(residual @ residual / (len(x) - 2) / np.sum((x - x.mean()) ** 2))
    return float(slope * half), float(error * half)


def _over_runs(runs: list[Run], figure: Callable[[np.ndarray, np.ndarray], float]) -> tuple[float, float, int] | None:
    """Mean, std and number over runs of ``figure(updates, returns)``."""
    if not runs:
        return None
    values = np.array([figure(r.updates, r.returns) for r in runs])
    return float(values.mean()), float(values.std()), len(values)


def _cell(stat) -> str:
    return "—" if stat is None else f"{stat[0]:.1f} ± {stat[1]:.1f} ({stat[2]})"


def _iqm_cell(values: np.ndarray) -> str:
    """IQM [95 % interval] (number) of ``values``, or a dash for none."""
    if not len(values):
        return "—"
    iqm, low, high = iqm_ci(values)
    return f"{iqm:.1f} [{low:.1f}, {high:.1f}] ({len(values)})"


def _finals(runs: list[Run], batch: str, algo: str) -> np.ndarray:
    """The last evaluation's returns of ``algo``'s runs on ``batch``."""
    return np.array([r.returns[-1] for r in runs if r.batch == batch and r.algo == algo])


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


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
    return _write_report(runs, batches, spec.get("algos", []), spec.get("name", exp.name), out,
                         spec.get("baseline", "bail"))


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
    return _write_report(runs, batches, [], "runs", out)


def _behaviour_section(runs: list[Run], algos: list[str], batches: dict[str, dict], batch_names: list[str]) -> str:
    """Per batch with stored collection evaluations: how much the behaviour improved through the
    buffer (its noise-free evaluations over the first half of the collection against its final
    policy) and how far each method's mean final return ends above or below that final policy;
    empty when no batch has them."""
    rows = []
    for b in batch_names:
        info = batches.get(b, {})
        steps, returns = np.array(info.get("eval_steps", []), float), np.array(info.get("eval_returns", []), float)
        final = info.get("final_policy_mean")
        if not len(steps) or final is None:
            continue
        early = returns[steps <= steps[-1] / 2]
        cells = []
        for a in algos:
            finals = _finals(runs, b, a)
            cells.append("—" if not len(finals) or not final
                         else f"{100 * (finals.mean() - final) / abs(final):+.1f} %")
        rows.append([b, f"{early.mean():.1f}" if len(early) else "—", f"{final:.1f}", *cells])
    if not rows:
        return ""
    return ("\n## Against the behaviour policy\n\nThe behaviour agent's noise-free evaluations during collection: "
            "their mean over the first half of the collection and the final policy's (the last 10 %), then each "
            "method's mean final return relative to that final policy.\n\n"
            + _markdown(["Batch", "Behaviour, first half", "Final behaviour", *algos], rows))


def _normalised_section(runs: list[Run], algos: list[str], batch_names: list[str]) -> str:
    """The D4RL-normalised final scores per batch and over all batches, with their IQM; empty when
    no run's environment has reference scores."""
    def scores(group: list[Run]) -> np.ndarray:
        return np.array([v for v in map(normalised, group) if v is not None])

    def cell(group: list[Run]) -> str:
        x = scores(group)
        return _cell((float(x.mean()), float(x.std()), len(x))) if len(x) else "—"

    if not len(scores(runs)):
        return ""
    rows = [[b, *(cell([r for r in runs if r.batch == b and r.algo == a]) for a in algos)] for b in batch_names]
    rows.append(["all batches", *(cell([r for r in runs if r.algo == a]) for a in algos)])
    rows.append(["all batches, IQM [95 % CI]", *(_iqm_cell(scores([r for r in runs if r.algo == a])) for a in algos)])
    return ("\n## Normalised score\n\nThe last evaluation's D4RL-normalised score, 100·(R − random)/(expert − "
            "random), with D4RL's reference returns of the v2 tasks (approximate on v5; docs/design.md §4.9): "
            "mean ± std over runs and their number, then the IQM of all runs with its bootstrap interval.\n\n"
            + _markdown(["Batch", *algos], rows))


def _baseline_section(runs: list[Run], algos: list[str], batch_names: list[str], baseline: str) -> str:
    """Each other column against ``baseline`` over the batches both ran on: rliable's probability
    of improvement, the mean over batches of the relative difference of the mean final returns,
    and the worst batch's (the recommendation rule of docs/results/beyond: at least +10 % on
    average and no batch below −10 %); empty without the baseline column."""
    if baseline not in algos:
        return ""
    finals = {(b, a): _finals(runs, b, a) for b in batch_names for a in algos}
    rows = []
    for a in algos:
        tasks = [b for b in batch_names if len(finals[b, a]) and len(finals[b, baseline])]
        if a == baseline or not tasks:
            continue
        xs, ys = [finals[b, a] for b in tasks], [finals[b, baseline] for b in tasks]
        p, low, high = improvement_probability(xs, ys)
        rel = [100 * (x.mean() - y.mean()) / abs(y.mean()) if y.mean() else float("nan") for x, y in zip(xs, ys)]
        worst = int(np.nanargmin(rel)) if not np.all(np.isnan(rel)) else 0
        rows.append([a, f"{p:.2f} [{low:.2f}, {high:.2f}]", f"{np.nanmean(rel):+.1f} %",
                     f"{rel[worst]:+.1f} % ({tasks[worst]})", str(len(tasks))])
    if not rows:
        return ""
    return (f"\n## Against {baseline}\n\nOver the batches both ran on: the probability that a run of the method "
            f"ends above a run of {baseline} on the same batch, averaged over the batches (rliable's probability "
            "of improvement, with a 95 % stratified-bootstrap interval, 2 000 resamples); the relative difference "
            "of the mean final returns, averaged over the batches, and on the worst batch.\n\n"
            + _markdown(["Method", f"P(method > {baseline})", "mean difference", "worst batch", "batches"], rows))


def _write_report(runs: list[Run], batches: dict[str, dict], order: list[str], name: str, out: Path,
                  baseline: str = "bail") -> list[Path]:
    """Write the tables and figures of ``runs`` into ``out``; returns the files written."""
    algos = [a for a in order if any(r.algo == a for r in runs)]
    algos += sorted({r.algo for r in runs} - set(algos))
    envs = list(dict.fromkeys(r.env_id for r in runs))
    batch_names = list(dict.fromkeys(r.batch for r in runs))
    env_batches = {e: [b for b in batch_names if any(r.batch == b and r.env_id == e for r in runs)] for e in envs}
    count = {(b, a): sum(r.batch == b and r.algo == a for r in runs) for b in batch_names for a in algos}
    partial = set()  # (env, algo) whose runs weigh env's batches otherwise than the most runs a column has on each
    for e in envs:
        most = [max(count[b, a] for a in algos) for b in env_batches[e]]
        for a in algos:
            have = [count[b, a] for b in env_batches[e]]
            if any(i * sum(most) != m * sum(have) for i, m in zip(have, most)):
                partial.add((e, a))

    def pooled(env: str, algo: str, cell: str) -> str:
        """``cell`` of an environment-level table, marked † where ``algo``'s runs weigh the
        environment's batches otherwise than the most runs any column has on each (a batch, or some
        of its seeds, not run yet), so that its figure is not comparable with its neighbours'."""
        return f"{cell} †" if (env, algo) in partial else cell

    written = []

    # Table 1: per env, final behaviour policy, BCQ, BC, BAIL over batches and seeds.
    csv_rows, t1_rows, all_rows = [], [], []
    for env in envs:
        behaviour = behaviour_stats([batches[b] for b in env_batches[env] if b in batches])
        stats = {a: _final([r for r in runs if r.env_id == env and r.algo == a]) for a in algos}
        if behaviour is not None:
            csv_rows.append([env, "final behaviour policy", *behaviour, len(env_batches[env])])
        csv_rows += [[env, a, *s] for a, s in stats.items() if s is not None]
        bail, bcq = stats.get("bail"), stats.get("bcq")
        gain = "—" if bail is None or bcq is None or bcq[0] == 0 else f"{100 * (bail[0] - bcq[0]) / abs(bcq[0]):+.1f} %"
        t1_rows.append([env, _cell(behaviour and (*behaviour, len(env_batches[env]))),
                        *(pooled(env, a, _cell(stats.get(a))) for a in TABLE1), gain])
        all_rows.append([env, *(pooled(env, a, _cell(stats[a])) for a in algos)])
    per_batch = []
    for b in batch_names:
        info = batches.get(b, {})
        behaviour = behaviour_stats([info]) if info else None
        cells = [_cell(_final([r for r in runs if r.batch == b and r.algo == a])) for a in algos]
        per_batch.append([b, _cell(behaviour and (*behaviour, 1)), *cells])
    iqm_rows = [[env, *(pooled(env, a, _iqm_cell(np.array([r.returns[-1] for r in runs
                                                           if r.env_id == env and r.algo == a])))
                        for a in algos)]
                for env in envs]
    late_rows = [[[env, *(pooled(env, a, _cell(_over_runs([r for r in runs if r.env_id == env and r.algo == a],
                                                          figure)))
                   for a in algos)] for env in envs]
                 for figure in (lambda u, x: second_half(u, x)[0], lambda u, x: second_half(u, x)[1])]
    rise_rows = [[b, *(_cell(_over_runs([r for r in runs if r.batch == b and r.algo == a],
                                        lambda u, x: second_half_trend(u, x)[0]))
                        for a in algos)] for b in batch_names]
    md = (f"# Results: {name}\n\nReturn at the last evaluation, mean ± std (ddof 0) over batches and "
          "training seeds, with the number of runs in parentheses; the final behaviour policy is the "
          "mean ± std of its evaluations over the last 10 % of collection, with the number of "
          "batches. Generated by `bail report` from the run directories."
          + (" A cell marked † weighs its environment's batches otherwise than the most runs any column "
             "has on each (its method has not run every batch, or every seed of one, yet), so it is not "
             "comparable with its neighbours: set it beside them batch by batch, in the per-batch table."
             if partial else "")
          + "\n\n## Table 1\n\n"
          "The paper's Table 1 (final behaviour, BCQ, BAIL, BAIL's gain over BCQ) with BC added: its BCQ, "
          "BC and BAIL are the columns `bcq`, `bc` and `bail`; the next table has every column, "
          "variants included.\n\n"
          + _markdown(["Environment", "Final behaviour", "BCQ", "BC", "BAIL", "BAIL vs BCQ"], t1_rows)
          + "\n## All algorithms\n\n" + _markdown(["Environment", *algos], all_rows)
          + "\n## Interquartile mean\n\nIQM of the runs' final returns (the mean of the middle 50 %) "
          "with a 95 % percentile-bootstrap interval over runs (2 000 resamples), and the number of runs.\n\n"
          + _markdown(["Environment", *algos], iqm_rows)
          + "\n## Second half of training\n\nEach run's mean of its evaluation returns over the second half "
          "of training (the evaluations after half its updates), a steadier figure than the last evaluation; "
          "mean ± std over runs, and the number of runs.\n\n"
          + _markdown(["Environment", *algos], late_rows[0])
          + "\n## Stability over training\n\nEach run's std of its evaluation returns over the second half "
          "of training; mean ± std over runs, and the number of runs.\n\n"
          + _markdown(["Environment", *algos], late_rows[1])
          + "\n## Trend at the end of training\n\nHow much each run's return still changes over the second "
          "half of training: the least-squares line through its evaluations there, its rise from the half "
          "to the last update. Near 0 where the curve has flattened, positive where it still rises, "
          "negative where it falls; mean ± std over runs, and the number of runs.\n\n"
          + _markdown(["Batch", *algos], rise_rows)
          + "\n## Per batch\n\n" + _markdown(["Batch", "Final behaviour", *algos], per_batch)
          + _behaviour_section(runs, algos, batches, batch_names) + _normalised_section(runs, algos, batch_names)
          + _baseline_section(runs, algos, batch_names, baseline))
    write_text(out / "table1.md", md)
    buf = ["env,algorithm,mean,std,n"] + [",".join(str(v) for v in row) for row in csv_rows]
    write_text(out / "table1.csv", "\n".join(buf) + "\n")
    written += [out / "table1.md", out / "table1.csv"]

    # Figures 2–3 and the ablations: learning curves per batch, mean ± std over seeds.
    final_behaviour = {b: behaviour_stats([batches[b]]) if b in batches else None for b in batch_names}
    for name, paper_figure, compared in FIGURES:
        present = [a for a in compared or algos if any(r.algo == a for r in runs)]
        if not present or (compared is not None and len(present) < 2):
            continue
        panels = {}
        for b in batch_names:
            curves = {}
            for a in present:
                group = [r for r in runs if r.batch == b and r.algo == a]
                n = min((len(r.returns) for r in group), default=0)
                if n:
                    y = np.stack([r.returns[:n] for r in group])
                    # the every-method figure names its curves as the tables name their columns
                    label = f"{legend(a) if compared else a} ({len(group)} seed{'s' if len(group) > 1 else ''})"
                    curves[label] = (group[0].updates[:n], y.mean(0), y.std(0), present.index(a))
            if curves:
                panels[b] = curves
        title = (f"{' vs '.join(legend(a) for a in present)} (paper {paper_figure}); mean ± std over seeds"
                 if paper_figure else "Every method's learning curves; mean ± std over seeds")
        plot_curves(panels, final_behaviour, out / name, title)
        written.append(out / name)

    # Figure 1: the upper envelope of each batch, from its first BAIL run, and all of them tiled.
    envelopes = {}
    for b in batch_names:
        group = sorted((r for r in runs if r.batch == b and r.algo == "bail"), key=lambda r: r.seed)
        src = group[0].path / "envelope.png" if group else None
        if src is not None and src.is_file():
            shutil.copyfile(src, out / f"envelope_{b}.png")
            written.append(out / f"envelope_{b}.png")
            envelopes[b] = src
    if len(envelopes) > 1:
        tile_images(envelopes, out / "fig1_envelopes.png",
                    "Upper envelopes with their clipping values (paper Figure 1), each batch's first BAIL seed")
        written.append(out / "fig1_envelopes.png")
    return written


# config.json keys that differ between the seeds of one setting, or between machines
UNGROUPED = ("seed", "evaluation_seed", "bail_version", "versions")
# config.json keys that say which batch a run is on: its panel, or its report row, not its label
BATCH_KEYS = ("dataset", "resolved_dataset", "env_id", "resolved_env_id")


def _flat(table: dict, prefix: str = "") -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = json.dumps(value)
    return out


def setting_labels(runs: Sequence[tuple[Path, dict]], name: Callable[[str], str] = str) -> list[str]:
    """A label for each (run directory, config.json) of ``runs``: ``name`` of its algorithm,
    followed, where runs of that algorithm differ in other settings, by the settings that
    differ (``bail (selection.fraction 0.1)``). Runs of one batch that share a label differ
    in their seed alone, so they are drawn or tabled together; two of them with the same seed
    raise ConfigError naming both."""
    flat = [_flat({k: v for k, v in c.items() if k not in UNGROUPED + BATCH_KEYS}) for _, c in runs]
    labels = []
    for i, (_, config) in enumerate(runs):
        peers = [j for j, (_, c) in enumerate(runs) if c.get("algo") == config.get("algo")]
        paths = sorted({p for j in peers for p in flat[j]})
        differ = [p for p in paths if p != "algo" and len({flat[j].get(p) for j in peers}) > 1]
        shown = ", ".join(f"{p} {flat[i].get(p, '—')}" for p in differ)
        labels.append(name(str(config.get("algo"))) + (f" ({shown})" if shown else ""))
    seen: dict[tuple, Path] = {}
    for (d, config), label in zip(runs, labels):
        key = (label, config.get("seed"), *(json.dumps(config.get(k)) for k in BATCH_KEYS))
        if key in seen:
            raise ConfigError(f"{seen[key]} and {d}: the same settings and seed {config.get('seed')}; give each "
                              "run once")
        seen[key] = d
    return labels


def plot_runs(run_dirs: list[str | Path], path: str | Path, normalised: bool = False) -> Path:
    """``bail plot``: the learning curves of run directories, one panel per batch and a curve, in
    a colour of its own, per setting: runs that differ only in their seed are drawn together as
    their mean ± std over seeds, each curve named by :func:`setting_labels` (a lone run also by
    its directory). ``normalised`` draws D4RL-normalised scores. Returns the PNG's path; raises
    ConfigError for a directory that is not a run or has no evaluation yet, for a seed given twice,
    and with ``normalised`` for an environment without reference scores."""
    read = []
    for d in map(Path, run_dirs):
        config, updates, returns = read_evaluations(d)
        if not isinstance(config, dict) or "algo" not in config:
            raise ConfigError(f"{d}: not a readable run directory (config.json names no algo)")
        if not len(updates):
            raise ConfigError(f"{d}: no evaluated updates to plot yet")
        if normalised:
            env_id = config.get("resolved_env_id")
            if reference_scores(env_id) is None:
                raise ConfigError(f"{d}: --normalised needs D4RL's reference scores, which "
                                  f"{env_id or 'a run without an environment'} does not have (they exist for "
                                  f"{', '.join(D4RL_REF_SCORES)})")
            returns = np.array([normalized_score(env_id, float(r)) for r in returns])
        read.append((d, config, updates, returns))
    groups: dict[tuple[str, str], list[tuple[Path, dict, np.ndarray, np.ndarray]]] = {}
    for run, label in zip(read, setting_labels([(d, c) for d, c, *_ in read], legend)):
        dataset = Path(str(run[1].get("resolved_dataset") or "batch")).stem
        groups.setdefault((f"{dataset} ({run[1].get('resolved_env_id') or 'no env'})", label), []).append(run)
    panels: dict[str, dict[str, Curve]] = {}
    colours: dict[str, int] = {}
    for (batch, label), group in groups.items():
        d, _, updates, _ = group[0]
        n = min(len(g[3]) for g in group)
        y = np.stack([g[3][:n] for g in group])
        name = f"{label} ({len(group)} seeds)" if len(group) > 1 else f"{label}: {d}"
        panels.setdefault(batch, {})[name] = (updates[:n], y.mean(0), y.std(0), colours.setdefault(label, len(colours)))
    path = Path(path)
    together = any(len(g) > 1 for g in groups.values())
    what = "normalised score" if normalised else "return"
    plot_curves(panels, {}, path, f"Learning curves: {what} at each evaluation"
                + (" (mean ± std over seeds)" if together else ""), ylabel=what)
    return path

