"""Atomic file writes: a file on disk is either the old one or the complete new one."""

from __future__ import annotations

import contextlib
import json
import os
import stat
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bail.errors import BailError, WriteError


def atomic_write(path: str | Path, write: Callable[[Path], object],
                 error: type[BailError] = WriteError) -> None:
    """Run ``write(tmp)`` on a fresh temporary path next to ``path``, fsync it, rename it over.

    The file gets the mode of a normally created one (0o666 less the umask), also when
    ``write`` itself replaces ``tmp`` by a private file (safetensors writes ``-rw-------``).
    On any failure the temporary file is removed and ``path`` is left as it was; an OSError
    (no space left, a read-only directory) is re-raised as ``error`` naming the path.
    """
    path = Path(path)
    tmp = path.parent / f".{path.name}.{uuid.uuid4().hex[:12]}.tmp"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # Create tmp as open() would, to learn the usual mode without touching the process umask.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        try:
            mode = stat.S_IMODE(os.fstat(fd).st_mode)
        finally:
            os.close(fd)
        write(tmp)
        os.chmod(tmp, mode)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):  # e.g. its directory could not be made
            tmp.unlink(missing_ok=True)
        if isinstance(e, OSError):
            raise error(f"{path}: cannot write ({one_line(e)})") from e
        raise
    try:  # make the rename itself durable; not every filesystem allows fsync on a directory
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def check_writable(path: str | Path, directory: bool = False) -> None:
    """WriteError naming ``path`` unless bail can write it there: as a file (or, with
    ``directory``, as a directory to write files into), checked before any work so that a long
    fit or collection does not end in "cannot write".

    The path must not exist as the other kind, and its nearest existing ancestor must be a
    directory in which a file can be created: one is, and removed (root ignores permission bits,
    so only trying tells).
    """
    path = Path(path)
    if path.exists() and path.is_dir() != directory:
        kind = "a directory" if path.is_dir() else "a file"
        raise WriteError(f"{path}: is {kind}; give {'a directory' if directory else 'a file name'} here")
    parent = path if directory and path.exists() else path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise WriteError(f"{path}: cannot write there: {parent} is a file, not a directory")
    probe = parent / f".bail-probe.{uuid.uuid4().hex[:12]}"
    try:
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        probe.unlink()
    except OSError as e:
        raise WriteError(f"{path}: cannot write in {parent} ({one_line(e)})") from None


def write_text(path: str | Path, text: str) -> None:
    """Atomically replace ``path`` with ``text``."""
    atomic_write(path, lambda tmp: tmp.write_text(text))


def write_json(path: str | Path, obj: Any) -> None:
    """Atomically replace ``path`` with ``obj`` as indented JSON."""
    write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=json_default) + "\n")



def json_default(obj: Any) -> Any:
    """``json.dumps`` fallback for NumPy scalars and arrays, sets and paths (metadata holds them)."""
    if isinstance(obj, (np.generic, np.ndarray)):
        return obj.tolist()
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def plural(n: int, noun: str) -> str:
    """``n`` and ``noun``, with an ``s`` unless n is 1: "1 episode", "10 episodes"."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def one_line(e: BaseException) -> str:
    """An exception's message on one short line, for the CLI's one-line errors."""
    text = " ".join(str(e).split()) or type(e).__name__
    return text if len(text) <= 200 else text[:197] + "..."
