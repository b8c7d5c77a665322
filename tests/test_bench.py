"""Every benchmark under bench/ and every script under examples/ runs, at tiny sizes (their figures
are not checked: tests never assert timings). The PyTorch and d3rlpy references need their own
virtual environments (docs/performance.md) and are skipped where those libraries are missing."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import hopper_like_batch

from bail.data import save_batch

pytestmark = pytest.mark.bench  # deselected by default (pyproject.toml); `python -m pytest -m bench` runs them

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
       "PYTHONPATH": os.pathsep.join(sys.path)}


def run(*argv, cwd=None, env=ENV):
    proc = subprocess.run([*map(str, argv)], capture_output=True, text=True, cwd=cwd, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("bench") / "tiny.h5"
    save_batch(hopper_like_batch(), path)
    return path


@pytest.mark.parametrize("argv", [
    ["run.py", "--smoke", "--skip-torch"],
    ["xla_profile.py", "--smoke"],
    ["ensemble_cost.py", "--m", "3000", "--updates", "20", "--sizes", "1", "2"],
    ["envelope_budget.py", "--m", "2000", "--budget", "40", "--epochs", "2"],
    ["memory_stages.py", "--m", "3000", "--updates", "20", "--fit-updates", "40"],
    ["soak.py", "--n", "1", "--tiny"],
    ["envelope_cache.py", "--smoke"],
], ids=lambda argv: argv[0])
def test_every_benchmark_runs_at_tiny_sizes(argv, tmp_path):
    out = run(sys.executable, ROOT / "bench" / argv[0], *argv[1:], cwd=tmp_path)
    assert out.strip()


def test_the_peer_costs_benchmark_runs_on_a_batch_file(tiny, tmp_path):
    out = run(sys.executable, ROOT / "bench" / "peer_costs.py", "--dataset", tiny, "--short", "40", "--long", "80",
              "--episodes", "1", cwd=tmp_path)
    assert "td3bc" in out and "core-seconds" in out


def test_the_peer_speed_benchmark_runs_on_a_batch_file(tiny, tmp_path):
    out = run(sys.executable, ROOT / "bench" / "peer_speed.py", "--dataset", tiny, "--updates", "20", "--repeat", "1",
              cwd=tmp_path)
    assert "td3bc: bail" in out and "iql: bail" in out


def test_the_selection_rules_benchmark_runs_on_a_batch_file(tiny, tmp_path):
    assert "C" in run(sys.executable, ROOT / "bench" / "selection_rules.py", tiny, cwd=tmp_path)


def test_the_flop_counts_are_positive():
    sys.path.insert(0, str(ROOT / "bench"))
    import flops

    assert flops.bc_update_flops() > 0 and flops.envelope_epoch_flops() > 0 and flops.ddpg_update_flops() > 0


@pytest.mark.parametrize("script, library", [("torch_reference.py", "torch"), ("d3rlpy_reference.py", "d3rlpy"),
                                             ("d3rlpy_offline.py", "d3rlpy"), ("reference_ddpg.py", "torch")])
def test_the_reference_benchmarks_run_where_their_library_is(script, library, tmp_path):
    if importlib.util.find_spec(library) is None:
        pytest.skip(f"{library} is not installed here (bench/{script} runs in its own venv)")
    run(sys.executable, ROOT / "bench" / script, "--help", cwd=tmp_path)


def test_the_readme_example_script_runs_on_a_fresh_checkout_and_summarises(tiny, tmp_path):
    """examples/bail_vs_bc.sh with a relative output folder that does not exist yet (a fresh clone)."""
    out = run("bash", ROOT / "examples" / "bail_vs_bc.sh", "runs/bail-vs-bc", "--dataset", tiny,
              "--updates", "20", "--eval-every", "20", "--episodes", "1",
              cwd=tmp_path, env={**ENV, "SEEDS": "0", "BAIL_ARGS": "--selection.envelope.max-updates 40 "
                                 "--selection.envelope.val-every 20"})
    assert "bail     final return over 1 seeds" in out and "bc       final return over 1 seeds" in out
    assert (tmp_path / "runs" / "bail-vs-bc" / "bail-s0.log").exists()


def test_summarize_runs_takes_a_run_without_an_environment(tmp_path):
    batch = hopper_like_batch(m=600)
    batch.attrs.pop("env_id")
    save_batch(batch, tmp_path / "noenv.h5")
    run("bail", "train", "--dataset", tmp_path / "noenv.h5", "--algo", "bc", "--updates", "20", "--eval-every",
        "20", "--quiet", "--out", tmp_path / "runs" / "bc-s0", cwd=tmp_path)
    out = run(sys.executable, ROOT / "examples" / "summarize_runs.py", tmp_path / "runs")
    assert "bc-s0" in out and "return —" in out


def test_the_seeds_benchmark_and_the_device_script_run(tiny, tmp_path):
    out = run(sys.executable, ROOT / "bench" / "seeds.py", "--dataset", tiny, "--updates", "5", "--sizes", "1", "2",
              cwd=tmp_path)
    assert all(f"| {name} | 2 |" in out for name in ("bc", "bail", "td3bc", "iql", "bcq"))
    out = run("bash", ROOT / "bench" / "device.sh", cwd=tmp_path, env={**ENV, "SMOKE": "1"})
    assert "| iql | 2 |" in out and "BC updates/s" in out

