"""The analysis scripts under experiments/ and bench/ that run on bail's own files."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from bail.data import Batch, save_batch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
from export_results import export  # noqa: E402
from selection_origin import quarter_shares  # noqa: E402


def test_quarter_shares_by_hand():
    # 8 rows, quarters of 2: selected rows 0, 2, 3, 7 → 1, 2, 0, 1 of the 4 selected
    mask = np.array([1, 0, 1, 1, 0, 0, 0, 1], bool)
    assert quarter_shares(mask) == [0.25, 0.5, 0.0, 0.25]


def test_selection_origin_finds_the_best_episode_in_the_last_quarter(tmp_path, script):
    # four 750-step episodes, one per quarter, ending in terminals (no augmentation); episode e
    # earns 1000^e per step, so every return of the last dwarfs every return of the others
    # (≥ 1e9 against ≤ 1e6 / (1 − 0.99) = 1e8): Highest returns keeps exactly the last quarter
    m, rng = 3000, np.random.default_rng(0)
    obs = rng.normal(size=(m + 1, 11)).astype(np.float32)
    ends = np.arange(m) % 750 == 749
    rewards = (1000.0 ** (np.arange(m) // 750)).astype(np.float32)
    batch = Batch(obs[:-1], rng.uniform(-1, 1, (m, 3)).astype(np.float32), rewards, obs[1:], ends,
                  np.zeros(m, bool), {"env_id": "Hopper-v5"})
    save_batch(batch, tmp_path / "steps.h5")
    out = tmp_path / "origin.md"
    script("experiments/selection_origin.py", tmp_path / "steps.h5", "--rules", "highest", "--out", out, check=True)
    row = [line for line in out.read_text().splitlines() if "| highest |" in line]
    assert row == ["| steps | highest | – | – | 25.0 % | 0.0 % | 0.0 % | 0.0 % | 100.0 % |"]


def test_selection_origin_refuses_a_bad_batch_in_one_line(tmp_path, script):
    (tmp_path / "bad.h5").write_text("not hdf5")
    for path in (tmp_path / "missing.h5", tmp_path / "bad.h5"):
        r = script("experiments/selection_origin.py", path)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("selection_origin: ")


def lay_run(sweep: Path, batch: str, variant: str, seed: int, returns: list[float], policy: bool = True) -> Path:
    """A finished run directory as bail sweep (or d3rlpy_offline, policy=False) leaves it: an
    evaluation after each update 1 … len(returns)."""
    run = sweep / "runs" / batch / variant / f"s{seed}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"updates": len(returns), "seed": seed,
                                                 "resolved_env_id": "Hopper-v5"}))
    rows = "".join(f"{u},{r},0.0\n" for u, r in enumerate(returns, 1))
    (run / "metrics.csv").write_text("update,return_mean,return_std\n" + rows)
    if policy:
        (run / "policy.safetensors").write_bytes(b"")
    return run


def test_compare_selectors_applies_the_rule_by_hand(tmp_path, script):
    # reference: batch A 90, 110 → 100; batch B 200 (constant over training)
    for seed, g in enumerate((90.0, 110.0)):
        lay_run(tmp_path, "A", "ref", seed, [g] * 4)
    lay_run(tmp_path, "B", "ref", 0, [200.0] * 4)
    # good: +20 %, +5 % at the last evaluation → mean +12.5 %, worst +5 %: recommended; over the
    # second half (evaluations 3 and 4) A is (60 + 120) / 2 = 90 → −10 %, B +5 %: mean −2.5 %.
    # The interval at the last evaluation: a resample draws two batches and, on A, ref's seeds
    # again (mean 90, 100 or 110 with probability 1/4, 1/2, 1/4: A's difference +33.3, +20.0 or
    # +9.1 %). Its low end is B drawn twice (+5.0 %, probability 1/4); its top 2.5 % is A drawn
    # twice with ref's means 90 and 90 (+33.3 %, 1/64 of the resamples) or 90 and 100 (+26.7 %, 1/16)
    lay_run(tmp_path, "A", "good", 0, [0.0, 0.0, 60.0, 120.0])
    lay_run(tmp_path, "B", "good", 0, [210.0] * 4)
    # lopsided: +50 %, −15 % → mean +17.5 % but a batch below −10 %: not recommended
    lay_run(tmp_path, "A", "lopsided", 0, [150.0] * 4)
    lay_run(tmp_path, "B", "lopsided", 0, [170.0] * 4)
    lay_run(tmp_path, "A", "partial", 0, [500.0] * 4)
    out = tmp_path / "verdict.md"
    script("experiments/compare_selectors.py", tmp_path, "--reference", "ref", "--out", out, check=True)
    last, late = out.read_text().split("## Mean over the second half")
    # good's curve on A rises from 60 to 120 over its second half: the verdicts say so
    assert ("| good | 120.0 (1) +20.0 % | 210.0 (1) +5.0 % | +12.5 % [+5.0 %, +26.7 %] | +5.0 % | recommended at "
            "this budget (still changing on A) |") in last
    assert "| lopsided | 150.0 (1) +50.0 % | 170.0 (1) -15.0 % | +17.5 % [" in last
    assert "| -15.0 % | not recommended |" in last
    assert "| partial | 500.0 (1) +400.0 % | — | — | — | incomplete |" in last
    assert "| ref | 100.0 (2) | 200.0 (1) | — | — | reference |" in last
    assert "| good | 90.0 (1) -10.0 % | 210.0 (1) +5.0 % | -2.5 % [" in late
    assert "| -10.0 % | not recommended at this budget (still changing on A) |" in late
    # on both figures: not recommended, as the second half is not
    assert "| good | recommended | not recommended | not recommended at this budget |" in late


def test_compare_selectors_says_where_a_curve_still_changes(tmp_path, script):
    lay_run(tmp_path, "A", "ref", 0, [100.0] * 6)  # flat
    # riser: after half the 6 updates, (4, 90), (5, 100), (6, 110): 10 an update, a rise of 30 over
    # the 3 updates of the second half, 30 % of its mean 100, on an exact line (standard error 0)
    lay_run(tmp_path, "A", "riser", 0, [50.0, 50.0, 50.0, 90.0, 100.0, 110.0])
    # noisy: (4, 80), (5, 140), (6, 90): slope 5, rise 15 = 14.5 % of its mean 103.3, but the
    # residuals (−18.3, 36.7, −18.3) give the slope a standard error of √2016.7 / √2 = 31.75, the
    # rise one of 95.3 = 92.2 % of the mean: not a trend
    lay_run(tmp_path, "A", "noisy", 0, [100.0, 100.0, 100.0, 80.0, 140.0, 90.0])
    r = script("experiments/compare_selectors.py", tmp_path, "--reference", "ref", check=True)
    last, late = r.stdout.split("## Mean over the second half")
    # one seed each on one batch: nothing to resample, the interval is the point
    assert ("| riser | 110.0 (1) +10.0 % | +10.0 % [+10.0 %, +10.0 %] | +10.0 % | recommended at this budget "
            "(still changing on A) |") in last
    assert "| noisy | 90.0 (1) -10.0 % | -10.0 % [-10.0 %, -10.0 %] | -10.0 % | not recommended |" in last
    trend = late.split("## Rise over the second half")[1]
    assert "| riser | +30.0 % ± 0.0 |" in trend and "| noisy | +14.5 % ± 92.2 |" in trend
    assert "| ref | +0.0 % ± 0.0 |" in trend


def test_compare_selectors_refuses_in_one_line(tmp_path, script):
    lay_run(tmp_path, "A", "bail", 0, [1.0, 2.0])
    (tmp_path / "a-file").write_text("")
    # no runs; no runs of the reference bail-paper; an --out that cannot be written
    for args in ([tmp_path / "empty"], [tmp_path], [tmp_path, "--reference", "bail", "--out", tmp_path / "a-file" / "x.md"]):
        r = script("experiments/compare_selectors.py", *args)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
        assert r.stderr.startswith("compare_selectors: ")


def test_export_copies_finished_bail_cells_and_d3rlpy_runs(tmp_path):
    sweep, dest = tmp_path / "sweep", tmp_path / "dest"
    lay_run(sweep, "A", "bail", 0, [1.0, 2.0])
    lay_run(sweep, "A", "bail", 1, [1.0, 2.0], policy=False)  # a bail cell still training
    lay_run(sweep, "A", "d3rlpy-iql", 0, [3.0, 4.0], policy=False)  # finished: d3rlpy runs have no policy file
    assert export(sweep, dest) == 2
    assert sorted(p.parent.relative_to(dest).as_posix() for p in dest.glob("runs/*/*/s*/metrics.csv")) == [
        "runs/A/bail/s0", "runs/A/d3rlpy-iql/s0"]
    assert not list(dest.glob("runs/**/policy.safetensors"))  # never the policies


def test_export_refuses_in_one_line(tmp_path, script):
    (tmp_path / "a-file").write_text("")
    lay_run(tmp_path / "sweep", "A", "bail", 0, [1.0, 2.0])
    # not a sweep directory; a destination that is a file
    for args in ([tmp_path / "empty", tmp_path / "out"], [tmp_path / "sweep", tmp_path / "a-file"]):
        r = script("experiments/export_results.py", *args)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert r.stderr.startswith("export_results: error: ")
    assert not (tmp_path / "out").exists()


def test_compare_selectors_counts_every_batch_the_sweep_defines(tmp_path, script):
    # runs on A and B only, but sweep.json defines a third batch C: no verdict yet
    # its algos name one bail no longer has (beyond's sweep.json names bail-critic): batches still read
    spec = {"name": "t", "algos": ["bail-critic"],
            "batches": [{"env": "Hopper-v5", "dataset": "shipped", "name": n} for n in "ABC"]}
    (tmp_path / "sweep.json").write_text(json.dumps(spec))
    for batch in "AB":
        lay_run(tmp_path, batch, "bail-paper", 0, [100.0] * 2)
        lay_run(tmp_path, batch, "ens-min", 0, [150.0] * 2)
    r = script("experiments/compare_selectors.py", tmp_path, check=True)
    assert "| variant | A | B | C | mean [95 % interval] | worst | verdict |" in r.stdout
    assert "| ens-min | 150.0 (1) +50.0 % | 150.0 (1) +50.0 % | — | — | — | incomplete |" in r.stdout


def test_compare_selectors_gives_no_verdict_on_part_of_the_seeds(tmp_path, script):
    # sweep.json: seeds 0 and 1, but variant "one" has its own seeds, [0]
    spec = {"name": "t", "seeds": [0, 1], "variants": {"one": {"algo": "bc", "seeds": [0]}},
            "batches": [{"env": "Hopper-v5", "dataset": "shipped", "name": n} for n in "AB"]}
    for sweep, ref_seeds_on_b in ((tmp_path / "full", (0, 1)), (tmp_path / "ref-short", (0,))):
        sweep.mkdir()
        (sweep / "sweep.json").write_text(json.dumps(spec))
        for batch in "AB":
            for seed in (0, 1) if batch == "A" else ref_seeds_on_b:
                lay_run(sweep, batch, "bail-paper", seed, [100.0] * 2)
            for seed in (0, 1):
                lay_run(sweep, batch, "both", seed, [120.0] * 2)  # +20 % on both
            for seed in (0, 1) if batch == "A" else (0,):
                lay_run(sweep, batch, "short", seed, [120.0] * 2)  # seed 1 missing on B
            lay_run(sweep, batch, "one", 0, [130.0] * 2)  # every seed it is to have
    r = script("experiments/compare_selectors.py", tmp_path / "full", check=True)
    assert ("| both | 120.0 (2) +20.0 % | 120.0 (2) +20.0 % | +20.0 % [+20.0 %, +20.0 %] | +20.0 % | recommended |"
            in r.stdout)
    assert "| short | 120.0 (2) +20.0 % | 120.0 (1) +20.0 % | — | — | incomplete |" in r.stdout
    assert ("| one | 130.0 (1) +30.0 % | 130.0 (1) +30.0 % | +30.0 % [+30.0 %, +30.0 %] | +30.0 % | recommended |"
            in r.stdout)
    assert "| one | recommended | recommended | recommended |" in r.stdout
    assert "| short | incomplete | incomplete | incomplete |" in r.stdout
    # the reference short of a seed on B: no variant gets a verdict
    r = script("experiments/compare_selectors.py", tmp_path / "ref-short", check=True)
    assert "| both | 120.0 (2) +20.0 % | 120.0 (2) +20.0 % | — | — | incomplete |" in r.stdout
    assert "| one | 130.0 (1) +30.0 % | 130.0 (1) +30.0 % | — | — | incomplete |" in r.stdout


def test_env_fingerprint_plays_the_episodes_its_docstring_names(script):
    # the protocol played here from the docstring's words: a reset with seed 123, uniform actions of
    # NumPy's generator 0, an unseeded reset after each episode's end
    import gymnasium as gym
    env, rng = gym.make("Hopper-v5"), np.random.default_rng(0)
    env.reset(seed=123)
    total, episodes = 0.0, 1
    for t in range(60):
        _, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        total += float(reward)
        if (terminated or truncated) and t < 59:
            env.reset()
            episodes += 1
    assert episodes >= 2  # random actions topple Hopper: the resets are exercised
    first = script("experiments/env_fingerprint.py", "Hopper-v5", "--steps", "60", check=True).stdout
    lines = first.splitlines()
    assert lines[0].startswith("gymnasium ") and ", mujoco " in lines[0]
    assert lines[1].startswith(f"Hopper-v5: 60 steps in {episodes} episodes, return {total.hex()}, sum |obs| 0x")
    assert script("experiments/env_fingerprint.py", "Hopper-v5", "--steps", "60", check=True).stdout == first
    r = script("experiments/env_fingerprint.py", "Hopper-v5", "Nope-v0")  # checked before any is played
    assert r.returncode == 2 and r.stdout == "" and r.stderr.startswith("env_fingerprint: error: Nope-v0: ")
    assert len(r.stderr.strip().splitlines()) == 1


# Every script under experiments/ and bench/, so that a new one is held to this too, but for a module
# without a command line (flops) and the scripts that run in d3rlpy's or PyTorch's own venv.
NOT_BAIL_SCRIPTS = {"bench/flops.py", "bench/d3rlpy_offline.py", "bench/d3rlpy_reference.py", "bench/torch_reference.py"}
SCRIPTS = sorted(p for p in (str(f.relative_to(ROOT)) for d in ("experiments", "bench") for f in (ROOT / d).glob("*.py"))
                 if p not in NOT_BAIL_SCRIPTS)


@pytest.mark.parametrize("path", SCRIPTS)
def test_scripts_refuse_a_bad_argument_in_one_line(path, script):
    assert script(path, "--help", check=True).stdout.startswith("usage: ")  # every help string formats
    # argparse's own refusal prints the usage line, then the error: two lines
    for args in (["--no-such-option"], ["--no-such-option", "x", "y"]):
        r = script(path, *args)
        assert r.returncode == 2 and r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert r.stderr.startswith(f"{Path(path).stem}: error: ")


def test_d3rlpy_offline_refuses_a_bad_argument_in_one_line(capsys, monkeypatch):
    """Its parser, read from its source (d3rlpy is not here), given an option it does not have
    and a count that is not positive."""
    import argparse
    import ast
    from typing import NoReturn

    tree = ast.parse((ROOT / "bench" / "d3rlpy_offline.py").read_text())
    nodes = [n for n in tree.body if getattr(n, "name", None) in ("fail", "Parser", "positive")]
    scope: dict = {"argparse": argparse, "sys": sys, "Path": Path, "NoReturn": NoReturn}
    monkeypatch.setattr(sys, "argv", [str(ROOT / "bench" / "d3rlpy_offline.py")])
    exec(compile(ast.Module(nodes, []), "d3rlpy_offline.py", "exec"), scope)
    ap = scope["Parser"]()
    ap.add_argument("--sweep", required=True)
    ap.add_argument("--updates", type=scope["positive"])
    assert ap.parse_args(["--sweep", "s", "--updates", "7"]).updates == 7
    for args, message in ((["--no-such-option"], "unrecognized arguments: --no-such-option"),
                          (["--updates", "0"], "argument --updates: expected a positive integer, got '0'"),
                          (["--updates", "x"], "argument --updates: expected a positive integer, got 'x'")):
        with pytest.raises(SystemExit) as e:
            ap.parse_args(["--sweep", "s", *args])
        assert e.value.code == 2 and capsys.readouterr().err == f"d3rlpy_offline: error: {message}\n"

def test_fidelity_compares_by_hand(tmp_path, script):
    # td3bc, batch A: bail 100, 120 (mean 110, std 14.1) against d3rlpy 80, 100 (90, 14.1): +22.2 %,
    # but 20 apart is more than a seed std of 14.1: they do not agree. iql: bail 105 against d3rlpy
    # 100 (one seed each): +5 %, within 10 %. Over the second half (evaluations 3 and 4) bail's td3bc
    # runs are (0 + 100) / 2 = 50 and 60 against d3rlpy's 80 and 100: −38.9 %, 35 apart: no.
    for seed, g in enumerate((100.0, 120.0)):
        lay_run(tmp_path, "A", "td3bc", seed, [0.0, 0.0, 0.0, g])
    for seed, g in enumerate((80.0, 100.0)):
        lay_run(tmp_path, "A", "d3rlpy-td3bc", seed, [g] * 4, policy=False)
    lay_run(tmp_path, "A", "iql", 0, [105.0] * 4)
    lay_run(tmp_path, "A", "d3rlpy-iql", 0, [100.0] * 4, policy=False)
    lay_run(tmp_path, "B", "td3bc", 0, [1.0] * 4)  # no d3rlpy run on B: not compared
    out, figure = tmp_path / "fidelity.md", tmp_path / "fidelity.png"
    script("experiments/fidelity.py", tmp_path, "--out", out, "--figure", figure, check=True)
    rows = out.read_text().splitlines()
    assert "| A | td3bc | last evaluation | 110.0 ± 14.1 (2) | 90.0 ± 14.1 (2) | +22.2 % | no |" in rows
    assert "| A | td3bc | second-half mean | 55.0 ± 7.1 (2) | 90.0 ± 14.1 (2) | -38.9 % | no |" in rows
    assert "| A | iql | last evaluation | 105.0 (1) | 100.0 (1) | +5.0 % | yes |" in rows
    assert not any(r.startswith("| B ") for r in rows) and figure.stat().st_size > 0


def test_fidelity_agrees_inside_the_seed_spread(tmp_path, script):
    # bail 100, 140 (120, std 28.3) against d3rlpy 90, 110 (100, std 14.1): +20 %, but 20 apart is
    # less than the larger std, 28.3: they agree
    for seed, (g, h) in enumerate(((100.0, 90.0), (140.0, 110.0))):
        lay_run(tmp_path, "A", "td3bc", seed, [g] * 2)
        lay_run(tmp_path, "A", "d3rlpy-td3bc", seed, [h] * 2, policy=False)
    r = script("experiments/fidelity.py", tmp_path, check=True)
    assert "| A | td3bc | last evaluation | 120.0 ± 28.3 (2) | 100.0 ± 14.1 (2) | +20.0 % | yes |" in r.stdout


def test_fidelity_refuses_in_one_line(tmp_path, script):
    lay_run(tmp_path, "A", "td3bc", 0, [1.0, 2.0])  # no d3rlpy run to compare with
    for args in ([tmp_path / "empty"], [tmp_path], [tmp_path, "--out", tmp_path / "runs" / "A" / "td3bc" / "s0" /
                                                     "metrics.csv" / "x.md"]):
        r = script("experiments/fidelity.py", *args)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
        assert r.stderr.startswith("fidelity: ")


def test_d3rlpy_runs_play_the_episodes_bail_runs_of_the_same_seed_play():
    """bench/d3rlpy_offline.py needs d3rlpy to import: its evaluation_seed is read from its source."""
    import ast

    from bail.seeds import evaluation_seed

    tree = ast.parse((ROOT / "bench" / "d3rlpy_offline.py").read_text())
    (node,) = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "evaluation_seed"]
    scope: dict = {}
    exec(compile(ast.Module([node], []), "d3rlpy_offline.py", "exec"), scope)
    assert [scope["evaluation_seed"](s) for s in range(5)] == [evaluation_seed(s) for s in range(5)]


def test_d3rlpy_checkpoints_round_trip_an_optimisers_state_without_pickle():
    """bench/d3rlpy_offline.py's checkpoint encoding (read from its source: d3rlpy is not here):
    int keys, tuples, lists, arrays and tensors come back as they were, through JSON and npz."""
    import ast
    import io
    import json

    import numpy as np

    tree = ast.parse((ROOT / "bench" / "d3rlpy_offline.py").read_text())
    nodes = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name in ("pack", "unpack")]
    scope: dict = {"np": np}
    exec(compile(ast.Module(nodes, []), "d3rlpy_offline.py", "exec"), scope)

    class Tensor:  # what pack needs of a torch tensor
        def __init__(self, a):
            self.a = a

        def detach(self):
            return self

        def cpu(self):
            return self

        def numpy(self):
            return self.a

    adam = {"state": {0: {"step": Tensor(np.array(7.0, np.float32)), "exp_avg": Tensor(np.arange(3.0))}},
            "param_groups": [{"lr": 3e-4, "betas": (0.9, 0.999), "params": [0], "foreach": None}]}
    state = {"adam": adam, "numpy": ("MT19937", np.arange(4, dtype=np.uint32), 2, 0, 0.0), "step": np.int64(5)}
    arrays: dict = {}
    arrays["state"] = np.array(json.dumps(scope["pack"](state, arrays)))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as f:
        stored = dict(f)
    back = scope["unpack"](json.loads(str(stored["state"])), stored, Tensor)
    assert list(back["adam"]["state"]) == [0] and back["adam"]["param_groups"][0]["betas"] == (0.9, 0.999)
    assert back["adam"]["param_groups"][0]["params"] == [0] and back["adam"]["param_groups"][0]["foreach"] is None
    step, exp_avg = back["adam"]["state"][0]["step"].a, back["adam"]["state"][0]["exp_avg"].a
    assert step.shape == () and step.dtype == np.float32 and step == 7.0
    np.testing.assert_array_equal(exp_avg, [0.0, 1.0, 2.0])
    name, key, *rest = back["numpy"]
    assert name == "MT19937" and key.dtype == np.uint32 and list(key) == [0, 1, 2, 3] and rest == [2, 0, 0.0]
    assert back["step"] == 5 and type(back["step"]) is int


def test_peer_speed_refuses_a_bad_batch_in_one_line(tmp_path, script):
    (tmp_path / "bad.h5").write_text("not hdf5")
    for path in (tmp_path / "missing.h5", tmp_path / "bad.h5"):
        r = script("bench/peer_speed.py", "--dataset", path)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("peer_speed: ")


def test_budget_check_finds_the_pairs_that_swap_by_hand(tmp_path, script):
    short, long = tmp_path / "short", tmp_path / "long"
    # at 4 updates A 105 (seeds 100, 110), B 92 (90, 94), C 50, D 45 (44, 46); at 8 updates
    # B 125 (120, 130), A 102 (100, 104), D 70 (40, 100), C 60: two pairs swap.
    # B over A: 92 − 105 = −13 ± √(8/2 + 50/2) = 5.4 before, 125 − 102 = +23 ± √(50/2 + 8/2) = 5.4
    # after, more than twice its error: a change. D over C: −5 ± √(2/2) = 1.0 before, +10 ± √(1800/2)
    # = 30 after: within the noise.
    for variant, before, after in (("A", (100, 110), (100, 104)), ("B", (90, 94), (120, 130)),
                                   ("C", (50, 50), (60, 60)), ("D", (44, 46), (40, 100))):
        for seed in (0, 1):
            lay_run(short, "X", variant, seed, [float(before[seed])] * 4)
            lay_run(long, "X", variant, seed, [float(after[seed])] * 8)
    lay_run(long, "X", "E", 0, [1000.0] * 8)  # only at the long budget: left out
    lay_run(long, "X", "F", 0, [1000.0] * 4)  # a short run not extended yet: left out
    lay_run(short, "X", "F", 0, [1000.0] * 4)
    lay_run(short, "X", "A", 2, [1000.0] * 4)  # a seed not run at the long budget yet: left out
    for variant, before, after in (("A", 10.0, 5.0), ("B", 5.0, 10.0)):  # one seed: no error to judge by
        lay_run(short, "Y", variant, 0, [before] * 4)
        lay_run(long, "Y", variant, 0, [after] * 8)
    r = script("experiments/budget_check.py", short, long, check=True)
    last = r.stdout.split("## Mean over the second half")[0]
    assert "| B | 92.0 ± 2.0 (2) | 2 | 125.0 ± 5.0 (2) | 1 |" in last
    assert "| D | 45.0 ± 1.0 (2) | 4 | 70.0 ± 30.0 (2) | 3 |" in last
    assert "| E |" not in r.stdout and "| F |" not in r.stdout and f"Left out: 1 run(s) of {long}" in r.stdout
    assert f"Left out: 1 run(s) of {short} whose seed" in r.stdout  # A's seed 2
    assert "2 pair(s) in another order, 1 of them beyond twice the seeds' standard error." in last
    assert "- B above A: -13.0 ± 5.4 at 4, +23.0 ± 5.4 at 8: a change" in last
    assert "- D above C: -5.0 ± 1.0 at 4, +10.0 ± 30.0 at 8: within the seeds' noise" in last
    assert "- B above A: -5.0 at 4, +5.0 at 8: unjudged (one seed)" in last
    # the same budget twice, no runs, or an --out that cannot be written: one line, exit 2
    (tmp_path / "a-file").write_text("")
    for args in ([short, short], [tmp_path / "empty", long], [short, long, "--out", tmp_path / "a-file" / "x.md"]):
        r = script("experiments/budget_check.py", *args)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
        assert r.stderr.startswith("budget_check: ")


def test_ddpg_reference_tables_both_codes_from_their_files(tmp_path, script):
    # a reference run's JSON and a bail batch (its attributes); the figures by hand
    ref = {"eval_steps": [5000, 10000], "eval_returns": [10.0, 30.0], "final_policy_mean": 30.0,
           "final_policy_std": 0.0}
    (tmp_path / "reference-Hopper-v5-s0.json").write_text(json.dumps(ref))
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(11, 11)).astype(np.float32)
    save_batch(Batch(obs[:-1], np.zeros((10, 3), np.float32), np.ones(10, np.float32), obs[1:], np.zeros(10, bool),
                     np.zeros(10, bool), {"env_id": "Hopper-v5", "eval_steps": [5000, 10000, 15000],
                                          "eval_returns": [1.0, 2.0, 6.0], "final_policy_mean": 6.0,
                                          "final_policy_std": 0.0}), tmp_path / "bail-Hopper-v5-s0.h5")
    script("experiments/ddpg_reference.py", tmp_path, check=True)
    rows = (tmp_path / "table.md").read_text().splitlines()[2:]
    assert rows == ["| Hopper-v5 | 0 | bail | 6.0 ± 0.0 | 3.0 | 3 |",
                    "| Hopper-v5 | 0 | reference | 30.0 ± 0.0 | 20.0 | 2 |"]
    assert (tmp_path / "curves.png").stat().st_size > 0
    assert script("experiments/ddpg_reference.py", tmp_path / "none").returncode == 2
    (tmp_path / "reference-Hopper-v5-s1.json").write_text(json.dumps({"eval_steps": [5000]}))  # no returns
    assert script("experiments/ddpg_reference.py", tmp_path).returncode == 2


def lay_claims_run(sweep: Path, batch: str, variant: str, seed: int, returns: list[float]) -> None:
    run = sweep / "runs" / batch / variant / f"s{seed}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"updates": len(returns), "seed": seed,
                                                 "resolved_env_id": batch.split("-")[0] + "-v5"}))
    (run / "metrics.csv").write_text("update,return_mean,return_std\n"
                                     + "".join(f"{u},{r},0.0\n" for u, r in enumerate(returns, 1)))
    (run / "policy.safetensors").write_bytes(b"")


def test_paper_claims_counts_the_batches_by_hand(tmp_path, script):
    behaviour = {"Hopper-v5-ddpg-sigma0.5-b0": ("ddpg", 0.5, 1000.0, 100.0),
                 "Hopper-v5-ddpg-sigma0.5-b1": ("ddpg", 0.5, 2000.0, 100.0),
                 "Ant-v5-sac-sigma0.5-b0": ("sac", 0.5, 3000.0, 300.0),
                 "HalfCheetah-v5-ddpg-sigma0.5-b0": ("ddpg", 0.5, 500.0, 50.0),
                 "HalfCheetah-v5-ddpg-sigma0.1-b0": ("ddpg", 0.1, 800.0, 10.0)}
    (tmp_path / "batches").mkdir()
    for batch, (agent, noise, mean, std) in behaviour.items():
        (tmp_path / "batches" / f"{batch}.json").write_text(json.dumps(
            {"agent": agent, "noise": noise, "final_policy_mean": mean, "final_policy_std": std}))
    # the last evaluation decides: BAIL, BCQ per batch (two seeds on Hopper b0)
    lay_claims_run(tmp_path, "Hopper-v5-ddpg-sigma0.5-b0", "bail", 0, [0.0, 0.0, 0.0, 1200.0])
    lay_claims_run(tmp_path, "Hopper-v5-ddpg-sigma0.5-b0", "bail", 1, [0.0, 0.0, 0.0, 1400.0])
    for seed in (0, 1):
        lay_claims_run(tmp_path, "Hopper-v5-ddpg-sigma0.5-b0", "bcq", seed, [1000.0] * 4)
    for batch, bail, bcq in (("Hopper-v5-ddpg-sigma0.5-b1", 2000.0, 1950.0), ("Ant-v5-sac-sigma0.5-b0", 3100.0, 2000.0),
                             ("HalfCheetah-v5-ddpg-sigma0.5-b0", 600.0, 500.0),
                             ("HalfCheetah-v5-ddpg-sigma0.1-b0", 700.0, 800.0)):
        lay_claims_run(tmp_path, batch, "bail", 0, [bail] * 4)
        lay_claims_run(tmp_path, batch, "bcq", 0, [bcq] * 4)
    script("experiments/paper_claims.py", tmp_path, check=True)
    md = (tmp_path / "claims" / "claims.md").read_text()
    # Hopper b0 1300 against 1000: +30.0 %; b1 2000 against 1950: +2.6 %, a tie; Ant +55.0 %
    assert ("BAIL beats BCQ on 2 of 3 batches. Hopper: Hopper-v5 σ0.5-b0 +30.0 % (beats); Hopper-v5 σ0.5-b1 "
            "+2.6 % (ties). Walker2d: no batch. Ant: Ant-v5 SAC σ0.5-b0 +55.0 % (beats). **does not hold**") in md
    assert "BAIL beats BCQ on 1 of 1 HalfCheetah batches (the paper: 2 of 4)" in md
    # the std over seeds, over the 4 evaluations: BAIL (0, 0, 0, 100) → 25, BCQ 0; in the second
    # half (evaluations 3, 4) BAIL's seeds swing by std(0, 1200) = 600 and 700 → 650
    assert "Hopper-v5 σ0.5-b0 25.0 against 0.0" in md and "Hopper-v5 σ0.5-b0 650.0 against 0.0" in md
    # as well as the behaviour less its std: 1300 ≥ 900, 2000 ≥ 1900, 600 ≥ 450, 3100 ≥ 2700
    assert "On 4 of 4 batches: " in md
    # Table 1's averaging: Hopper (1300 + 2000) / 2 = 1650 against (1000 + 1950) / 2 = 1475 → +11.9 %;
    # no Walker2d batch, so no verdict on "all four environments"
    assert "Hopper +11.9 % (paper +65.9 %)" in md and "**not decided**" in md
    assert "| Hopper | 2547.7 | 1468.9 | 2437.5 | +65.9 % | 1500.0 | 1475.0 | 1650.0 | +11.9 % |" in md
    # σ 0.1: BCQ 800 against BAIL 700, +14.3 %
    assert ("BCQ beats BAIL on 1 of 1 σ 0.1 HalfCheetah batches (the paper: 3 of 4): HalfCheetah-v5 σ0.1-b0 "
            "+14.3 % (beats). **holds**") in md
    low, high = ((tmp_path / "claims" / f"sigma{s}" / "table1.md").read_text() for s in (0.1, 0.5))
    assert "HalfCheetah-v5 | 800.0 ± 10.0 (1)" in low and "Hopper" not in low
    assert "HalfCheetah-v5 | 500.0 ± 50.0 (1)" in high


def test_paper_claims_refuses_in_one_line(tmp_path, script):
    lay_claims_run(tmp_path, "Hopper-v5-ddpg-sigma0.5-b0", "bail", 0, [1.0, 2.0])
    for args in ([tmp_path / "missing"], [tmp_path / "runs"], [tmp_path]):  # no dir; no runs; no batch JSON
        r = script("experiments/paper_claims.py", *args)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert r.stderr.startswith("paper_claims: ")


def test_compare_selectors_gives_the_averaged_actor_a_row_of_its_own(tmp_path, script):
    lay_run(tmp_path, "A", "ref", 0, [100.0] * 2)
    run = lay_run(tmp_path, "A", "critic", 0, [100.0] * 2)
    # the live actor ends level with ref, the averaged one 20 % above it
    (run / "metrics.csv").write_text("update,return_mean,return_std,averaged_return_mean,averaged_return_std\n"
                                     "1,90.0,0.0,110.0,0.0\n2,100.0,0.0,120.0,0.0\n")
    r = script("experiments/compare_selectors.py", tmp_path, "--reference", "ref", check=True)
    last = r.stdout.split("## Mean over the second half")[0]
    assert "| critic | 100.0 (1) +0.0 % |" in last and "| critic:averaged | 120.0 (1) +20.0 % |" in last
    assert "| critic:averaged | recommended | recommended | recommended |" in r.stdout
