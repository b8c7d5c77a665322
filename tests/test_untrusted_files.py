"""No file the project loads can execute code: pickle payloads in every input slot are refused."""

import pickle

import h5py
import numpy as np
import pytest

from bail.cli import main
from bail.data import Batch, load_batch
from bail.errors import DatasetError


class _Payload:
    """Unpickling this object would create the marker file: proof that code ran."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def _safety_batch():
    rng = np.random.default_rng(0)
    m = 50
    obs = rng.normal(size=(m + 1, 3)).astype(np.float32)
    return Batch(obs[:-1], rng.uniform(-1, 1, (m, 2)).astype(np.float32), rng.normal(size=m).astype(np.float32),
                 obs[1:], np.zeros(m, bool), np.zeros(m, bool))


@pytest.mark.parametrize("slot", ["observations", "actions", "rewards", "next_observations",
                                  "terminals", "timeouts", "attrs_json"])
def test_pickle_payload_in_npz_is_refused_without_running(tmp_path, slot):
    marker = tmp_path / "code-ran"
    b = _safety_batch()
    arrays = {k: getattr(b, k) for k in ("observations", "actions", "rewards", "next_observations",
                                         "terminals", "timeouts")}
    arrays[slot] = np.array([_Payload(marker)] * 50, dtype=object)
    path = tmp_path / "evil.npz"
    np.savez(path, **arrays)  # numpy pickles object arrays when saving
    with pytest.raises(DatasetError, match=slot):
        load_batch(path)
    assert not marker.exists()


def test_pickle_bytes_in_hdf5_are_data_not_code(tmp_path):
    marker = tmp_path / "code-ran"
    b = _safety_batch()
    path = tmp_path / "evil.h5"
    with h5py.File(path, "w") as f:
        for k in ("observations", "actions", "next_observations", "terminals", "timeouts"):
            f[k] = getattr(b, k)
        f["rewards"] = np.void(pickle.dumps(_Payload(marker)))  # an opaque blob holding a pickle
        f.attrs["payload"] = np.void(pickle.dumps(_Payload(marker)))
    with pytest.raises(DatasetError, match="rewards"):
        load_batch(path)
    assert not marker.exists()


def _user_error(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_pickled_checkpoint_is_refused_without_running(tmp_path, capsys):
    marker = tmp_path / "code-ran"
    run = tmp_path / "run"
    run.mkdir()
    (run / "policy.safetensors").write_bytes(pickle.dumps(_Payload(marker)))
    _user_error(["evaluate", "--policy", str(run), "--env", "Hopper-v5"], capsys)
    assert not marker.exists()
