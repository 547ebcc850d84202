"""Typed YAML loading with one kind of error: the file and the dotted path of the bad field.

Drake's ``pydrake.common.yaml.yaml_load_typed`` reads YAML into a dataclass schema and rejects
unknown keys, but on a nested typo it names neither the file nor the path, and it fills fields by
assignment, so no ``__post_init__`` runs. This module wraps it once:

- :func:`load_typed` checks every key at every depth against the schema (an unknown one is a
  :class:`ConfigError` with the closest known names), reads the data with ``yaml_load_typed``
  over a copy of ``defaults``, locates a value of the wrong type by its path, and rebuilds every
  dataclass bottom-up through its constructor so that its ``__post_init__`` checks run; a
  ``ValueError`` there is reported at the field it names.
- :func:`overrides_to_data` turns ``path.to.field=value`` strings (values parsed as YAML) into a
  nested mapping for :func:`load_typed`.
- :func:`dump_typed` is ``yaml_dump_typed`` (optionally only what differs from ``defaults``) with
  one repair: a ``None`` in an optional field whose default is not ``None`` is written as
  ``null`` (``yaml_dump_typed`` drops it, and the file would load back as the default).

A schema is a mutable dataclass whose fields are bool, int, float, str, ``list``, ``dict[str,
...]``, ``X | None``, numpy arrays or nested schemas (``yaml_load_typed`` refuses frozen
dataclasses and ``tuple``). A schema's ``__post_init__`` may normalise its fields (tuples to
lists) as long as it accepts its own output. ``yaml_load_typed`` reads each ``Field.type``, a
string in a module with ``from __future__ import annotations``; the loader resolves those once
per schema (``typing.get_type_hints``) before its first use.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import re
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

T = TypeVar("T")

#: A source of configuration data and the dotted paths it sets, for blaming a bad value.
Source = tuple[str, set[str]]


class ConfigError(ValueError):
    """A configuration value that does not fit its schema.

    ``where`` names the source (a file path, ``--set``), ``path`` the dotted field path
    (``controller.planner.swing_min_s``; empty for the whole document), ``detail`` what is wrong.
    """

    def __init__(self, where: str, path: str, detail: str) -> None:
        self.where, self.path, self.detail = where, path, detail
        super().__init__(f"{where}: {path}: {detail}" if path else f"{where}: {detail}")


def read_yaml(path: str | Path) -> Any:
    """The parsed YAML (or JSON) document in ``path``; a ConfigError if it is missing or bad."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read: {exc.strerror or exc}") from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), "", f"not valid YAML: {exc}") from exc


def load_typed(
    schema: type[T],
    data: Any,
    *,
    defaults: T | None = None,
    where: str = "<data>",
    prefix: str = "",
    validate: bool = True,
) -> T:
    """``data`` (a parsed YAML mapping, or None for nothing) read over a copy of ``defaults``.

    ``where`` names the source in errors, ``prefix`` is the dotted path of ``schema`` inside its
    document. With ``validate`` every dataclass is rebuilt through its constructor (see
    :func:`validated`). ``defaults`` is not modified.
    """
    from pydrake.common.yaml import yaml_load_typed  # 0.3 s: only where a file is read

    _resolve(schema)
    if defaults is None:
        defaults = schema()
    data = {} if data is None else to_plain(data)
    _walk(schema, data, defaults, where, prefix, probe=False)
    try:
        loaded = yaml_load_typed(schema=schema, data=_text(data), defaults=defaults)
    except NotImplementedError:
        raise  # a schema field of a type yaml_load_typed cannot read: a bug, not a config error
    except Exception as exc:
        _walk(schema, data, defaults, where, prefix, probe=True)
        raise ConfigError(where, prefix, _clean(str(exc))) from exc
    if validate:
        loaded = validated(loaded, [(where, set_paths(data, prefix))], prefix)
    return loaded


def validated(obj: T, sources: list[Source], prefix: str = "") -> T:
    """``obj`` with every dataclass in it rebuilt bottom-up through its constructor, so that
    each ``__post_init__`` runs. A ValueError or TypeError there becomes a ConfigError at the
    field its message names, attributed to the last source in ``sources`` that set it."""
    return _rebuild(obj, prefix, sources)


def overrides_to_data(items: Iterable[str], bare_prefix: str | None = None) -> tuple[dict, str]:
    """``path.to.field=value`` strings as one nested mapping (values parsed as YAML; later items
    win) and a description for errors. A key without a dot is read under ``bare_prefix`` when
    one is given (``critic_steps`` -> ``learning.agent.critic_steps``)."""
    data: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise ConfigError("--set", "", f"expected path.to.field=value, got {item!r}")
        if bare_prefix and "." not in key:
            key = f"{bare_prefix}.{key}"
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError("--set", key, f"value {text!r} is not valid YAML: {exc}") from exc
        node = data
        *parents, leaf = key.split(".")
        for part in parents:
            child = node.get(part)
            if not isinstance(child, dict):
                child = node[part] = {}
            node = child
        node[leaf] = value
    return data, "--set"


def set_paths(data: Any, prefix: str = "") -> set[str]:
    """Every dotted path a parsed mapping sets, at every depth (``a``, ``a.b``, ``a.b.c``)."""
    out: set[str] = set()
    if isinstance(data, Mapping):
        for key, value in data.items():
            path = _join(prefix, str(key))
            out.add(path)
            out |= set_paths(value, path)
    return out


def dump_typed(obj: Any, defaults: Any = None) -> str:
    """YAML text of ``obj`` (``yaml_dump_typed``; only what differs from ``defaults`` when given)
    that :func:`load_typed` reads back to an equal object."""
    from pydrake.common.yaml import yaml_dump_typed

    _resolve(type(obj))
    text = yaml_dump_typed(obj, defaults=defaults)
    nulls = list(_nulls(obj, defaults if defaults is not None else type(obj)(), ()))
    if not nulls:
        return text
    data = yaml.safe_load(text) or {}
    for keys in nulls:
        node = data
        for key in keys[:-1]:
            node = node.setdefault(key, {})
        node[keys[-1]] = None
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def check_fields(schema: type, keys: Iterable[str], where: str, prefix: str = "") -> None:
    """A ConfigError for the first of ``keys`` that is not a field of ``schema``, with the
    closest field names; the same check :func:`load_typed` makes at every depth."""
    known = _fields(schema)
    for key in keys:
        if key not in known:
            raise ConfigError(where, _join(prefix, str(key)), _unknown(schema, str(key), known))


def to_plain(value: Any) -> Any:
    """``value`` with tuples as lists and numpy arrays and scalars as Python values, so that it
    can be written as YAML."""
    if isinstance(value, Mapping):
        return {key: to_plain(v) for key, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


# ---- internals ---------------------------------------------------------------------------------
def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def _text(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False)


@functools.cache
def _hints(schema: type) -> dict[str, Any]:
    return typing.get_type_hints(schema)


@functools.cache
def _resolve(schema: type) -> None:
    """Replace string ``Field.type`` s of ``schema`` and of every schema nested in it by the
    types they name: ``yaml_load_typed`` and ``yaml_dump_typed`` read ``Field.type``."""
    hints = _hints(schema)
    for f in dataclasses.fields(schema):
        f.type = hints[f.name]
        for nested in _dataclasses_in(f.type):
            _resolve(nested)


def _dataclasses_in(hint: Any) -> list[type]:
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return [hint]
    return [t for arg in typing.get_args(hint) for t in _dataclasses_in(arg)]


def _fields(schema: type) -> dict[str, Any]:
    hints = _hints(schema)
    return {f.name: hints[f.name] for f in dataclasses.fields(schema) if f.init}


def _unknown(schema: type, key: str, known: Iterable[str]) -> str:
    names = sorted(known)
    close = difflib.get_close_matches(key, names, n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return f"unknown field of {schema.__name__}; {hint}known: {', '.join(names)}"


def _optional_inner(hint: Any) -> Any:
    """X for ``X | None``, else the hint itself."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return hint


def _type_name(hint: Any) -> str:
    return getattr(hint, "__name__", None) if isinstance(hint, type) else str(hint)


def _walk(schema: type, data: Any, defaults: Any, where: str, path: str, probe: bool) -> None:
    """Check ``data`` against ``schema``: unknown keys and non-mappings always; with ``probe``
    also read each leaf on its own to find the one ``yaml_load_typed`` refused."""
    if not isinstance(data, Mapping):
        raise ConfigError(
            where, path, f"expected a mapping of {schema.__name__} fields, got {data!r}"
        )
    known = _fields(schema)
    for key, value in data.items():
        sub = _join(path, str(key))
        if key not in known:
            raise ConfigError(where, sub, _unknown(schema, str(key), known))
        hint = _optional_inner(known[key])
        current = getattr(defaults, key, None)
        if dataclasses.is_dataclass(hint) and value is not None:
            child = current if current is not None else hint()
            _walk(hint, value, child, where, sub, probe)
            continue
        if typing.get_origin(hint) is dict and isinstance(value, Mapping):
            item_type = typing.get_args(hint)[1]
            if dataclasses.is_dataclass(item_type):
                for name, item in value.items():
                    have = current.get(name) if isinstance(current, Mapping) else None
                    child = have if have is not None else item_type()
                    _walk(item_type, item, child, where, _join(sub, str(name)), probe)
                continue
        if probe:
            from pydrake.common.yaml import yaml_load_typed

            try:
                yaml_load_typed(schema=schema, data=_text({key: value}), defaults=defaults)
            except Exception as exc:
                raise ConfigError(
                    where, sub, f"expected {_type_name(known[key])}, got {value!r}"
                ) from exc


def _clean(message: str) -> str:
    return re.sub(r"<class '([\w.]+)'>", r"\1", message)


def _rebuild(obj: Any, path: str, sources: list[Source]) -> Any:
    if isinstance(obj, list):
        return [_rebuild(v, f"{path}[{i}]", sources) for i, v in enumerate(obj)]
    if isinstance(obj, dict):
        return {k: _rebuild(v, _join(path, str(k)), sources) for k, v in obj.items()}
    if not (dataclasses.is_dataclass(obj) and not isinstance(obj, type)):
        return obj
    fields = [f for f in dataclasses.fields(obj) if f.init]
    kwargs = {f.name: _rebuild(getattr(obj, f.name), _join(path, f.name), sources) for f in fields}
    try:
        return type(obj)(**kwargs)
    except (ValueError, TypeError) as exc:
        where, at = _blame(path, [f.name for f in fields], str(exc), sources)
        raise ConfigError(where, at, str(exc)) from exc


def _blame(path: str, names: list[str], message: str, sources: list[Source]) -> tuple[str, str]:
    """The source and the field path to report a dataclass's validation error at: the field
    its message names that the latest source set (a file may list every field; the override
    that broke it is the one to name), else the only field it names, else the only field a
    source set."""
    named = [n for n in names if re.search(rf"\b{re.escape(n)}\b", message)]
    for where, paths in reversed(sources):
        hit = [n for n in named if _join(path, n) in paths]
        if hit:
            return where, _join(path, hit[0]) if len(hit) == 1 else path
    everything = set().union(*(paths for _, paths in sources)) if sources else set()
    given = [n for n in names if _join(path, n) in everything]
    pick = named or given
    at = _join(path, pick[0]) if len(pick) == 1 else path
    for where, paths in reversed(sources):
        if at in paths or any(p.startswith(at + ".") for p in paths):
            return where, at
    return (sources[-1][0] if sources else "<defaults>"), at


def _nulls(obj: Any, defaults: Any, keys: tuple) -> Iterable[tuple]:
    """Key paths of optional fields that are None in ``obj`` but not in ``defaults``."""
    if not (dataclasses.is_dataclass(obj) and not isinstance(obj, type)):
        return
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        default = getattr(defaults, f.name, None) if type(defaults) is type(obj) else None
        if value is None and default is not None:
            yield (*keys, f.name)
        elif dataclasses.is_dataclass(value):
            if default is None or type(default) is not type(value):
                default = type(value)()
            yield from _nulls(value, default, (*keys, f.name))
