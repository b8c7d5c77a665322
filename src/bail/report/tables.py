"""The tables of ``bail report``: ``table1.md``, one function per section, and ``table1.csv``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bail.algos.registry import algorithm, paper
from bail.report.runs import Run, normalised
from bail.report.stats import behaviour_stats, improvement_probability, iqm_ci, second_half, second_half_trend


@dataclass
class Layout:
    """A report's runs as its tables group them: the columns (``algos``: the given order, then
    the others sorted), the environments and batches in the order they appear, and the
    (environment, column) pairs whose runs weigh the environment's batches otherwise than the
    most runs any column has on each (``partial``)."""

    runs: list[Run]
    batches: dict[str, dict]
    algos: list[str]
    envs: list[str] = field(init=False)
    batch_names: list[str] = field(init=False)
    env_batches: dict[str, list[str]] = field(init=False)
    partial: set[tuple[str, str]] = field(init=False)

    def __post_init__(self) -> None:
        runs = self.runs
        self.envs = list(dict.fromkeys(r.env_id for r in runs))
        self.batch_names = list(dict.fromkeys(r.batch for r in runs))
        self.env_batches = {e: [b for b in self.batch_names if any(r.batch == b and r.env_id == e for r in runs)]
                            for e in self.envs}
        count = {(b, a): sum(r.batch == b and r.algo == a for r in runs) for b in self.batch_names for a in self.algos}
        self.partial = set()
        for e in self.envs:
            most = [max(count[b, a] for a in self.algos) for b in self.env_batches[e]]
            for a in self.algos:
                have = [count[b, a] for b in self.env_batches[e]]
                if any(i * sum(most) != m * sum(have) for i, m in zip(have, most)):
                    self.partial.add((e, a))

    def of_env(self, env: str, algo: str) -> list[Run]:
        """The runs of column ``algo`` in environment ``env``."""
        return [r for r in self.runs if r.env_id == env and r.algo == algo]

    def of_batch(self, batch: str, algo: str) -> list[Run]:
        """The runs of column ``algo`` on ``batch``."""
        return [r for r in self.runs if r.batch == batch and r.algo == algo]

    def pooled(self, env: str, algo: str, cell: str) -> str:
        """``cell`` of an environment-level table, marked † where ``algo``'s runs weigh the
        environment's batches otherwise than the most runs any column has on each (a batch, or
        some of its seeds, not run yet), so that its figure is not comparable with its neighbours'."""
        return f"{cell} †" if (env, algo) in self.partial else cell


def layout(runs: list[Run], batches: dict[str, dict], order: list[str]) -> Layout:
    """The report's :class:`Layout`: the columns of ``order`` that ran, then the others sorted."""
    algos = [a for a in order if any(r.algo == a for r in runs)]
    return Layout(runs, batches, algos + sorted({r.algo for r in runs} - set(algos)))


def final(runs: list[Run]) -> tuple[float, float, int] | None:
    """Mean, std (ddof 0) and number of the runs' returns at their last evaluation."""
    if not runs:
        return None
    finals = np.array([r.returns[-1] for r in runs])
    return float(finals.mean()), float(finals.std()), len(finals)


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


def table1_md(lay: Layout, name: str, baseline: str) -> str:
    """The whole of table1.md."""
    return (_intro(lay, name) + _table1_section(lay) + _per_env_sections(lay) + _trend_section(lay)
            + _per_batch_section(lay) + _behaviour_section(lay) + _normalised_section(lay)
            + _baseline_section(lay, baseline))


def _intro(lay: Layout, name: str) -> str:
    return (f"# Results: {name}\n\nReturn at the last evaluation, mean ± std (ddof 0) over batches and "
            "training seeds, with the number of runs in parentheses; the final behaviour policy is the "
            "mean ± std of its evaluations over the last 10 % of collection, with the number of "
            "batches. Generated by `bail report` from the run directories."
            + (" A cell marked † weighs its environment's batches otherwise than the most runs any column "
               "has on each (its method has not run every batch, or every seed of one, yet), so it is not "
               "comparable with its neighbours: set it beside them batch by batch, in the per-batch table."
               if lay.partial else ""))


def _table1_rows(lay: Layout) -> list[list[str]]:
    """Table 1's rows: per environment, the final behaviour policy, the paper's columns, the gain."""
    layout_of = paper()
    ours, against = layout_of.gain
    rows = []
    for env in lay.envs:
        behaviour = behaviour_stats([lay.batches[b] for b in lay.env_batches[env] if b in lay.batches])
        stats = {a: final(lay.of_env(env, a)) for a in lay.algos}
        x, y = stats.get(ours), stats.get(against)
        gain = "—" if x is None or y is None or y[0] == 0 else f"{100 * (x[0] - y[0]) / abs(y[0]):+.1f} %"
        rows.append([env, _cell(behaviour and (*behaviour, len(lay.env_batches[env]))),
                     *(lay.pooled(env, a, _cell(stats.get(a))) for a in layout_of.table1), gain])
    return rows


def _table1_section(lay: Layout) -> str:
    layout_of = paper()
    labels = [algorithm(a).label for a in layout_of.table1]
    ours, against = (algorithm(a).label for a in layout_of.gain)
    return ("\n\n## Table 1\n\n"
            "The paper's Table 1 (final behaviour, BCQ, BAIL, BAIL's gain over BCQ) with BC added: its BCQ, "
            "BC and BAIL are the columns `bcq`, `bc` and `bail`; the next table has every column, "
            "variants included.\n\n"
            + _markdown(["Environment", "Final behaviour", *labels, f"{ours} vs {against}"], _table1_rows(lay)))


def _per_env_sections(lay: Layout) -> str:
    """Every column per environment: the last evaluation, its IQM, the second half's mean and std."""
    algos = lay.algos
    all_rows = [[env, *(lay.pooled(env, a, _cell(final(lay.of_env(env, a)))) for a in algos)] for env in lay.envs]
    iqm_rows = [[env, *(lay.pooled(env, a, _iqm_cell(np.array([r.returns[-1] for r in lay.of_env(env, a)])))
                        for a in algos)] for env in lay.envs]
    late_rows = [[[env, *(lay.pooled(env, a, _cell(_over_runs(lay.of_env(env, a), figure))) for a in algos)]
                  for env in lay.envs]
                 for figure in (lambda u, x: second_half(u, x)[0], lambda u, x: second_half(u, x)[1])]
    return ("\n## All algorithms\n\n" + _markdown(["Environment", *algos], all_rows)
            + "\n## Interquartile mean\n\nIQM of the runs' final returns (the mean of the middle 50 %) "
            "with a 95 % percentile-bootstrap interval over runs (2 000 resamples), and the number of runs.\n\n"
            + _markdown(["Environment", *algos], iqm_rows)
            + "\n## Second half of training\n\nEach run's mean of its evaluation returns over the second half "
            "of training (the evaluations after half its updates), a steadier figure than the last evaluation; "
            "mean ± std over runs, and the number of runs.\n\n"
            + _markdown(["Environment", *algos], late_rows[0])
            + "\n## Stability over training\n\nEach run's std of its evaluation returns over the second half "
            "of training; mean ± std over runs, and the number of runs.\n\n"
            + _markdown(["Environment", *algos], late_rows[1]))


def _trend_section(lay: Layout) -> str:
    rise_rows = [[b, *(_cell(_over_runs(lay.of_batch(b, a), lambda u, x: second_half_trend(u, x)[0]))
                       for a in lay.algos)] for b in lay.batch_names]
    return ("\n## Trend at the end of training\n\nHow much each run's return still changes over the second "
            "half of training: the least-squares line through its evaluations there, its rise from the half "
            "to the last update. Near 0 where the curve has flattened, positive where it still rises, "
            "negative where it falls; mean ± std over runs, and the number of runs.\n\n"
            + _markdown(["Batch", *lay.algos], rise_rows))


def _per_batch_section(lay: Layout) -> str:
    rows = []
    for b in lay.batch_names:
        info = lay.batches.get(b, {})
        behaviour = behaviour_stats([info]) if info else None
        rows.append([b, _cell(behaviour and (*behaviour, 1)), *(_cell(final(lay.of_batch(b, a))) for a in lay.algos)])
    return "\n## Per batch\n\n" + _markdown(["Batch", "Final behaviour", *lay.algos], rows)


def _behaviour_section(lay: Layout) -> str:
    """Per batch with stored collection evaluations: how much the behaviour improved through the
    buffer (its noise-free evaluations over the first half of the collection against its final
    policy) and how far each method's mean final return ends above or below that final policy;
    empty when no batch has them."""
    rows = []
    for b in lay.batch_names:
        info = lay.batches.get(b, {})
        steps, returns = np.array(info.get("eval_steps", []), float), np.array(info.get("eval_returns", []), float)
        behaviour = info.get("final_policy_mean")
        if not len(steps) or behaviour is None:
            continue
        early = returns[steps <= steps[-1] / 2]
        cells = []
        for a in lay.algos:
            finals = _finals(lay.runs, b, a)
            cells.append("—" if not len(finals) or not behaviour
                         else f"{100 * (finals.mean() - behaviour) / abs(behaviour):+.1f} %")
        rows.append([b, f"{early.mean():.1f}" if len(early) else "—", f"{behaviour:.1f}", *cells])
    if not rows:
        return ""
    return ("\n## Against the behaviour policy\n\nThe behaviour agent's noise-free evaluations during collection: "
            "their mean over the first half of the collection and the final policy's (the last 10 %), then each "
            "method's mean final return relative to that final policy.\n\n"
            + _markdown(["Batch", "Behaviour, first half", "Final behaviour", *lay.algos], rows))


def _normalised_section(lay: Layout) -> str:
    """The D4RL-normalised final scores per batch and over all batches, with their IQM; empty when
    no run's environment has reference scores."""
    def scores(group: list[Run]) -> np.ndarray:
        return np.array([v for v in map(normalised, group) if v is not None])

    def cell(group: list[Run]) -> str:
        x = scores(group)
        return _cell((float(x.mean()), float(x.std()), len(x))) if len(x) else "—"

    if not len(scores(lay.runs)):
        return ""
    algos = lay.algos
    rows = [[b, *(cell(lay.of_batch(b, a)) for a in algos)] for b in lay.batch_names]
    rows.append(["all batches", *(cell([r for r in lay.runs if r.algo == a]) for a in algos)])
    rows.append(["all batches, IQM [95 % CI]", *(_iqm_cell(scores([r for r in lay.runs if r.algo == a]))
                                                 for a in algos)])
    return ("\n## Normalised score\n\nThe last evaluation's D4RL-normalised score, 100·(R − random)/(expert − "
            "random), with D4RL's reference returns of the v2 tasks (approximate on v5; docs/design.md §4.9): "
            "mean ± std over runs and their number, then the IQM of all runs with its bootstrap interval.\n\n"
            + _markdown(["Batch", *algos], rows))


def _baseline_section(lay: Layout, baseline: str) -> str:
    """Each other column against ``baseline`` over the batches both ran on: rliable's probability
    of improvement, the mean over batches of the relative difference of the mean final returns,
    and the worst batch's (the recommendation rule of docs/results/beyond: at least +10 % on
    average and no batch below −10 %); empty without the baseline column."""
    if baseline not in lay.algos:
        return ""
    finals = {(b, a): _finals(lay.runs, b, a) for b in lay.batch_names for a in lay.algos}
    rows = []
    for a in lay.algos:
        tasks = [b for b in lay.batch_names if len(finals[b, a]) and len(finals[b, baseline])]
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


def table1_csv(lay: Layout) -> str:
    """table1.csv: per environment, the final behaviour policy and every column's mean, std and runs."""
    rows = []
    for env in lay.envs:
        behaviour = behaviour_stats([lay.batches[b] for b in lay.env_batches[env] if b in lay.batches])
        if behaviour is not None:
            rows.append([env, "final behaviour policy", *behaviour, len(lay.env_batches[env])])
        rows += [[env, a, *s] for a in lay.algos if (s := final(lay.of_env(env, a))) is not None]
    return "\n".join(["env,algorithm,mean,std,n"] + [",".join(str(v) for v in row) for row in rows]) + "\n"
