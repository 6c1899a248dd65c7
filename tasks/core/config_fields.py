"""Strict reading of configuration tables (TOML manifests, `--set` overrides) into configs.

Every stage's settings are a frozen dataclass next to the stage (docs/architecture.md, rule 4).
`from_table` builds one from a table of values, checking each value against the field's
declared type before the dataclass validates its own rules, and names the file, the table and
the field in every error, with what to write instead:

- numbers are numbers: `"one"` is refused, and so is `true` (TOML booleans are not 1 and 0);
  floats must be finite (`inf`, `nan` are refused); an int field takes only whole numbers;
- booleans are `true` / `false`, strings are strings, `Literal[...]` fields one of their values;
- tuples are TOML arrays of the element type (`windows_s = [1.0, 1.6]`);
- a nested dataclass is a sub-table (`[pose.filters]`), read the same way; a sub-table of the
  enclosing config's own type (`[train.speaking]` in `[train]`) starts from the enclosing
  table's values and changes only what it names;
- unknown keys are an error listing the known ones.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from storage_schemas.core.errors import ConfigError

T = TypeVar("T")


def _type_name(kind: Any) -> str:
    inner, nullable = _optional(kind)
    if nullable:
        return f"{_type_name(inner)} (or unset)"
    if kind is float:
        return "a number"
    if kind is int:
        return "a whole number"
    if kind is bool:
        return "true or false"
    if kind is str:
        return "a string"
    if kind is Path:
        return "a path string"
    origin = get_origin(kind)
    if origin is Literal:
        return "one of " + ", ".join(repr(v) for v in get_args(kind))
    if origin is tuple:
        args = get_args(kind)
        element = args[0] if args else Any
        if len(args) == 2 and args[1] is Ellipsis or len(set(args)) == 1:
            return f"a list of {_type_name(element).removeprefix('a ').removeprefix('an ')}s"
        return f"a list of {len(args)} values"
    if dataclasses.is_dataclass(kind):
        return f"a table of {kind.__name__} settings"
    return getattr(kind, "__name__", str(kind))


def _example(kind: Any, key: str) -> str:
    if kind is float:
        return f"{key} = 1.5"
    if kind is int:
        return f"{key} = 2"
    if kind is bool:
        return f"{key} = true"
    if kind in (str, Path):
        return f'{key} = "..."'
    origin = get_origin(kind)
    if origin is Literal:
        return f"{key} = {get_args(kind)[0]!r}".replace("'", '"')
    if origin is tuple:
        items = (_example(a, "x").split(" = ")[1] for a in _elements(kind, 2))
        return f"{key} = [{', '.join(items)}]"
    return f"[{key}]"


def _elements(kind: Any, n: int) -> list[Any]:
    args = get_args(kind)
    if len(args) == 2 and args[1] is Ellipsis:
        return [args[0]] * n
    return list(args)


def _optional(kind: Any) -> tuple[Any, bool]:
    """(the type without None, whether None is allowed)."""
    if get_origin(kind) in (typing.Union, types.UnionType):
        args = [a for a in get_args(kind) if a is not type(None)]
        if len(args) == 1 and len(get_args(kind)) == 2:
            return args[0], True
    return kind, False


def toml_value(value: Any) -> str:
    """A value as TOML writes it (for examples and `--print-config`)."""
    import json

    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str | Path):
        return json.dumps(str(value))
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value)


def _default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None


def value_of(kind: Any, value: Any, where: str, default: Any = None) -> Any:
    """`value` checked against `kind` (a field's type) and converted; ConfigError naming `where`.

    `where` is "<file> [table] key" (or its list position): every message starts with it.
    """
    kind, nullable = _optional(kind)
    key = where.rsplit(" ", 1)[-1]
    if value is None:
        if nullable:
            return None
        raise ConfigError(f"{where}: required, {_type_name(kind)}")

    def wrong(extra: str = "") -> ConfigError:
        example = (f"{key} = {toml_value(default)}"
                   if default is not None and not dataclasses.is_dataclass(default)
                   else _example(kind, key))
        return ConfigError(f"{where}={value!r}: must be {_type_name(kind)}{extra}, e.g. "
                           f"{example}")

    if kind is bool:
        if not isinstance(value, bool):
            raise wrong(" (not a number or a string)")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise wrong()
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise wrong()
        if not math.isfinite(value):
            raise wrong(" (finite: inf and nan are not allowed)")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise wrong()
        return value
    if kind is Path:
        if not isinstance(value, str) or not value.strip():
            raise wrong()
        return Path(value)
    origin = get_origin(kind)
    if origin is Literal:
        if value not in get_args(kind) or isinstance(value, bool):
            raise wrong()
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise wrong()
        args = get_args(kind)
        if not (len(args) == 2 and args[1] is Ellipsis) and len(value) != len(args):
            raise wrong()
        return tuple(value_of(element, item, f"{where}[{i}]")
                     for i, (element, item) in enumerate(zip(_elements(kind, len(value)), value,
                                                             strict=True)))
    if dataclasses.is_dataclass(kind) and isinstance(kind, type):
        if not isinstance(value, Mapping):
            raise wrong()
        head, _, name = where.rpartition(" ")
        return from_table(kind, value, sub_table(head, name))
    if kind is Any:
        return value
    raise ConfigError(f"{where}: cannot be set in a manifest ({_type_name(kind)})")


def settable_fields(cls: type) -> dict[str, Any]:
    """{field name: resolved type} of a config dataclass (fields with init=True)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if f.init}


def sub_table(where: str, name: str) -> str:
    """The place of a sub-table: "<file> [pose]" + "filters" -> "<file> [pose.filters]"."""
    if where.endswith("]") and "[" in where:
        return f"{where[:-1]}.{name}]"
    return f"{where} [{name}]"


def from_table(cls: type[T], table: Mapping[str, Any], where: str,
               base: T | None = None) -> T:
    """A `cls` from a table of values (missing keys keep the default, or `base`'s value).

    Raises ConfigError naming `where` and the field: unknown keys, values of the wrong type,
    and the dataclass's own validation errors.
    """
    known = settable_fields(cls)
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown settings {unknown}; known: {sorted(known)}")
    defaults = {f.name: getattr(base, f.name) if base is not None else _default(f)
                for f in dataclasses.fields(cls) if f.init}
    own_fields = [name for name, kind in known.items() if _optional(kind)[0] is cls]
    values: dict[str, Any] = {}
    for name, value in table.items():
        kind = known[name]
        inner, _ = _optional(kind)
        if name in own_fields and isinstance(value, Mapping):
            continue  # read once the enclosing table's own values are known (below)
        if dataclasses.is_dataclass(inner) and isinstance(value, Mapping):
            values[name] = from_table(inner, value, sub_table(where, name),
                                      base=getattr(base, name) if base is not None else None)
            continue
        values[name] = value_of(kind, value, f"{where} {name}", defaults.get(name))
    try:
        config = (dataclasses.replace(base, **values) if base is not None  # type: ignore
                  else cls(**values))
    except (ConfigError, ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}{_default_hint(str(exc), table, defaults)}") from None
    own = _own_kind_tables(cls, config, table, own_fields, where)
    if not own:
        return config
    try:
        return dataclasses.replace(config, **own)  # type: ignore[type-var]
    except (ConfigError, ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _own_kind_tables(cls: type, config: Any, table: Mapping[str, Any],
                     own_fields: Sequence[str], where: str) -> dict[str, Any]:
    """Sub-configs of a config's own type (`[train.speaking]` in `[train]`), re-read.

    Such a sub-table starts from the enclosing table (without sub-tables of its kind) and
    changes only what it names. What the enclosing table sets applies to every one of them,
    also to one set earlier (a base config, a manifest under `--set` overrides), unless its
    own sub-table sets it too.
    """
    shared = {k: v for k, v in table.items() if k not in own_fields}
    parent = dataclasses.replace(config, **dict.fromkeys(own_fields))
    out = {}
    for name in own_fields:
        earlier, sub = getattr(config, name), table.get(name)
        if earlier is None and not isinstance(sub, Mapping):
            continue
        start = parent if earlier is None else (
            from_table(cls, shared, where, base=earlier) if shared else earlier)
        out[name] = (from_table(cls, sub, sub_table(where, name), base=start)
                     if isinstance(sub, Mapping) else start)
    return out


def _default_hint(message: str, table: Mapping[str, Any], defaults: Mapping[str, Any]) -> str:
    """'; e.g. workers = 2 (the default)' for the fields given here that the message names: the
    config's own validation says what is wrong, this says what to write instead."""
    named = [n for n in table if re.search(rf"\b{re.escape(n)}\b", message)
             and defaults.get(n) is not None and not dataclasses.is_dataclass(defaults[n])]
    if not named:
        return ""
    return "; e.g. " + ", ".join(f"{n} = {toml_value(defaults[n])}" for n in named) + \
        (" (the default)" if len(named) == 1 else " (the defaults)")


def as_table(config: Any) -> dict[str, Any]:
    """A config dataclass as a plain table (nested configs as sub-tables, tuples as lists)."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                    if f.init}
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        if isinstance(value, Path):
            return str(value)
        return value

    return plain(config)
