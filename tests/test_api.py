"""bail.fit: training from Python on a Batch in memory, a file, or the shipped batch."""

import json
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from conftest import hopper_like_batch

import bail
from bail.cli import main
from bail.data import save_batch
from bail.errors import BailError

SETTINGS = dict(updates=40, eval_every=20, eval_episodes=1)


def test_fit_on_a_batch_in_memory_equals_bail_train_on_its_file(tmp_path, capsys):
    batch = hopper_like_batch(m=1200)
    result = bail.fit(batch, algo="bc", out=tmp_path / "memory", seed=3, bc={"batch_size": 50}, **SETTINGS)
    save_batch(batch, tmp_path / "b.h5")
    assert main(["train", "--dataset", str(tmp_path / "b.h5"), "--algo", "bc", "--seed", "3", "--bc.batch-size", "50",
                 "--updates", "40", "--eval-every", "20", "--episodes", "1", "--quiet",
                 "--out", str(tmp_path / "file")]) == 0
    capsys.readouterr()
    assert (tmp_path / "memory" / "metrics.csv").read_bytes() == (tmp_path / "file" / "metrics.csv").read_bytes()
    assert result.selected == 1200 and len(result.metrics) == 2
    assert result.policy(batch.observations[:4]).shape == (4, 3)
    recorded = json.loads((tmp_path / "memory" / "config.json").read_text())
    assert recorded["resolved_dataset"] == "<in-memory Batch>" and recorded["bc"]["batch_size"] == 50


def test_resuming_an_in_memory_run_needs_the_batch(tmp_path):
    batch = hopper_like_batch(m=600)
    bail.fit(batch, algo="bc", out=tmp_path / "r", **SETTINGS)
    with pytest.raises(BailError, match="pass the same batch again"):
        bail.fit(None, algo="bc", out=tmp_path / "r", resume=True, **SETTINGS)
    more = bail.fit(batch, algo="bc", out=tmp_path / "r", resume=True, **{**SETTINGS, "updates": 60})
    assert [row["update"] for row in more.metrics] == [20, 40, 60]


@pytest.mark.parametrize("bad, message", [
    (dict(data=3.5), "data must be a Batch"),
    (dict(bogus=1), "unknown key 'bogus'"),
    (dict(bc={"batch_sise": 5}), "batch_sise"),
    (dict(resume=True), "needs out"),
])
def test_bad_arguments_are_one_clear_error(bad, message):
    kwargs = {"data": hopper_like_batch(m=300), "algo": "bc", **SETTINGS, **bad}
    with pytest.raises(BailError, match=message):
        bail.fit(**kwargs)


def test_the_readme_example_runs_as_written(tmp_path, monkeypatch):
    readme = (Path(__file__).parent.parent / "README.md").read_text()
    block = re.search(r"## Python\n.*?```python\n(.*?)```", readme, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # its run directory (out=None) goes there
    scope: dict = {}
    exec(compile(block, "README.md", "exec"), scope)
    assert scope["result"].selected == 45_000  # ⌈0.25 · 180 000⌉ of the shipped batch
    assert scope["actions"].shape == (3, 3) and np.all(np.abs(scope["actions"]) <= 1)
    assert np.isfinite(scope["score"].mean)
    assert scope["result"].out.parent == tmp_path
