"""Holding a batch in memory once: zero-copy device arrays on CPU, and freed memory handed back.

``jnp.asarray`` copies a NumPy array into a new device buffer (and, measured on a 176 MiB array,
raised the RSS by twice its size). XLA:CPU instead aliases a host buffer that is C-contiguous
and aligned to ``ALIGN`` bytes, so ``jax.device_put`` of such an array copies nothing. NumPy's
own large allocations are only 16-byte aligned, which is why batches are loaded into buffers
from ``aligned_empty``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from functools import cache

import jax
import numpy as np

ALIGN = 64  # bytes


def aligned_empty(shape: int | tuple[int, ...], dtype) -> np.ndarray:
    """An uninitialised C-contiguous array whose data start on an ``ALIGN``-byte boundary."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    raw = np.empty(nbytes + ALIGN, np.uint8)
    start = -raw.ctypes.data % ALIGN
    return raw[start:start + nbytes].view(dtype).reshape(shape)


def is_aligned(a: np.ndarray) -> bool:
    """True when ``a`` is C-contiguous and starts on an ``ALIGN``-byte boundary (or is empty)."""
    return a.flags.c_contiguous and (a.size == 0 or a.ctypes.data % ALIGN == 0)


def aligned(a, dtype=None) -> np.ndarray:
    """``a`` as a C-contiguous, ``ALIGN``-aligned array of ``dtype``: ``a`` itself when it already
    is one, otherwise a copy."""
    a = np.asarray(a, dtype)
    if is_aligned(a):
        return a
    out = aligned_empty(a.shape, a.dtype)
    out[...] = a
    return out


def aligned_rows(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The rows of ``a`` where ``mask`` is set, gathered straight into an aligned buffer."""
    out = aligned_empty((int(np.count_nonzero(mask)), *a.shape[1:]), a.dtype)
    return np.compress(mask, a, axis=0, out=out)


def to_device(a, dtype) -> jax.Array:
    """``a`` as a device array of ``dtype``, without a copy on CPU when ``a`` is already aligned.

    The result then shares ``a``'s memory (it keeps ``a`` alive), so it is for read-only training
    data: ``a`` must not be modified, nor the result donated, while it is in use. Anything else is
    copied once into an aligned buffer first.
    """
    return jax.device_put(aligned(a, dtype))


@cache
def _malloc_trim():
    """glibc's ``malloc_trim``, or None where the C library has none (macOS, musl)."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


def release_freed_memory() -> None:
    """Return freed heap memory to the operating system.

    Arrays of up to 32 MiB can come from glibc's heap and thread arenas rather than their own
    mappings; when they are freed, glibc keeps the pages, and the next stage's (or epoch's)
    temporaries, of other sizes, land beside them rather than in them. Called after each stage
    and envelope epoch that made such temporaries; it takes microseconds. A no-op where glibc
    is not the C library.
    """
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
