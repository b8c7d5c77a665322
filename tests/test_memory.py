"""bail.memory: aligned buffers, zero-copy device arrays, and the data paths that use them."""

import gc
import os

import jax
import numpy as np
import pytest

from bail.data import Batch
from bail.data.io import load_batch, save_batch
from bail.data.validate import validate_batch
from bail.envelope import fit_envelope
from bail.envelope.fit import _epoch
from bail.memory import (
    ALIGN,
    _malloc_trim,
    aligned,
    aligned_empty,
    aligned_rows,
    is_aligned,
    release_freed_memory,
    to_device,
)


@pytest.mark.parametrize("shape", [0, 1, 7, (3, 5), (1000, 11), (0, 4)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int32, np.uint8])
def test_aligned_empty(shape, dtype):
    a = aligned_empty(shape, dtype)
    assert a.shape == ((shape,) if isinstance(shape, int) else shape)
    assert a.dtype == dtype and is_aligned(a) and (a.size == 0 or a.ctypes.data % ALIGN == 0)
    a[...] = 1  # writable, and exactly as large as asked
    assert a.nbytes == np.dtype(dtype).itemsize * int(np.prod(shape))


def test_aligned_copies_only_when_needed():
    a = aligned_empty((100, 3), np.float32)
    a[...] = np.arange(300).reshape(100, 3)
    assert aligned(a, np.float32) is a
    b = aligned(a, np.float64)  # another dtype: a converted copy
    assert b is not a and is_aligned(b) and b.dtype == np.float64 and np.array_equal(a, b)
    odd = np.arange(301, dtype=np.float32)[1:]  # 4 bytes past an allocation: never aligned
    assert not is_aligned(odd)
    c = aligned(odd)
    assert is_aligned(c) and np.array_equal(c, odd)
    strided = np.arange(20, dtype=np.float32).reshape(4, 5)[:, ::2]
    assert np.array_equal(aligned(strided), strided) and is_aligned(aligned(strided))


def test_to_device_shares_aligned_memory_on_cpu():
    rng = np.random.default_rng(0)
    a = aligned(rng.normal(size=(5000, 11)).astype(np.float32))
    expected = a.copy()
    d = to_device(a, np.float32)
    if jax.default_backend() == "cpu":
        assert d.unsafe_buffer_pointer() == a.ctypes.data  # no copy
    del a
    gc.collect()
    junk = [np.full((5000, 11), np.nan, np.float32) for _ in range(4)]  # reuse freed memory, if any was
    assert np.array_equal(np.asarray(d), expected) and len(junk) == 4
    # Unaligned input or another dtype: a copy with the same values.
    src = np.arange(1, 302, dtype=np.float64)[1:]
    d2 = to_device(src, np.float32)
    assert d2.dtype == np.float32 and np.array_equal(np.asarray(d2), src.astype(np.float32))
    assert to_device(np.arange(10), np.int32).dtype == np.int32


def test_aligned_rows():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(1000, 7)).astype(np.float32)
    for mask in (rng.random(1000) < 0.25, np.zeros(1000, bool), np.ones(1000, bool)):
        rows = aligned_rows(a, mask)
        assert is_aligned(rows) and np.array_equal(rows, a[mask])
    assert np.array_equal(aligned_rows(a[:, 0], a[:, 0] > 0), a[a[:, 0] > 0, 0])


def _rss_bytes():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024  # kB
    pytest.skip("no VmRSS in /proc/self/status")


@pytest.mark.skipif(_malloc_trim() is None or not os.path.exists("/proc/self/status"),
                    reason="needs glibc's malloc_trim and Linux's /proc")
def test_release_freed_memory_returns_freed_heap_pages_and_keeps_live_data():
    # 640 freed 100 kB arrays (below glibc's 128 kB mmap threshold: heap chunks) with a live 4 kB
    # array after each, so the holes cannot be handed back by trimming the top of the heap: only
    # malloc_trim returns them. The docstring promises the freed memory goes back to the OS.
    freed, live = [], []
    for i in range(640):
        freed.append(np.full(100_000 // 8, float(i)))
        live.append(np.full(512, float(i)))
    saved = [a.copy() for a in live]
    freed_bytes = sum(a.nbytes for a in freed)
    del freed
    before = _rss_bytes()
    release_freed_memory()
    after = _rss_bytes()
    assert before - after > 0.5 * freed_bytes, (before - after) / 2**20
    assert all(np.array_equal(a, b) for a, b in zip(live, saved))


def _batch(m=500, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(m + 1, 4))
    return Batch(obs[:-1], rng.uniform(-1, 1, (m, 2)), rng.normal(size=m), obs[1:], np.zeros(m, bool),
                 np.arange(m) % 100 == 99, {})


@pytest.mark.parametrize("suffix", [".h5", ".npz"])
def test_loaded_batches_are_aligned(tmp_path, suffix):
    path = tmp_path / f"b{suffix}"
    save_batch(_batch(), path)
    batch = load_batch(path)
    for key in ("observations", "actions", "rewards", "next_observations"):
        assert is_aligned(getattr(batch, key)) and getattr(batch, key).dtype == np.float32
    np.testing.assert_array_equal(batch.observations, _batch().observations.astype(np.float32))


def test_validate_aligns_without_next_observations():
    b = _batch()
    v = validate_batch({"observations": b.observations, "actions": b.actions, "rewards": b.rewards})
    assert is_aligned(v.next_observations) and is_aligned(v.observations)
    np.testing.assert_array_equal(v.next_observations[:-1], v.observations[1:])
    np.testing.assert_array_equal(v.next_observations[-1], v.observations[-1])


def test_fit_envelope_reuses_its_compiled_epoch_and_returns_fitted_values():
    b = validate_batch(_batch(2000, seed=3))
    G = np.random.default_rng(4).normal(size=2000)
    first = fit_envelope(b.observations, G, seed=0, batch_size=100, max_epochs=2, patience=9)
    compiled = _epoch._cache_size()
    second = fit_envelope(b.observations, G, seed=1, batch_size=100, max_epochs=2, patience=9)
    assert _epoch._cache_size() == compiled  # same shapes and config: no new compilation
    for env in (first, second):
        np.testing.assert_array_equal(env.fitted_values, env.values(b.observations))
    assert not np.array_equal(first.fitted_values, second.fitted_values)
