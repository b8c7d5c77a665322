"""Batch validation (docs/design.md §4.1): every batch that enters the library passes through here.

Each rejection is a ``DatasetError`` whose one-line message names the source, the key and
the problem, e.g. ``batch.h5: 'rewards' contains NaN or inf (first at row 17)``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from bail.data.batch import KEYS, Batch
from bail.errors import DatasetError
from bail.memory import aligned, aligned_empty

REQUIRED = ("observations", "actions", "rewards")
RANKS = {"observations": 2, "actions": 2, "rewards": 1, "next_observations": 2,
         "terminals": 1, "timeouts": 1}
FLAGS = ("terminals", "timeouts")
ACTION_TOL = 1e-5


def validate_batch(
    batch: Batch | Mapping[str, Any],
    source: str = "",
    obs_dim: int | None = None,
    act_low: float | np.ndarray | None = None,
    act_high: float | np.ndarray | None = None,
    clip_actions: bool = False,
) -> Batch:
    """Check a batch and return a normalised copy: float32 arrays, bool flags, filled defaults.

    ``batch`` is a ``Batch`` or a mapping of D4RL key -> array as read from a file (an optional
    ``"attrs"`` entry holds the metadata). ``observations``, ``actions`` and ``rewards`` are
    required; the rest are optional because other tools often omit them:

    - missing ``terminals`` / ``timeouts``: all False (episode ends are then inferred by
      ``Batch.episode_ends`` from observation discontinuities and the last index);
    - missing ``next_observations``: ``observations[i + 1]`` for ``i < m - 1``; the last row
      has no known successor, so it gets a copy of ``observations[m - 1]`` and, unless it is
      terminal, is marked a timeout (the data was cut there). Observation discontinuities
      cannot be seen then, so episode ends come only from the flags.

    With env information, ``obs_dim`` must match the observation width and actions must lie in
    ``[act_low, act_high]`` (tolerance 1e-5); out-of-bound actions are an error unless
    ``clip_actions``, which clips them and warns. Raises ``DatasetError`` on any problem.
    Arrays already of the right dtype and 64-byte aligned are not copied, so the result may
    share memory with the input; the others are copied into aligned buffers, so that the float
    arrays can become device arrays without a copy (``bail.memory``).
    """
    where = source or "batch"
    raw, attrs = _raw_arrays(batch)
    arrays = _checked_arrays(where, raw)
    out = _finite_floats(where, arrays)
    m = len(out["observations"])
    for key in FLAGS:
        out[key] = _flags(where, key, arrays.get(key), m)
    _fill_next_observations(where, out)
    obs = out["observations"]
    if obs_dim is not None and obs.shape[1] != obs_dim:
        raise DatasetError(f"{where}: 'observations' have dim {obs.shape[1]} but the env's "
                           f"observation space has dim {obs_dim}")
    if act_low is not None or act_high is not None:
        out["actions"] = _check_actions(where, out["actions"], act_low, act_high, clip_actions)
    return Batch(**out, attrs=attrs)


def _raw_arrays(batch: Batch | Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``({key: value or None} for every D4RL key, a copy of the attrs)`` of a Batch or a mapping."""
    if isinstance(batch, Batch):
        return {k: getattr(batch, k) for k in KEYS}, dict(batch.attrs)
    return {k: batch.get(k) for k in KEYS}, dict(batch.get("attrs") or {})


def _checked_arrays(where: str, raw: dict[str, Any]) -> dict[str, np.ndarray]:
    """The given values as numeric arrays of the right rank, all with the same (non-zero) number of
    rows and no zero-width columns; the required keys must be there."""
    missing = [k for k in REQUIRED if raw[k] is None]
    if missing:
        raise DatasetError(f"{where}: missing required key(s) {', '.join(map(repr, missing))}")

    arrays = {k: _numeric(where, k, v) for k, v in raw.items() if v is not None}
    for key, arr in arrays.items():
        if arr.ndim != RANKS[key]:
            raise DatasetError(f"{where}: {key!r} must be {RANKS[key]}-D, got shape {arr.shape}")
    m = len(arrays["observations"])
    for key, arr in arrays.items():
        if len(arr) != m:
            raise DatasetError(f"{where}: length mismatch: {key!r} has {len(arr)} rows, "
                               f"'observations' has {m}")
        if arr.ndim == 2 and arr.shape[1] == 0:
            raise DatasetError(f"{where}: {key!r} has zero columns, shape {arr.shape}")
    if m == 0:
        raise DatasetError(f"{where}: empty batch ('observations' has 0 rows)")
    return arrays


def _finite_floats(where: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every array but the flags as aligned float32, which must all be finite."""
    # Aligned float32 arrays are used as they are, and become zero-copy device arrays (bail.memory).
    out = {k: aligned(arrays[k], np.float32) for k in arrays if k not in FLAGS}
    for key, arr in out.items():
        bad = ~np.isfinite(arr)
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise DatasetError(f"{where}: {key!r} contains NaN or inf (first at row {row}; "
                               "values beyond float32 range count as inf)")
    return out


def _fill_next_observations(where: str, out: dict[str, np.ndarray]) -> None:
    """Check ``out``'s next_observations against its observations or, if it has none, fill them in
    (``observations[i + 1]``, the last row's own) and mark the last row a timeout unless terminal."""
    obs = out["observations"]
    if "next_observations" not in out:
        out["next_observations"] = nxt = aligned_empty(obs.shape, np.float32)
        nxt[:-1], nxt[-1] = obs[1:], obs[-1]
        out["timeouts"][-1] |= not out["terminals"][-1]
    elif out["next_observations"].shape != obs.shape:
        raise DatasetError(f"{where}: 'next_observations' has shape "
                           f"{out['next_observations'].shape}, 'observations' has {obs.shape}")


def _numeric(where: str, key: str, value: Any) -> np.ndarray:
    """``value`` as an ndarray of real numbers or bools; object, string and complex arrays fail."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        raise DatasetError(f"{where}: {key!r} has non-numeric dtype {arr.dtype} "
                           "(expected float, int or bool)")
    return arr


def _flags(where: str, key: str, arr: np.ndarray | None, m: int) -> np.ndarray:
    """Bool flags from bool or 0/1 numbers; a missing key gives all False."""
    if arr is None:
        return np.zeros(m, dtype=bool)
    if arr.dtype == bool:
        return arr.copy()
    bad = (arr != 0) & (arr != 1)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise DatasetError(f"{where}: {key!r} must hold 0/1 or bool values, found {arr[row]!r} "
                           f"at row {row}")
    return arr == 1


def _check_actions(where: str, actions: np.ndarray, low: Any, high: Any, clip: bool) -> np.ndarray:
    """Actions within the declared bounds, clipped (with a warning) only when asked."""
    dim = actions.shape[1]
    bounds = []
    for name, b, fill in (("low", low, -np.inf), ("high", high, np.inf)):
        b = np.full(dim, fill) if b is None else np.asarray(b, dtype=np.float64)
        if b.ndim > 1 or (b.ndim == 1 and len(b) != dim):
            raise DatasetError(f"{where}: 'actions' have dim {dim} but the env's action "
                               f"bounds ({name}) have shape {b.shape}")
        bounds.append(np.broadcast_to(b, (dim,)))
    lo, hi = bounds
    outside = (actions < lo - ACTION_TOL) | (actions > hi + ACTION_TOL)
    if not outside.any():
        return actions
    n, (row, col) = int(outside.any(axis=1).sum()), np.argwhere(outside)[0]
    problem = (f"'actions' outside the bounds [{lo[col]:g}, {hi[col]:g}] in {n} rows "
               f"(first: row {row}, column {col}, value {actions[row, col]:g})")
    if not clip:
        raise DatasetError(f"{where}: {problem}; pass clip_actions to clip them")
    warnings.warn(f"{where}: {problem}; clipped", stacklevel=3)
    return aligned(np.clip(actions, lo, hi), np.float32)
