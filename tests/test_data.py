"""Tests for bail.data: Batch episode ends, validation, HDF5 / npz / Minari I/O (docs/design.md §4.1, 5)."""

from __future__ import annotations

import os
import warnings

import h5py
import numpy as np
import pytest
from conftest import hopper_like_batch

from bail.data import Batch, export_minari, load_batch, save_batch, validate_batch
from bail.data.batch import KEYS
from bail.errors import DatasetError, EnvError

ATTRS = {"env_id": "Hopper-v5", "agent": "ddpg", "noise": 0.5, "seed": 3, "steps": 1000,
         "flag": True, "stats": {"return_mean": 1.5, "lengths": [3, 4]}, "none": None,
         "tags": ["a", "b"]}


@pytest.fixture(autouse=True)
def minari_root(tmp_path_factory, monkeypatch):
    """Every test gets its own empty local Minari storage; nothing touches ~/.minari."""
    root = tmp_path_factory.mktemp("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def make_batch(lengths=(5, 3, 7, 4), obs_dim=4, act_dim=2, seed=0, attrs=None) -> Batch:
    """Episodes of the given lengths: continuous observations inside an episode, a fresh random
    start after each end; ends alternate terminal / timeout and the last one is a timeout."""
    rng = np.random.default_rng(seed)
    obs, nxt, term, tout = [], [], [], []
    for k, n in enumerate(lengths):
        o = rng.standard_normal((n + 1, obs_dim)).astype(np.float32)
        obs.append(o[:-1])
        nxt.append(o[1:])
        end = np.zeros(n, bool)
        end[-1] = True
        last = k == len(lengths) - 1
        term.append(end if (k % 2 == 0 and not last) else np.zeros(n, bool))
        tout.append(end if (k % 2 == 1 or last) else np.zeros(n, bool))
    m = sum(lengths)
    return Batch(observations=np.concatenate(obs), next_observations=np.concatenate(nxt),
                 actions=rng.uniform(-1, 1, (m, act_dim)).astype(np.float32),
                 rewards=rng.standard_normal(m).astype(np.float32),
                 terminals=np.concatenate(term), timeouts=np.concatenate(tout),
                 attrs=dict(ATTRS if attrs is None else attrs))


def assert_same(a: Batch, b: Batch) -> None:
    for key in KEYS:
        x, y = getattr(a, key), getattr(b, key)
        assert x.dtype == y.dtype, key
        np.testing.assert_array_equal(x, y, err_msg=key)


def as_dict(batch: Batch) -> dict[str, np.ndarray]:
    return {key: getattr(batch, key) for key in KEYS}


def ends_loop(batch: Batch) -> np.ndarray:
    """Reference: the plainest loop over docs/design.md §4.1's rule."""
    m = len(batch)
    out = np.zeros(m, bool)
    for i in range(m):
        out[i] = (batch.terminals[i] or batch.timeouts[i] or i == m - 1
                  or not np.array_equal(batch.next_observations[i], batch.observations[i + 1]))
    return out


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("name", ["b.h5", "b.hdf5", "b.npz", "B.H5"])
@pytest.mark.parametrize("compression", ["gzip", None])
def test_file_round_trip(tmp_path, name, compression):
    batch = make_batch()
    save_batch(batch, tmp_path / name, compression=compression)
    loaded = load_batch(tmp_path / name)
    assert_same(batch, loaded)
    assert loaded.observations.dtype == np.float32 and loaded.terminals.dtype == bool
    assert loaded.attrs == ATTRS
    assert loaded.env_id == "Hopper-v5"
    assert os.listdir(tmp_path) == [name]  # no temporary file left behind


def test_save_leaves_only_the_file(tmp_path):
    out = tmp_path / "sub" / "batch.h5"  # parent directories are created
    save_batch(make_batch(), out)
    save_batch(make_batch(seed=1), out)  # overwriting an existing file is fine
    assert os.listdir(out.parent) == ["batch.h5"]
    assert_same(load_batch(str(out)), make_batch(seed=1))


def test_hdf5_layout_is_d4rl_with_gzip_and_attributes(tmp_path):
    save_batch(make_batch(), tmp_path / "b.h5")
    with h5py.File(tmp_path / "b.h5", "r") as f:
        assert set(f.keys()) == set(KEYS)
        assert f["observations"].compression == "gzip" and f["observations"].shuffle
        assert f.attrs["env_id"] == "Hopper-v5" and f.attrs["seed"] == 3
        assert isinstance(f.attrs["stats"], str)  # dicts travel as JSON strings


def test_npz_has_no_pickle_and_json_attrs(tmp_path):
    save_batch(make_batch(), tmp_path / "b.npz")
    with np.load(tmp_path / "b.npz", allow_pickle=False) as z:
        assert set(z.files) == set(KEYS) | {"attrs_json"}
        assert z["attrs_json"].shape == () and z["attrs_json"].dtype.kind == "U"


def test_d4rl_file_from_plain_h5py_loads(tmp_path):
    """Keys only, no attributes, float64 arrays, 0/1 float flags, an extra infos group."""
    batch = make_batch()
    with h5py.File(tmp_path / "d4rl.hdf5", "w") as f:
        for key in ("observations", "actions", "rewards", "next_observations"):
            f.create_dataset(key, data=getattr(batch, key).astype(np.float64))
        f.create_dataset("terminals", data=batch.terminals.astype(np.float32))
        f.create_dataset("timeouts", data=batch.timeouts.astype(np.int64))
        f.create_dataset("infos/qpos", data=np.zeros((len(batch), 3)))
    loaded = load_batch(tmp_path / "d4rl.hdf5")
    assert_same(batch, Batch(**as_dict(loaded), attrs=ATTRS))
    assert loaded.attrs == {} and loaded.env_id is None


def test_missing_flags_default_false_and_ends_are_inferred(tmp_path):
    batch = make_batch()
    arrays = {k: v for k, v in as_dict(batch).items() if k not in ("terminals", "timeouts")}
    np.savez(tmp_path / "b.npz", **arrays)
    loaded = load_batch(tmp_path / "b.npz")
    assert not loaded.terminals.any() and not loaded.timeouts.any()
    np.testing.assert_array_equal(loaded.episode_ends(), batch.episode_ends())


def test_missing_next_observations_shift_and_last_row_timeout(tmp_path):
    batch = make_batch()
    arrays = {k: v for k, v in as_dict(batch).items() if k != "next_observations"}
    np.savez(tmp_path / "b.npz", **arrays)
    loaded = load_batch(tmp_path / "b.npz")
    np.testing.assert_array_equal(loaded.next_observations[:-1], batch.observations[1:])
    np.testing.assert_array_equal(loaded.next_observations[-1], batch.observations[-1])
    np.testing.assert_array_equal(loaded.terminals, batch.terminals)
    assert loaded.timeouts[-1] and (loaded.timeouts[:-1] == batch.timeouts[:-1]).all()
    np.testing.assert_array_equal(loaded.episode_ends(), batch.terminals | batch.timeouts)


# ---------------------------------------------------------------- episode ends


def test_episode_ends_match_a_plain_loop():
    rng = np.random.default_rng(7)
    for _ in range(20):
        m = int(rng.integers(1, 40))
        obs = rng.integers(0, 3, (m + 1, 2)).astype(np.float32)
        nxt = obs[1:].copy()
        jumps = rng.random(m) < 0.2
        nxt[jumps] += 10.0  # discontinuities
        batch = Batch(obs[:-1], np.zeros((m, 1), np.float32), np.zeros(m, np.float32), nxt,
                      rng.random(m) < 0.1, rng.random(m) < 0.1)
        np.testing.assert_array_equal(batch.episode_ends(), ends_loop(batch))
    assert ends_loop(make_batch()).sum() == 4
    np.testing.assert_array_equal(make_batch().episode_ends(), ends_loop(make_batch()))


def test_episode_ends_does_not_modify_flags():
    batch = make_batch()
    before = batch.terminals.copy(), batch.timeouts.copy()
    batch.episode_ends()
    np.testing.assert_array_equal(batch.terminals, before[0])
    np.testing.assert_array_equal(batch.timeouts, before[1])


# ---------------------------------------------------------------- Minari


def test_minari_dataset_written_by_minari_loads():
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer

    rng = np.random.default_rng(1)
    episodes = []
    for k, (n, terminated) in enumerate([(4, True), (6, False), (3, True)]):
        o = rng.standard_normal((n + 1, 3)).astype(np.float32)
        episodes.append(EpisodeBuffer(
            id=k, observations=o, actions=rng.uniform(-2, 2, (n, 1)).astype(np.float32),
            rewards=rng.standard_normal(n).astype(np.float32),
            terminations=np.eye(n, dtype=bool)[-1] & terminated,
            truncations=np.eye(n, dtype=bool)[-1] & (not terminated)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers("test/direct-v0", episodes, env="Pendulum-v1", author="A. Author",
                                           description="Three short\nPendulum episodes.", algorithm_name="random")
    batch = load_batch("minari:test/direct-v0")
    np.testing.assert_array_equal(
        batch.observations, np.concatenate([e.observations[:-1] for e in episodes]))
    np.testing.assert_array_equal(
        batch.next_observations, np.concatenate([e.observations[1:] for e in episodes]))
    np.testing.assert_array_equal(batch.actions, np.concatenate([e.actions for e in episodes]))
    np.testing.assert_array_equal(np.flatnonzero(batch.terminals), [3, 12])
    np.testing.assert_array_equal(np.flatnonzero(batch.timeouts), [9])
    assert batch.env_id == "Pendulum-v1"
    # bail info shows what Minari says of a dataset bail did not make
    from bail.info import describe_batch, format_description
    text = format_description(describe_batch(batch, "minari:test/direct-v0"))
    assert "  author          A. Author\n" in text and "  description     Three short Pendulum episodes." in text
    assert "  algorithm_name  random" in text


def test_export_minari_round_trip():
    batch = make_batch(obs_dim=11, act_dim=3)  # attrs say Hopper-v5: its spaces are used
    export_minari(batch, "test/export-v0")
    loaded = load_batch("minari:test/export-v0")
    assert_same(batch, loaded)
    assert loaded.attrs == ATTRS


def test_export_minari_marks_unflagged_ends_truncated():
    batch = make_batch(attrs={})
    batch.timeouts[:] = False
    batch.terminals[:] = False  # all ends now inferred: discontinuities and the last index
    export_minari(batch, "test/inferred-v0")
    loaded = load_batch("minari:test/inferred-v0")
    np.testing.assert_array_equal(loaded.episode_ends(), batch.episode_ends())
    np.testing.assert_array_equal(loaded.timeouts, batch.episode_ends())
    assert_same(Batch(**{**as_dict(loaded), "timeouts": batch.timeouts}), batch)


def test_export_minari_with_env_stores_spec():
    batch = make_batch(obs_dim=3, act_dim=1, attrs={"seed": 1})
    export_minari(batch, "test/pendulum-v0", env_id="Pendulum-v1")
    loaded = load_batch("minari:test/pendulum-v0")
    assert loaded.env_id == "Pendulum-v1" and loaded.attrs["seed"] == 1
    assert_same(batch, loaded)


def test_export_minari_errors():
    batch = make_batch(attrs={})
    export_minari(batch, "test/once-v0", env_id=None)
    with pytest.raises(DatasetError, match="already exists"):
        export_minari(batch, "test/once-v0")
    with pytest.raises(DatasetError, match="malformed Minari id"):
        export_minari(batch, "no version")
    with pytest.raises(EnvError, match="Nope-v9"):
        export_minari(batch, "test/nope-v0", env_id="Nope-v9")
    with pytest.raises(DatasetError, match=r"dim 4 .* dim 3"):
        export_minari(batch, "test/dims-v0", env_id="Pendulum-v1")


def test_export_minari_drops_unusable_env_hint_with_warning():
    batch = make_batch(attrs={"env_id": "RealRobot-v0"})
    with pytest.warns(UserWarning, match="RealRobot-v0"):
        export_minari(batch, "test/robot-v0")
    assert load_batch("minari:test/robot-v0").env_id == "RealRobot-v0"  # kept in the attrs


def test_unknown_minari_id_is_dataset_error(minari_root):
    with pytest.raises(DatasetError, match="minari:test/missing-v0.*no such dataset"):
        load_batch("minari:test/missing-v0")
    assert not (minari_root / "test").exists()


# ---------------------------------------------------------------- malformed input


def good_arrays() -> dict[str, np.ndarray]:
    return as_dict(make_batch())


def _drop(key):
    def edit(a):
        del a[key]
    return edit


def _set(key, fn):
    def edit(a):
        a[key] = fn(a[key])
    return edit


def _poke(key, value, index=(2,)):
    def edit(a):
        a[key] = a[key].copy()
        a[key][index] = value
    return edit


MALFORMED = {
    "missing observations": ("observations", "missing", _drop("observations")),
    "missing actions": ("actions", "missing", _drop("actions")),
    "missing rewards": ("rewards", "missing", _drop("rewards")),
    "length mismatch": ("actions", "length mismatch", _set("actions", lambda x: x[:-1])),
    "short flags": ("timeouts", "length mismatch", _set("timeouts", lambda x: x[1:])),
    "nan": ("rewards", "NaN", _poke("rewards", np.nan)),
    "inf": ("observations", "inf", _poke("observations", np.inf, (3, 1))),
    "next inf": ("next_observations", "inf", _poke("next_observations", -np.inf, (0, 0))),
    "string dtype": ("actions", "non-numeric", _set("actions", lambda x: x.astype(str))),
    "complex dtype": ("rewards", "non-numeric", _set("rewards", lambda x: x + 1j)),
    "rank obs": ("observations", "2-D", _set("observations", lambda x: x[:, 0])),
    "rank rewards": ("rewards", "1-D", _set("rewards", lambda x: x[:, None])),
    "rank actions": ("actions", "2-D", _set("actions", lambda x: x[:, :, None])),
    "scalar obs": ("observations", "2-D", _set("observations", lambda x: x[0, 0])),
    "bad flag value": ("terminals", "0/1", _set("terminals", lambda x: x * 2.0)),
    "next shape": ("next_observations", "shape", _set("next_observations", lambda x: x[:, :3])),
    "empty": ("observations", "empty", lambda a: a.update({k: v[:0] for k, v in a.items()})),
}


@pytest.mark.parametrize("case", MALFORMED, ids=list(MALFORMED))
@pytest.mark.parametrize("suffix", [".npz", ".h5"])
def test_malformed_files_raise_dataset_error(tmp_path, case, suffix):
    key, problem, edit = MALFORMED[case]
    arrays = good_arrays()
    edit(arrays)
    path = tmp_path / f"bad{suffix}"
    if suffix == ".npz":
        np.savez(path, **arrays)
    else:
        with h5py.File(path, "w") as f:
            for k, v in arrays.items():
                f.create_dataset(k, data=v.astype("S") if v.dtype.kind == "U" else v)
    with pytest.raises(DatasetError) as err:
        load_batch(path)
    message = str(err.value)
    assert f"bad{suffix}" in message and repr(key) in message and problem in message
    assert "\n" not in message


def test_object_array_npz_is_refused(tmp_path):
    arrays = good_arrays()
    actions = np.empty(len(arrays["actions"]), dtype=object)
    for i, a in enumerate(arrays["actions"]):
        actions[i] = list(a)
    arrays["actions"] = actions
    np.savez(tmp_path / "obj.npz", **arrays)  # numpy pickles object arrays
    with pytest.raises(DatasetError, match=r"obj\.npz: 'actions' is an object array"):
        load_batch(tmp_path / "obj.npz")


def test_truncated_hdf5_is_dataset_error(tmp_path):
    path = tmp_path / "batch.h5"
    save_batch(make_batch(lengths=(400, 300)), path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"batch\.h5: not a readable HDF5 file"):
        load_batch(path)


@pytest.mark.parametrize("name", ["garbage.h5", "garbage.npz", "empty.h5", "empty.npz"])
def test_garbage_and_empty_files_are_dataset_errors(tmp_path, name):
    n = 0 if name.startswith("empty") else 4096
    (tmp_path / name).write_bytes(np.random.default_rng(0).bytes(n))
    with pytest.raises(DatasetError, match=name.replace(".", r"\.")) as err:
        load_batch(tmp_path / name)
    assert "\n" not in str(err.value)


def test_truncated_npz_is_dataset_error(tmp_path):
    path = tmp_path / "batch.npz"
    save_batch(make_batch(lengths=(400, 300)), path)
    path.write_bytes(path.read_bytes()[:-200])
    with pytest.raises(DatasetError, match=r"batch\.npz"):
        load_batch(path)


def test_missing_path_and_unknown_extension(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        load_batch(tmp_path / "nope.h5")
    with pytest.raises(DatasetError, match="unknown dataset format '.csv'"):
        load_batch(tmp_path / "batch.csv")
    with pytest.raises(DatasetError, match="unknown dataset format"):
        save_batch(make_batch(), tmp_path / "batch.pkl")


def test_npz_attrs_must_be_a_json_object(tmp_path):
    np.savez(tmp_path / "b.npz", **good_arrays(), attrs_json=np.array("[1, 2]"))
    with pytest.raises(DatasetError, match="attrs_json"):
        load_batch(tmp_path / "b.npz")


# ---------------------------------------------------------------- validate_batch with env info


def test_validate_normalises_dtypes_and_accepts_int_flags():
    arrays = {k: v.astype(np.float64) for k, v in good_arrays().items()}
    arrays["terminals"] = arrays["terminals"].astype(np.int8)
    batch = validate_batch(arrays, source="mem")
    assert batch.observations.dtype == np.float32 and batch.rewards.dtype == np.float32
    assert batch.terminals.dtype == bool and batch.timeouts.dtype == bool
    assert_same(batch, Batch(**good_arrays()))


def test_actions_out_of_bounds():
    batch = make_batch()
    batch.actions[5, 1] = 1.5
    with pytest.raises(DatasetError, match=r"env: 'actions' outside .* row 5, column 1"):
        validate_batch(batch, source="env", act_low=-1.0, act_high=1.0)
    with pytest.warns(UserWarning, match="clipped"):
        clipped = validate_batch(batch, act_low=-1.0, act_high=1.0, clip_actions=True)
    assert clipped.actions.max() == 1.0 and batch.actions[5, 1] == 1.5  # input untouched
    batch.actions[5, 1] = 1.0 + 5e-6  # within tolerance: accepted as is
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        validate_batch(batch, act_low=np.full(2, -1.0), act_high=np.ones(2))
    with pytest.raises(DatasetError, match="'actions' have dim 2"):
        validate_batch(batch, act_low=-np.ones(3), act_high=np.ones(3))


def test_obs_dim_mismatch_names_both_dims():
    with pytest.raises(DatasetError, match=r"'observations' have dim 4 .* dim 11"):
        validate_batch(make_batch(), source="b.h5", obs_dim=11)
    validate_batch(make_batch(), obs_dim=4)


# ---------------------------------------------------------------- atomic writes


@pytest.mark.parametrize("name", ["good.h5", "good.npz"])
def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch, name):
    path = tmp_path / name
    save_batch(make_batch(), path)
    before = path.read_bytes()

    real_create, _real_savez = h5py.Group.create_dataset, np.savez_compressed

    def failing_create(self, key, *args, **kwargs):
        if key == "rewards":
            raise RuntimeError("disk on fire")
        return real_create(self, key, *args, **kwargs)

    def failing_savez(file, **arrays):
        file.write(b"PK\x03\x04 partial")
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(h5py.Group, "create_dataset", failing_create)
    monkeypatch.setattr(np, "savez_compressed", failing_savez)
    with pytest.raises(RuntimeError, match="disk on fire"):
        save_batch(make_batch(seed=5), path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == [name]
    monkeypatch.undo()
    assert_same(load_batch(path), make_batch())


def test_os_error_during_write_is_dataset_error(tmp_path, monkeypatch):
    def no_space(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", no_space)
    with pytest.raises(DatasetError, match="b.npz: cannot write"):
        save_batch(make_batch(), tmp_path / "b.npz")
    assert os.listdir(tmp_path) == []


def test_invalid_batch_is_not_written(tmp_path):
    batch = make_batch()
    batch.rewards[0] = np.nan
    with pytest.raises(DatasetError, match="'rewards' contains NaN"):
        save_batch(batch, tmp_path / "b.h5")
    assert not (tmp_path / "b.h5").exists()


def test_batch_larger_than_memory_is_refused_before_reading(tmp_path, monkeypatch):
    import bail.data.io as io_mod
    b = hopper_like_batch(m=50)
    for name in ("big.h5", "big.npz"):
        save_batch(b, tmp_path / name)
        monkeypatch.setattr(io_mod, "available_memory", lambda: 1000)
        with pytest.raises(DatasetError, match="memory is available"):
            load_batch(tmp_path / name)
        monkeypatch.setattr(io_mod, "available_memory", lambda: None)
        assert len(load_batch(tmp_path / name)) == len(b)
