"""Configuration dataclasses as nested tables: fields, help text, checked overrides, TOML files.

Every setting of a run lives in a frozen dataclass (``TrainConfig`` and the ``SelectionConfig``,
``EnvelopeConfig``, ``BCConfig``, ... nested in it). This module walks those dataclasses, so that
the command line (``bail train --bc.batch-size 256``), run files (``bail train --config run.toml``)
and sweep files (``[train]``, ``[variants]``) reach every field without a second list of names:
a field added to a dataclass appears everywhere. A field's help text is its entry in the class
docstring's ``Attributes:`` section, which also names the setting's source (paper, authors' code,
our choice).
"""

from __future__ import annotations

import functools
import inspect
import json
import re
import sys
import types
import typing
from dataclasses import dataclass, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

from bail.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


@dataclass(frozen=True)
class ConfigField:
    """One leaf setting of a (nested) config dataclass.

    Attributes:
        path: dotted name from the top dataclass, e.g. ``selection.envelope.K``
        type: its resolved annotation, e.g. ``int``, ``float | None``, ``tuple[int, ...]``
        default: the value in the default config
        help: its entry in the docstring of the dataclass that declares it ("" if none)
        choices: the values it may take, where the dataclass names them (its field's
            ``metadata["choices"]``); None: any value of its type
    """

    path: str
    type: Any
    default: Any
    help: str
    choices: tuple[Any, ...] | None = None


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """``{field name: text}`` from the ``Attributes:`` section of ``cls``'s docstring
    (Google style: ``name: text`` lines, continuation lines indented deeper)."""
    doc = inspect.cleandoc(cls.__doc__ or "")
    lines = doc.splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "Attributes:")
    except StopIteration:
        return {}
    docs: dict[str, str] = {}
    name, indent = None, None
    for line in lines[start + 1:]:
        if not line.strip():
            continue
        depth = len(line) - len(line.lstrip())
        if indent is None:
            indent = depth
        if depth < indent:
            break
        m = re.match(r"\s*(\w+):\s*(.*)", line)
        if depth == indent and m:
            name = m.group(1)
            docs[name] = m.group(2).strip()
        elif name is not None:
            docs[name] = f"{docs[name]} {line.strip()}".strip()
    return docs


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _nested(tp: Any) -> bool:
    return isinstance(tp, type) and is_dataclass(tp)


def config_fields(cls: type, prefix: str = "") -> list[ConfigField]:
    """The leaf fields of dataclass ``cls`` and of the dataclasses nested in it, in declaration
    order, with dotted paths."""
    out: list[ConfigField] = []
    hints, docs, default = _hints(cls), field_docs(cls), cls()
    for f in fields(cls):
        tp, value = hints[f.name], getattr(default, f.name)
        if _nested(tp):
            out.extend(config_fields(tp, f"{prefix}{f.name}."))
        else:
            out.append(ConfigField(f"{prefix}{f.name}", tp, value, docs.get(f.name, ""), f.metadata.get("choices")))
    return out


def table_keys(cls: type) -> tuple[str, ...]:
    """The keys a table describing ``cls`` may hold (its field names)."""
    return tuple(f.name for f in fields(cls))


def strip_optional(tp: Any) -> tuple[Any, bool]:
    """(the type without None, whether None is allowed)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], len(args) < len(typing.get_args(tp))
    return tp, False


def type_name(tp: Any) -> str:
    """A user-facing name for a field type: "integer", "list of integers", ..."""
    base, optional = strip_optional(tp)
    if typing.get_origin(base) is tuple:
        name = f"list of {type_name(typing.get_args(base)[0])}s"
    else:
        name = {bool: "boolean", int: "integer", float: "number", str: "string"}.get(base, str(base))
    return name + (" (or none)" if optional else "")


def check_value(path: str, tp: Any, value: Any, where: str = "") -> Any:
    """``value`` converted to field type ``tp`` (an int for a float, a list for a tuple), or
    ConfigError naming ``path`` and the expected type."""
    base, optional = strip_optional(tp)
    if value is None and optional:
        return None
    ok, out = False, value
    if base is bool:
        ok = isinstance(value, bool)
    elif base is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif base is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        out = float(value) if ok else value
    elif base is str:
        ok = isinstance(value, str)
    elif typing.get_origin(base) is tuple:
        item = typing.get_args(base)[0]
        if isinstance(value, (list, tuple)):
            try:
                out = tuple(check_value(path, item, v) for v in value)
                ok = True
            except ConfigError:
                ok = False
    if not ok:
        name = type_name(tp)
        article = "an" if name[0] in "aeiou" else "a"
        raise ConfigError(f"{where + ': ' if where else ''}{path} must be {article} {name}, got {value!r}")
    return out


def check_ranges(config: Any, prefix: str = "", positive: tuple[str, ...] = (), nonnegative: tuple[str, ...] = (),
                 unit: tuple[str, ...] = ()) -> None:
    """Raise ConfigError naming the first field of ``config`` outside its range: ``positive``
    (> 0, every entry of a tuple), ``nonnegative`` (≥ 0) or ``unit`` (in (0, 1]). None passes: it
    stands for a value derived elsewhere. NaN fails every range."""
    rules = ((positive, lambda x: x > 0, "positive"), (nonnegative, lambda x: x >= 0, "non-negative"),
             (unit, lambda x: 0 < x <= 1, "in (0, 1]"))
    for names, ok, what in rules:
        for name in names:
            value = getattr(config, name)
            if not all(x is None or ok(x) for x in (value if isinstance(value, tuple) else (value,))):
                raise ConfigError(f"{prefix}{name} must be {what}, got {format_default(value)}")


def apply_overrides(config: Any, overrides: dict[str, Any], where: str = "config",
                    allowed: tuple[str, ...] | None = None, _prefix: str = "") -> Any:
    """``config`` (a dataclass instance) with the values of the nested table ``overrides``.

    Keys are field names (``allowed``, default every field, at the top level); a nested
    dataclass takes a table of its own fields. Unknown keys, a table where a value belongs (or
    the reverse) and values of the wrong type raise ConfigError naming the key, its table
    ``where`` and the allowed keys.
    """
    if not isinstance(overrides, dict):
        raise ConfigError(f"{where}: {_prefix.rstrip('.') or 'the configuration'} must be a table")
    cls = type(config)
    keys = table_keys(cls) if allowed is None else allowed
    hints = _hints(cls)
    changes = {}
    for key, value in overrides.items():
        if key not in keys:
            tables = sorted({f.path.rpartition(".")[0] for f in config_fields(cls)
                             if f.path.rpartition(".")[2] == key and "." in f.path})
            hint = f" ({key} is a key of [{'], ['.join(tables)}])" if tables else ""
            raise ConfigError(f"{where}: unknown key {_prefix + str(key)!r}; allowed"
                              f"{' in ' + _prefix.rstrip('.') if _prefix else ''}: {', '.join(keys)}{hint}")
        tp = hints[key]
        if _nested(tp):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}: {_prefix}{key} must be a table of {tp.__name__} settings "
                                  f"({', '.join(table_keys(tp))}), got {value!r}")
            changes[key] = apply_overrides(getattr(config, key), value, where, None, f"{_prefix}{key}.")
        elif isinstance(value, dict):
            raise ConfigError(f"{where}: {_prefix}{key} is a single value ({type_name(tp)}), not a table")
        else:
            changes[key] = check_value(f"{_prefix}{key}", tp, value, where)
    try:
        return replace(config, **changes)
    except (TypeError, ValueError, ConfigError) as e:  # ConfigError: a value out of its range
        raise ConfigError(f"{where}: {e}") from None


def nest(dotted: dict[str, Any]) -> dict[str, Any]:
    """``{"bc.batch_size": 256}`` → ``{"bc": {"batch_size": 256}}``."""
    out: dict[str, Any] = {}
    for path, value in dotted.items():
        *parents, leaf = path.split(".")
        table = out
        for p in parents:
            table = table.setdefault(p, {})
        table[leaf] = value
    return out


def leaf_paths(table: Any, prefix: str = "") -> list[str]:
    """The dotted paths of a nested table's leaves (an empty table is a leaf; none at the top)."""
    if not isinstance(table, dict):
        return [prefix.rstrip(".")]
    if not table:
        return [prefix.rstrip(".")] if prefix else []
    return [p for k, v in table.items() for p in leaf_paths(v, f"{prefix}{k}.")]


def merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """Nested tables ``base`` and ``top`` merged, ``top``'s values winning."""
    out = dict(base)
    for k, v in top.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def changed_fields(a: Any, b: Any, _prefix: str = "") -> list[str]:
    """Dotted paths of the leaf fields where dataclass instances ``a`` and ``b`` differ."""
    out = []
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if is_dataclass(x) and is_dataclass(y):
            out.extend(changed_fields(x, y, f"{_prefix}{f.name}."))
        elif x != y:
            out.append(f"{_prefix}{f.name}")
    return out


def get_path(config: Any, path: str) -> Any:
    """The value of the dotted field ``path`` of ``config``."""
    for part in path.split("."):
        config = getattr(config, part)
    return config


def check_minibatch(rows: int, size: int, setting: str, what: str | None = None,
                    remedy: str = "a smaller minibatch, or more data") -> None:
    """ConfigError unless ``rows`` rows fill one minibatch of ``size`` (the setting ``setting``):
    a run refuses to train on fewer rows than it draws at each update. ``what`` says what the rows
    are (default: ``<rows> transitions``), ``remedy`` what to change."""
    if rows < size:
        raise ConfigError(f"{what or f'{rows} transitions'}, fewer than a minibatch of {size} ({setting}): {remedy}")


def read_table_file(path: str | Path, ignore: tuple[str, ...] = ()) -> dict[str, Any]:
    """The table in a TOML file (or a JSON one, such as a run's ``config.json``), without the
    top-level keys ``ignore``; ConfigError when the file is missing or malformed."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: unreadable ({e})") from None
    try:
        table = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as e:
        kind = "JSON" if path.suffix.lower() == ".json" else "TOML"
        raise ConfigError(f"{path}: not a valid {kind} file ({str(e).splitlines()[0]})") from None
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: must hold a table of settings")
    return {k: v for k, v in table.items() if k not in ignore}


def format_default(value: Any) -> str:
    """A default as the command line takes it: ``400 300`` for a tuple, ``none`` for None or an
    empty tuple (a setting derived from another)."""
    if value is None or value == ():
        return "none"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple):
        return " ".join(map(str, value))
    if isinstance(value, float):
        return repr(value)
    return str(value)


__all__ = ["ConfigField", "apply_overrides", "strip_optional", "changed_fields", "check_ranges", "check_value",
           "config_fields", "field_docs", "format_default", "get_path", "merge", "nest", "read_table_file",
           "table_keys", "type_name"]
