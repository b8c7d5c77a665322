"""Batch files (docs/design.md §5): HDF5 with D4RL keys, npz, and local Minari datasets by id.

No pickle anywhere: npz files are read with ``allow_pickle=False`` and metadata travels as
HDF5 attributes or JSON. Writes are atomic (temporary file in the same directory, fsync,
``os.replace``), so a failed write never leaves a partial file or clobbers a good one.
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from bail.data.batch import KEYS, Batch
from bail.data.minari_io import MINARI_PREFIX, read_minari
from bail.data.validate import validate_batch
from bail.errors import ConfigError, DatasetError
from bail.files import atomic_write, check_writable, json_default, one_line
from bail.memory import aligned_empty

HDF5_SUFFIXES = (".h5", ".hdf5")
NPZ_ATTRS_KEY = "attrs_json"


def load_batch(source: str | Path) -> Batch:
    """Read and validate a batch from ``"x.h5"`` / ``"x.hdf5"``, ``"x.npz"`` or ``"minari:<id>"``.

    Returns a validated ``Batch`` (float32 arrays, bool flags; see ``validate_batch`` for the
    defaults used when ``terminals``, ``timeouts`` or ``next_observations`` are missing).
    Unknown keys (e.g. D4RL ``infos/...``) are ignored. Minari ids are looked up only in local
    storage (``MINARI_DATASETS_PATH``), never downloaded. Any problem raises ``DatasetError``.
    """
    if isinstance(source, str) and source.startswith(MINARI_PREFIX):

        return validate_batch(read_minari(source[len(MINARI_PREFIX):]), source=source)
    path = Path(source)
    if path.is_dir():
        raise DatasetError(f"{path}: is a directory; a batch is a file (.h5, .hdf5 or .npz) or minari:<id>")
    reader = _by_suffix(path, {HDF5_SUFFIXES: _read_hdf5, (".npz",): _read_npz})
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    return validate_batch(reader(path), source=str(path))


def batch_header(source: str | Path) -> tuple[dict[str, Any], int | None, int | None]:
    """A batch's attributes and the widths of its observations and actions (None where an array is
    missing or not 2-d), read without loading its arrays, so that a sweep checks its batches
    against their envs before its first cell. A Minari dataset, or a file this cannot read, is
    loaded with ``load_batch`` (which names any problem)."""
    path = Path(source)
    try:
        if path.suffix.lower() in HDF5_SUFFIXES:
            with h5py.File(path, "r") as f:
                attrs = {k: _decode_attr(v) for k, v in f.attrs.items()}
                shapes: list[tuple[int, ...]] = [f[k].shape if isinstance(f.get(k), h5py.Dataset) else ()
                                                 for k in ("observations", "actions")]
        elif path.suffix.lower() == ".npz":
            with zipfile.ZipFile(path) as z:
                shapes = [_npy_shape(z, k) for k in ("observations", "actions")]
                attrs = {} if NPZ_ATTRS_KEY + ".npy" not in z.namelist() else _npz_attrs(
                    path, np.load(io.BytesIO(z.read(NPZ_ATTRS_KEY + ".npy")), allow_pickle=False))
        else:
            raise ValueError("not a batch file")
    except (OSError, ValueError, KeyError, TypeError, RuntimeError, zipfile.BadZipFile):
        batch = load_batch(source)
        return batch.attrs, batch.observations.shape[1], batch.actions.shape[1]
    obs, act = (int(s[1]) if len(s) == 2 else None for s in shapes)
    return attrs, obs, act


def _npy_shape(archive: zipfile.ZipFile, key: str) -> tuple[int, ...]:
    if key + ".npy" not in archive.namelist():
        return ()
    with archive.open(key + ".npy") as f:
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        return tuple(read(f)[0])


def save_batch(batch: Batch, path: str | Path, compression: str | None = "gzip",
               extra: dict[str, np.ndarray] | None = None) -> None:
    """Validate ``batch`` and write it atomically to ``path`` (.h5/.hdf5 or .npz).

    HDF5 files get one dataset per D4RL key (``compression`` with the shuffle filter; ``None``
    for none) and ``batch.attrs`` as attributes (dicts, lists and None as JSON strings).
    npz files hold the same keys plus the metadata as JSON in a 0-d string array
    ``attrs_json``; ``compression=None`` writes them uncompressed. ``extra`` arrays (one row per
    transition, names other than the D4RL keys) are written beside them; ``load_batch`` ignores
    them. Returns nothing.
    """
    path = Path(path)
    writer = _by_suffix(path, {HDF5_SUFFIXES: _write_hdf5, (".npz",): _write_npz})
    if compression not in (None, "gzip", "lzf"):
        raise ConfigError(f"unknown compression {compression!r} (expected 'gzip', 'lzf' or None)")
    batch = validate_batch(batch, source=str(path))
    extra = {k: np.asarray(v) for k, v in (extra or {}).items()}
    for key, arr in extra.items():
        if key in KEYS or key == NPZ_ATTRS_KEY or len(arr) != len(batch):
            raise ConfigError(f"extra array {key!r}: needs a name of its own and {len(batch)} rows")
    try:
        attrs = {k: _encode_attr(v) for k, v in batch.attrs.items()}
    except TypeError as e:
        raise DatasetError(f"{path}: metadata is not JSON-serialisable ({one_line(e)})") from e
    atomic_write(path, lambda tmp: writer(batch, attrs, tmp, compression, extra), error=DatasetError)


def check_new_dataset(path: str | Path, overwrite: bool = False, source: str | Path | None = None) -> None:
    """Raise, before any work, unless ``save_batch`` can write a new batch file at ``path``: a
    known format, a writable place, no file there unless ``overwrite`` (DatasetError), and never
    the batch ``source`` it is made from, even with ``overwrite``. Returns nothing."""
    path = Path(path)
    _by_suffix(path, {HDF5_SUFFIXES: _write_hdf5, (".npz",): _write_npz})
    check_writable(path)
    if source is not None and path.exists() and not str(source).startswith(MINARI_PREFIX) and Path(
            source).exists() and path.samefile(source):
        raise DatasetError(f"{path}: is the input batch; write the output to another file")
    if path.exists() and not overwrite:
        raise DatasetError(f"{path}: already exists; choose another --out or pass --overwrite to replace it")


def _by_suffix(path: Path, table: dict[tuple[str, ...], Callable]) -> Callable:
    """The reader or writer for ``path``'s extension, or DatasetError for an unknown one."""
    suffix = path.suffix.lower()
    for suffixes, fn in table.items():
        if suffix in suffixes:
            return fn
    raise DatasetError(f"{path}: unknown dataset format {suffix or '(no extension)'!r} "
                       "(expected .h5, .hdf5, .npz or minari:<id>)")




def _write_hdf5(batch: Batch, attrs: dict[str, Any], tmp: Path, compression: str | None,
                extra: dict[str, np.ndarray]) -> None:
    opts = {"compression": compression, "shuffle": True} if compression else {}
    with h5py.File(tmp, "w") as f:
        for key in KEYS:
            f.create_dataset(key, data=getattr(batch, key), **opts)
        for key, arr in extra.items():
            f.create_dataset(key, data=arr, **opts)
        f.attrs.update(attrs)


def _write_npz(batch: Batch, attrs: dict[str, Any], tmp: Path, compression: str | None,
               extra: dict[str, np.ndarray]) -> None:
    # Any, not ndarray: numpy 2.4's stub of savez would check the values against allow_pickle: bool
    arrays: dict[str, Any] = {key: getattr(batch, key) for key in KEYS} | extra
    arrays[NPZ_ATTRS_KEY] = np.array(json.dumps(batch.attrs, default=json_default))
    with open(tmp, "wb") as f:  # a file object, so numpy does not append ".npz" to the name
        (np.savez_compressed if compression else np.savez)(f, **arrays)


def available_memory() -> int | None:
    """Bytes of memory available to new allocations (Linux ``MemAvailable``), None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_fits_in_memory(path: Path, nbytes: int) -> None:
    """Raise DatasetError before reading if the arrays (twice: as stored and as validated float32
    copies) would not fit in the available memory, instead of being killed part-way."""
    available = available_memory()
    if available is not None and 2 * nbytes > available:
        raise DatasetError(f"{path}: loading needs about {2 * nbytes / 2**30:.1f} GiB but only "
                           f"{available / 2**30:.1f} GiB of memory is available")


def _read_hdf5(path: Path) -> dict[str, Any]:
    """The D4RL keys present in the file, plus its attributes decoded into ``"attrs"``."""
    try:
        with h5py.File(path, "r") as f:
            raw: dict[str, Any] = {}
            nodes = {key: f[key] for key in KEYS if key in f}
            for key, node in nodes.items():
                if not isinstance(node, h5py.Dataset):
                    raise DatasetError(f"{path}: {key!r} is an HDF5 group, not an array")
            check_fits_in_memory(path, sum(node.size * node.dtype.itemsize for node in nodes.values()))
            for key, node in nodes.items():
                raw[key] = _read_dataset(node)
            raw["attrs"] = {k: _decode_attr(v) for k, v in f.attrs.items()}
    except (OSError, RuntimeError, ValueError, KeyError, TypeError) as e:
        raise DatasetError(f"{path}: not a readable HDF5 file ({one_line(e)})") from e
    return raw


def _read_dataset(node: h5py.Dataset) -> Any:
    """A dataset's contents; numeric arrays are read straight into an aligned buffer
    (``bail.memory``), so that float32 data need no copy on their way to the device."""
    if node.ndim == 0 or node.size == 0 or node.dtype.kind not in "biuf":
        return node[()]
    out = aligned_empty(node.shape, node.dtype)
    node.read_direct(out)
    return out


def _read_npz(path: Path) -> dict[str, Any]:
    """The D4RL keys present in the archive, plus the ``attrs_json`` metadata as ``"attrs"``."""
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise DatasetError(f"{path}: not a readable npz file ({one_line(e)})") from e
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise DatasetError(f"{path}: not an npz archive (a single .npy array)")
    raw: dict[str, Any] = {}
    assert archive.zip is not None  # None only once the archive is closed
    check_fits_in_memory(path, sum(info.file_size for info in archive.zip.infolist()))
    with archive:
        for key in (*KEYS, NPZ_ATTRS_KEY):
            if key not in archive.files:
                continue
            try:
                raw[key] = archive[key]
            except ValueError as e:  # object arrays need pickle, which is refused
                raise DatasetError(f"{path}: {key!r} is an object array, which would need "
                                   f"pickle to load ({one_line(e)})") from e
            except (OSError, EOFError, zipfile.BadZipFile) as e:
                raise DatasetError(f"{path}: {key!r} is unreadable ({one_line(e)})") from e
    raw["attrs"] = _npz_attrs(path, raw.pop(NPZ_ATTRS_KEY, None))
    return raw


def _npz_attrs(path: Path, value: np.ndarray | None) -> dict[str, Any]:
    if value is None:
        return {}
    try:
        attrs = json.loads(str(value[()])) if value.ndim == 0 and value.dtype.kind == "U" else None
    except ValueError:
        attrs = None
    if not isinstance(attrs, dict):
        raise DatasetError(f"{path}: {NPZ_ATTRS_KEY!r} must be a 0-d string holding a JSON object")
    return attrs


def _encode_attr(value: Any) -> Any:
    """An HDF5 attribute value: str, bool and numbers as they are, anything else as JSON."""
    if isinstance(value, (str, bool, int, float, np.generic)):
        return value
    return json.dumps(value, default=json_default)


def _decode_attr(value: Any) -> Any:
    """Inverse of ``_encode_attr``: numpy values to Python ones, JSON objects/lists decoded."""
    if isinstance(value, (np.generic, np.ndarray)):
        value = value.tolist()
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if isinstance(value, str) and (value.startswith(("{", "[")) or value == "null"):
        try:
            return json.loads(value)
        except ValueError:
            pass
    return value
