"""A new algorithm is one module: this file alone defines one (its config, program and policy),
registers it, and runs it through the public entry points: `bail train --algo toy`, `--resume`,
`bail evaluate`, a `bail sweep` cell and a `bail report` row. No other file names it."""

import json
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import run_ok, run_user_error

import bail.evaluations
import bail.train
from bail.algos.registry import Algorithm, register, unregister
from bail.cli import main
from bail.loop import Program
from bail.nets import load_tensors, save_tensors


@dataclass(frozen=True)
class ToyConfig:
    """The toy's settings: ``[toy]``.

    Attributes:
        rate: step size towards each minibatch's mean action
        batch_size: minibatch size
    """

    rate: float = 0.1
    batch_size: int = 32


@dataclass
class MeanPolicy:
    """Acts with one fixed action whatever the observation."""

    action: np.ndarray
    obs_dim: int

    def __call__(self, obs):
        return np.broadcast_to(self.action, (*np.shape(obs)[:-1], len(self.action))).copy()

    def save(self, path, metadata=None):
        save_tensors(path, {"action": self.action, "obs_dim": np.asarray([self.obs_dim])}, metadata or {})

    @classmethod
    def load(cls, path):
        tensors, _ = load_tensors(path)
        return cls(tensors["action"], int(tensors["obs_dim"][0]))


def mean_action_program(config, batch, act_low, act_high, selection) -> Program:
    """a ← a + rate·(mean of a minibatch's actions − a), n times per stretch."""
    y = jnp.asarray(batch.actions)
    obs_dim = batch.observations.shape[1]

    def init(key):
        return jnp.zeros(y.shape[1], jnp.float32)

    def run(state, key, y, n):
        def step(a, k):
            target = y[jax.random.randint(k, (config.toy.batch_size,), 0, y.shape[0])].mean(0)
            return a + config.toy.rate * (target - a), jnp.mean((target - a) ** 2)
        state, losses = jax.lax.scan(step, state, jax.random.split(key, n))
        return state, {"toy_loss": losses.mean()}

    return Program(init, run, lambda a: MeanPolicy(np.asarray(a), obs_dim), (y,), ("toy_loss",))


@pytest.fixture
def toy():
    register(Algorithm("toy", "Toy mean action", (("toy", ToyConfig),), mean_action_program, MeanPolicy))
    yield
    unregister("toy")


ARGS = ["--algo", "toy", "--updates", "40", "--eval-every", "20", "--episodes", "1", "--quiet", "--toy.rate", "0.5"]


def test_a_toy_algorithm_trains_resumes_evaluates_and_sweeps(toy, tiny_h5, tmp_path, capsys, monkeypatch):
    ref, killed = tmp_path / "ref", tmp_path / "killed"
    out = run_ok(["train", "--dataset", str(tiny_h5), "--out", str(ref), *ARGS], capsys)
    assert "after 40 updates" in out
    stored = json.loads((ref / "config.json").read_text())
    assert stored["algo"] == "toy" and stored["toy"] == {"rate": 0.5, "batch_size": 32}
    assert not {"bc", "selection", "bcq"} & set(stored)
    policy = MeanPolicy.load(ref / "policy.safetensors")
    assert np.all(np.abs(policy.action) < 0.5)  # the batch's actions are uniform in [-1, 1]
    # its settings are options with their defaults; another algorithm's are refused
    assert main(["train", "--help"]) == 0 and "--toy.rate" in capsys.readouterr().out
    assert "--toy.rate is not a setting of --algo bc" in run_user_error(
        ["train", "--dataset", str(tiny_h5), "--algo", "bc", "--toy.rate", "1", "--out", str(tmp_path / "x")], capsys)
    # killed at its second evaluation, resumed: the same bits
    real = bail.evaluations.evaluate
    calls = []
    monkeypatch.setattr(bail.evaluations, "evaluate", lambda *a, **k: calls.append(1) or (
        (_ for _ in ()).throw(KeyboardInterrupt) if len(calls) == 2 else real(*a, **k)))
    assert main(["train", "--dataset", str(tiny_h5), "--out", str(killed), *ARGS]) == 130
    monkeypatch.setattr(bail.evaluations, "evaluate", real)
    run_ok(["train", "--resume", "--out", str(killed), "--quiet"], capsys)
    for name in ("metrics.csv", "config.json", "policy.safetensors"):
        assert (killed / name).read_bytes() == (ref / name).read_bytes(), name
    # bail evaluate replays the last evaluation
    last = (ref / "metrics.csv").read_text().splitlines()[-1].split(",")
    assert f"return {float(last[1]):.1f}" in run_ok(["evaluate", "--policy", str(ref)], capsys)
    # a sweep cell and a report row
    sweep_file = tmp_path / "toy.toml"
    sweep_file.write_text(f'name = "toy"\nalgos = ["toy", "bc"]\nseeds = [0]\n[train]\nupdates = 40\n'
                          f'eval_every = 20\neval_episodes = 1\n[train.toy]\nrate = 0.5\n[train.bc]\nhidden = [32]\n'
                          f'[[batches]]\nenv = "Hopper-v5"\nname = "tiny"\ndataset = "{tiny_h5}"\n')
    run_ok(["sweep", "--config", str(sweep_file), "--out", str(tmp_path / "sweep")], capsys)
    cell = tmp_path / "sweep" / "runs" / "tiny" / "toy" / "s0"
    assert (cell / "metrics.csv").read_bytes() == (ref / "metrics.csv").read_bytes()
    run_ok(["report", str(tmp_path / "sweep")], capsys)
    table = Path(tmp_path / "sweep" / "report" / "table1.md").read_text()
    assert "toy" in table and f"{float(last[1]):.1f}" in table
