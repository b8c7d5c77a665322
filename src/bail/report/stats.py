"""The statistics of ``bail report``: behaviour policy, IQM with its bootstrap interval, rliable's
probability of improvement, the relative difference of two methods over batches with its
bootstrap interval, and the second half of training."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.stats import bootstrap, trim_mean


def behaviour_stats(infos: list[dict]) -> tuple[float, float] | None:
    """Mean ± std of the final behaviour policy over batches: the mean of the batches' final-policy
    means and the std of all their final evaluations pooled (law of total variance)."""
    stats = [(i["final_policy_mean"], i["final_policy_std"]) for i in infos if "final_policy_mean" in i]
    if not stats:
        return None
    means, stds = np.array(stats).T
    return float(means.mean()), float(np.sqrt(np.mean(stds**2 + means**2) - means.mean() ** 2))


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


def relative_difference(x_by_batch: Sequence[np.ndarray], y_by_batch: Sequence[np.ndarray],
                        confidence: float = 0.95, resamples: int = 2000) -> tuple[float, float, float]:
    """The mean over batches of X's relative difference from Y, (x̄ − ȳ) / |ȳ| with x̄ and ȳ the
    means of their runs on the batch, and its percentile-bootstrap interval over batches and
    seeds: each resample draws the batches with replacement, then on each drawn batch X's runs
    and Y's runs with replacement, with a fixed generator. Returns (difference, low, high)."""
    xs, ys = [np.asarray(x, np.float64) for x in x_by_batch], [np.asarray(y, np.float64) for y in y_by_batch]
    point = float(np.mean([(x.mean() - y.mean()) / abs(y.mean()) for x, y in zip(xs, ys)]))
    rng, boots = np.random.default_rng(0), np.empty(resamples)
    for r in range(resamples):
        drawn = []
        for t in rng.integers(0, len(xs), len(xs)):
            x, y = xs[t][rng.integers(0, len(xs[t]), len(xs[t]))], ys[t][rng.integers(0, len(ys[t]), len(ys[t]))]
            drawn.append((x.mean() - y.mean()) / abs(y.mean()))
        boots[r] = np.mean(drawn)
    low, high = np.percentile(boots, [50 * (1 - confidence), 50 * (1 + confidence)])
    return point, float(low), float(high)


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
