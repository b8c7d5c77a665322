"""`bail report`'s normalised scores and its comparison with a baseline column, and `bail plot`'s
panels, on run directories written by hand (no training): the expectations are computed here."""

import json

import matplotlib.pyplot as plt
import numpy as np
import pytest
from scipy.stats import mannwhitneyu

import bail.report.figures
from bail.cli import main
from bail.errors import ConfigError
from bail.plots import plot_curves
from bail.report import improvement_probability, plot_runs, relative_difference, report

HOPPER = (-20.272305, 3234.3)  # D4RL's random and expert returns of Hopper


def write_run(d, algo, seed, returns, env="Hopper-v5", dataset="b.h5", updates_per_eval=10):
    d.mkdir(parents=True)
    n = len(returns)
    d.joinpath("config.json").write_text(json.dumps({
        "algo": algo, "seed": seed, "updates": n * updates_per_eval, "resolved_env_id": env,
        "resolved_dataset": dataset, "evaluation_seed": 10000 * (seed + 1), "versions": {"jax": str(seed)}}))
    rows = [f"{(i + 1) * updates_per_eval},{r},0.0" for i, r in enumerate(returns)]
    d.joinpath("metrics.csv").write_text("update,return_mean,return_std\n" + "\n".join(rows) + "\n")
    return d


def test_probability_of_improvement_by_hand_and_against_mann_whitney():
    # task 1: x = (3, 5), y = (1, 5): pairs 3>1, 3<5, 5>1, 5=5 → (1 + 0 + 1 + 0.5) / 4 = 0.625
    # task 2: x = (0,), y = (2, 4): both below → 0;  the average over the tasks: 0.3125
    p, low, high = improvement_probability([np.array([3.0, 5.0]), np.array([0.0])],
                                           [np.array([1.0, 5.0]), np.array([2.0, 4.0])])
    assert p == pytest.approx(0.3125) and 0.0 <= low <= p <= high <= 1.0
    rng = np.random.default_rng(1)
    xs, ys = [rng.normal(size=5) for _ in range(3)], [rng.normal(0.5, size=4) for _ in range(3)]
    reference = np.mean([mannwhitneyu(x, y, alternative="greater").statistic / 20 for x, y in zip(xs, ys)])
    assert improvement_probability(xs, ys)[0] == pytest.approx(reference)
    assert improvement_probability(xs, xs)[0] == pytest.approx(0.5)


def test_relative_difference_and_its_interval_by_hand():
    # one batch, Y's seeds 100 and 100, X's 90 and 130: x̄ = 110 → +10 %; a resample of X's seeds
    # has the mean 90, 110 or 130 (each pair drawn with probability 1/4, 1/2, 1/4), so the 2.5 and
    # 97.5 percentiles of 2 000 resamples are the extremes, −10 % and +30 %
    d, low, high = relative_difference([np.array([90.0, 130.0])], [np.array([100.0, 100.0])])
    assert (d, low, high) == pytest.approx((0.10, -0.10, 0.30))
    # two batches of one seed each, +20 % and −10 %: the mean +5 %; resampling the batches draws
    # both twice with probability 1/4 each, so the interval runs from −10 % to +20 %
    d, low, high = relative_difference([np.array([120.0]), np.array([180.0])], [np.array([100.0]), np.array([200.0])])
    assert (d, low, high) == pytest.approx((0.05, -0.10, 0.20))
    # equal seeds: no spread to resample, the interval is the point; a negative Y is measured by its size
    assert relative_difference([np.array([-50.0, -50.0])], [np.array([-100.0])]) == pytest.approx((0.5, 0.5, 0.5))


def test_improvement_interval_is_rliables_stratified_bootstrap_resample_by_resample():
    """rliable's loop written out: each resample redraws every task's runs of X, then of Y, with
    replacement (rng.choice from one generator seeded 0), and averages the tasks' win rates."""
    rng = np.random.default_rng(3)
    xs = [rng.integers(0, 4, size=n).astype(float) for n in (3, 1, 5)]  # small integers: ties
    ys = [rng.integers(0, 4, size=n).astype(float) for n in (2, 4, 3)]
    gen, boots = np.random.default_rng(0), []
    for _ in range(300):
        rx, ry = [gen.choice(x, len(x)) for x in xs], [gen.choice(y, len(y)) for y in ys]
        boots.append(np.mean([np.mean([[1.0 if a > b else 0.5 if a == b else 0.0 for b in y] for a in x])
                              for x, y in zip(rx, ry)]))
    low, high = np.percentile(boots, [2.5, 97.5])
    assert improvement_probability(xs, ys, resamples=300)[1:] == pytest.approx((low, high), rel=1e-12, abs=0)


def test_report_gives_normalised_scores_and_compares_with_its_baseline(tmp_path):
    exp = tmp_path / "exp"
    finals = {("b1", "base"): [1000.0, 1200.0], ("b1", "new"): [1300.0, 1500.0],
              ("b2", "base"): [2000.0, 2000.0], ("b2", "new"): [1000.0, 3000.0]}
    for (batch, algo), values in finals.items():
        for seed, final in enumerate(values):
            write_run(exp / "runs" / batch / algo / f"s{seed}", algo, seed, [0.0, final])
    exp.joinpath("sweep.json").write_text(json.dumps({"name": "t", "algos": ["base", "new"], "baseline": "base"}))
    (exp / "batches").mkdir()
    (exp / "batches" / "b1.json").write_text(json.dumps({"eval_steps": [10, 20, 30, 40], "final_policy_std": 50.0,
                                                         "eval_returns": [100, 300, 900, 1100], "final_policy_mean": 1000.0}))
    report(exp)
    md = (exp / "report" / "table1.md").read_text()
    # Table 1 says which columns it takes: beside a variant such as bail-paper, "BAIL" is ambiguous
    assert "with BC added: its BCQ, BC and BAIL are the columns `bcq`, `bc` and `bail`" in md.split("## All algorithms")[0]
    # the behaviour's first half (steps ≤ 20: mean 200), its final policy, each method's mean final against it
    assert "| b1 | 200.0 | 1000.0 | +10.0 % | +40.0 % |" in md and "| b2 | " not in md.split("## Against the behaviour")[1].split("##")[0]
    lo, hi = HOPPER
    score = [100 * (v - lo) / (hi - lo) for v in finals[("b1", "new")]]
    assert "| b1 | " in md and f"{np.mean(score):.1f} ± {np.std(score):.1f} (2)" in md
    row = next(line for line in md.splitlines() if line.startswith("| new |"))
    # b1: both new runs beat both base runs → 1; b2: 1000 < 2000 = 2000 < 3000 → (0 + 0 + 1 + 1) / 4 = 0.5
    assert row.startswith("| new | 0.75 [")
    # mean final returns: b1 +1400/1100 − 1 = +27.3 %, b2 0 %; their mean +13.6 %, the worst b2
    assert "| +13.6 % | +0.0 % (b2) | 2 |" in row


def test_environment_tables_mark_a_method_that_weighs_the_batches_otherwise_than_another(tmp_path):
    exp = tmp_path / "exp"
    for batch, algo, final in [("b1", "bail", 100.0), ("b2", "bail", 300.0), ("b1", "late", 500.0)]:
        write_run(exp / "runs" / batch / algo / "s0", algo, 0, [0.0, final])
    report(exp)
    md = (exp / "report" / "table1.md").read_text()
    assert "A cell marked † weighs its environment's batches otherwise" in md.split("## Table 1")[0]
    # every environment-level table: bail pools b1 and b2 (mean 200, std 100), late b1 alone, marked
    for table in ("## All algorithms", "## Second half of training"):
        row = next(x for x in md.split(table)[1].splitlines() if x.startswith("| Hopper-v5 |"))
        assert row.split(" | ")[1:] == ["200.0 ± 100.0 (2)", "500.0 ± 0.0 (1) † |"], (table, row)
    iqm = next(x for x in md.split("## Interquartile mean")[1].splitlines() if x.startswith("| Hopper-v5 |"))
    assert iqm.endswith("(1) † |") and iqm.count("†") == 1
    per_batch = md.split("## Per batch")[1]
    assert "†" not in per_batch and "| b1 | — | 100.0 ± 0.0 (1) | 500.0 ± 0.0 (1) |" in per_batch
    write_run(exp / "runs" / "b2" / "late" / "s0", "late", 0, [0.0, 700.0])
    report(exp)
    assert "†" not in (exp / "report" / "table1.md").read_text()
    # a second seed of bail on b2 alone: the most runs a column has are 1 on b1 and 2 on b2, which
    # late's 1:1 does not follow
    write_run(exp / "runs" / "b2" / "bail" / "s1", "bail", 1, [0.0, 500.0])
    report(exp)
    row = next(x for x in (exp / "report" / "table1.md").read_text().split("## All algorithms")[1].splitlines()
               if x.startswith("| Hopper-v5 |"))
    assert row.split(" | ")[1:] == ["300.0 ± 163.3 (3)", "600.0 ± 100.0 (2) † |"], row
    # bail's second seed on b1 too: two seeds a batch against late's one weigh the batches alike
    write_run(exp / "runs" / "b1" / "bail" / "s1", "bail", 1, [0.0, 900.0])
    report(exp)
    assert "†" not in (exp / "report" / "table1.md").read_text()


def test_plot_draws_each_batch_in_its_own_panel_and_normalises(tmp_path, monkeypatch):
    runs = [write_run(tmp_path / f"{algo}{seed}{dataset}", algo, seed, [100.0 + seed, 200.0 + seed], dataset=dataset)
            for dataset in ("one.h5", "two.h5") for algo in ("bail", "bc") for seed in (0, 1)]
    drawn = {}
    monkeypatch.setattr(bail.report.figures, "plot_curves", lambda panels, *a, **k: drawn.update(panels=panels, **k))
    plot_runs(runs, tmp_path / "c.png")
    assert sorted(drawn["panels"]) == ["one (Hopper-v5)", "two (Hopper-v5)"]
    curves = drawn["panels"]["one (Hopper-v5)"]
    assert sorted(curves) == ["BAIL (2 seeds)", "BC (2 seeds)"]  # the seeds of one setting together
    np.testing.assert_allclose(curves["BC (2 seeds)"][1], [100.5, 200.5])
    plot_runs(runs, tmp_path / "c.png", normalised=True)
    lo, hi = HOPPER
    np.testing.assert_allclose(drawn["panels"]["two (Hopper-v5)"]["BC (2 seeds)"][1],
                               [100 * (100.5 - lo) / (hi - lo), 100 * (200.5 - lo) / (hi - lo)])
    assert drawn["ylabel"] == "normalised score"
    other = write_run(tmp_path / "pendulum", "bc", 0, [1.0], env="Pendulum-v1")
    with pytest.raises(ConfigError, match="Pendulum-v1 does not have"):
        plot_runs([other], tmp_path / "p.png", normalised=True)


def test_plot_cli_normalised(tmp_path, capsys):
    run = write_run(tmp_path / "r", "bc", 0, [100.0, 300.0])
    assert main(["plot", str(run), "--normalised", "--out", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "c.png").stat().st_size > 0


def test_every_method_figure_names_its_curves_as_the_tables_name_the_columns(tmp_path, monkeypatch):
    # a variant of bail beside bail: "BAIL" would not say which one; the paper's figures keep its legends
    columns = ["bail-paper", "bail", "bc", "pbc"]
    for algo in columns:
        write_run(tmp_path / "runs" / "b1" / algo / "s0", "bail" if algo == "bail-paper" else algo, 0, [1.0, 2.0])
    tmp_path.joinpath("sweep.json").write_text(json.dumps({"name": "t", "algos": columns}))
    drawn = {}
    monkeypatch.setattr(bail.report.figures, "plot_curves", lambda panels, _b, path, *a, **k: drawn.update({path.name: panels}))
    report(tmp_path)
    assert sorted(drawn["learning_curves.png"]["b1"]) == sorted(f"{c} (1 seed)" for c in columns)
    assert sorted(drawn["fig2_learning_curves.png"]["b1"]) == ["BAIL (1 seed)", "BC (1 seed)"]


def test_titles_and_legends_keep_off_the_figure_edges(tmp_path):
    x = np.arange(5.0)
    for n in (1, 3):  # one panel: the report's titles are wider than it
        panels = {f"Hopper-v5-ddpg-sigma0.5-b{i}": {
            f"{name}: runs/Hopper-v5-ddpg-sigma0.5-shipped-{name}-s0": (x, x * k, x * 0 + 1, k)
            for k, name in enumerate(["BAIL", "BCQ", "BC", "%BC"])}  # bail plot's legends name run directories
            for i in range(n)}
        plot_curves(panels, {}, tmp_path / "c.png", "BAIL vs BCQ vs BC (paper Figure 2); mean ± std over seeds")
        image = plt.imread(tmp_path / "c.png")[..., :3]
        border = np.concatenate([image[:5].reshape(-1, 3), image[-5:].reshape(-1, 3),
                                 image[:, :5].reshape(-1, 3), image[:, -5:].reshape(-1, 3)])
        assert np.all(border == 1.0), n  # white: nothing drawn within 5 pixels of an edge


def test_steadiness_by_hand():
    from bail.report import steadiness
    # evaluations 1, 5, 3, 4 at 10…40 updates: last 4; after update 20, 3 and 4 (mean 3.5); best 5, so a drop of 1
    assert steadiness(np.array([10, 20, 30, 40]), np.array([1.0, 5.0, 3.0, 4.0])) == (4.0, 3.5, 1.0)
