import inspect
import math
import os
import runpy
import shutil
import subprocess
import sys
import tempfile
from contextlib import contextmanager
from dataclasses import replace
from functools import partial
from pathlib import Path

# Before JAX is imported: the processes of one test session (pytest-xdist's workers, the CLI in
# subprocesses, sweep workers) share a persistent compilation cache, so that a program compiled in
# one is loaded by the others. A fresh directory per session: nothing carries over between sessions.
_session = os.environ.get("PYTEST_XDIST_TESTRUNUID") or f"pid{os.getpid()}"
_XLA_CACHE = str(Path(tempfile.gettempdir()) / f"bail-tests-xla-{_session}")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _XLA_CACHE)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# Every test fits its own envelopes (tests/test_cache.py turns the store on where it is tested), and
# none writes into the home directory.
os.environ["BAIL_CACHE"] = "off"

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import bail.agents  # noqa: E402
from bail.algos.registry import algorithm  # noqa: E402
from bail.cli import main  # noqa: E402
from bail.data import Batch, save_batch  # noqa: E402


def pytest_sessionfinish(session):
    """The process that made the session's compilation cache (xdist's controller, after its workers
    have finished, or the only process) removes it."""
    if os.environ["JAX_COMPILATION_CACHE_DIR"] == _XLA_CACHE and "PYTEST_XDIST_WORKER" not in os.environ:
        shutil.rmtree(_XLA_CACHE, ignore_errors=True)


def hopper_like_batch(m=3000, seed=0, episode=500) -> Batch:
    """A small random batch with Hopper-v5's shapes (11-dim observations, 3-dim actions)."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(m + 1, 11)).astype(np.float32)
    return Batch(obs[:-1], rng.uniform(-1, 1, (m, 3)).astype(np.float32),
                 rng.normal(size=m).astype(np.float32), obs[1:], np.zeros(m, bool),
                 np.arange(m) % episode == episode - 1, {"env_id": "Hopper-v5"})


@contextmanager
def small_agents():
    """Inside it, `collect` builds its behaviour agents with two 32-unit layers in every network:
    for the tests of the collection loop (order, flags, checkpoints, seeds), which do not depend on
    the agents' widths; the agents' own tests build them at their defaults."""
    with pytest.MonkeyPatch.context() as m:
        for name, cls in list(bail.agents.AGENTS.items()):
            default = inspect.signature(cls).parameters["config"].default
            m.setitem(bail.agents.AGENTS, name, partial(cls, config=replace(default, actor_hidden=(32, 32),
                                                                            critic_hidden=(32, 32))))
        yield


@pytest.fixture
def tiny_h5(tmp_path):
    path = tmp_path / "tiny.h5"
    save_batch(hopper_like_batch(), path)
    return path


def assert_collected_batch_is_well_formed(b: Batch, steps: int) -> None:
    """What every `collect` batch guarantees: length, float32 actions within [-1, 1], every episode
    ending with exactly one flag, and consecutive transitions chained inside episodes."""
    assert len(b) == steps and b.actions.dtype == np.float32
    ends = b.terminals | b.timeouts
    assert ends[-1] and not np.any(b.terminals & b.timeouts)
    inside = ~ends[:-1]
    np.testing.assert_array_equal(b.next_observations[:-1][inside], b.observations[1:][inside])
    assert np.all(np.abs(b.actions) <= 1)


def closeness(g: float, v: float) -> float:
    """The selection score written from its definition, one point at a time: 1 − (V − G)/|V|,
    the gap below the envelope relative to |V| (eq. 4's G/V when V > 0); at V = 0 a return above,
    on or below the envelope scores +∞, 1 or −∞."""
    if v == 0:
        return math.inf if g > 0 else (1.0 if g == 0 else -math.inf)
    return 1.0 - (v - g) / abs(v)


# Small networks and a short envelope fit, for whichever algorithm reads them.
def _options(settings) -> list[str]:
    return [a for path, values in settings for a in ("--" + path.replace("_", "-"), *values)]


def small(name: str) -> list[str]:
    """`bail train` options that make a run of algorithm ``name`` small and quick: the settings
    its registration gives for that (``Algorithm.small``)."""
    return _options(algorithm(name).small)


@pytest.fixture
def fast_envelope():
    """Command-line options for a small, short envelope fit (BAIL's small settings of the envelope),
    so that end-to-end tests on tiny data stay fast (the default budget is 40 000 updates, at least
    4 000 before it can stop)."""
    return _options((path, values) for path, values in algorithm("bail").small if path.startswith("selection.envelope."))


def run_ok(argv, capsys):
    """Run the bail command; it must succeed. Returns its stdout."""
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 0, err
    return out


def run_user_error(argv, capsys):
    """Run the bail command; it must refuse with exit 2 and one line, no traceback. Returns stderr."""
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and err.startswith("bail: error:"), err
    assert "Traceback" not in err
    return err


@pytest.fixture
def script(capsys, monkeypatch):
    """Runs a script of the checkout, `script("experiments/x.py", *args)`, as `python
    experiments/x.py args` would but in this process, which has imported bail, JAX and matplotlib
    once (a fresh interpreter spends seconds on that for each run): returns a CompletedProcess with
    its exit status, stdout and stderr; check=True fails the test on a non-zero status."""
    def run(path: str, *args, check: bool = False) -> subprocess.CompletedProcess:
        file = Path(__file__).resolve().parents[1] / path
        with monkeypatch.context() as m:
            m.setattr(sys, "argv", [str(file), *map(str, args)])
            m.syspath_prepend(str(file.parent))
            capsys.readouterr()
            try:
                runpy.run_path(str(file), run_name="__main__")
                code = 0
            except SystemExit as e:
                if e.code is None or isinstance(e.code, int):
                    code = e.code or 0
                else:  # python prints any other exit value to stderr and exits with 1
                    print(e.code, file=sys.stderr)
                    code = 1
            out, err = capsys.readouterr()
        if check:
            assert code == 0, err
        return subprocess.CompletedProcess(file, code, out, err)
    return run
