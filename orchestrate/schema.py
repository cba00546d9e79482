"""The TOML files' schemas as data: every key of a scenario or sweep file, the values it allows and the
words a refusal uses for them, in one table per file (:data:`orchestrate.scenario.SCHEMA`,
:data:`orchestrate.sweep.SCHEMA`).

:func:`problems` checks a parsed file against its table and returns every problem at once, each naming
the key as it is written in the file (``stop_time``, ``rates.plant``, ``grid."plant.m"``,
``[[signals]] #2: times``), the value found and what is allowed; an unknown key is named with the
nearest allowed one. What one key cannot say alone (a signal's times and values of equal length) is
a ``check`` of the table that holds both.
"""
from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["Key", "Table", "problems", "did_you_mean", "is_number", "finite", "positive", "integer", "string",
           "one_of", "array_of", "scalar", "endpoint", "table"]


@dataclass(frozen=True)
class Key:
    """One key: the values it allows (``ok``) in the words of a refusal (``allowed``).

    For a table value, ``fields`` is the :class:`Table` of its own fixed keys, or ``entries`` checks each of
    its entries (whatever their names; a table of tables nests); for an array of tables, ``items`` is the
    :class:`Table` each element follows.
    """

    allowed: str
    ok: Callable[[Any], bool]
    required: bool = False
    fields: Table | None = None
    entries: Key | None = None
    items: Table | None = None


@dataclass(frozen=True)
class Table:
    """The keys of one TOML table; ``check`` (given the table, once its keys are well-typed) returns the
    problems that involve several keys."""

    keys: Mapping[str, Key]
    check: Callable[[Mapping[str, Any]], list[str]] | None = None


# -- the values a key allows --------------------------------------------------------------------------------

def is_number(v: Any) -> bool:
    """An integer or float of TOML (a boolean is not a number)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def finite(v: Any) -> bool:
    return is_number(v) and math.isfinite(v)


def positive(v: Any) -> bool:
    return finite(v) and v > 0


def integer(low: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= low


def string(v: Any) -> bool:
    return isinstance(v, str)


def scalar(v: Any) -> bool:
    """A number, boolean or string: what a parameter can be set to."""
    return isinstance(v, (bool, int, float, str))


def endpoint(v: Any) -> bool:
    """A ``component.variable`` string."""
    if not isinstance(v, str):
        return False
    elem, dot, conn = v.strip().partition(".")
    return bool(dot and elem and conn)


def one_of(*values: Any) -> Callable[[Any], bool]:
    # a boolean equals 0 or 1 in Python: compared with its type, so that true is not 1
    return lambda v: any(type(v) is type(x) and v == x for x in values)


def array_of(each: Callable[[Any], bool], non_empty: bool = False) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, list) and (bool(v) or not non_empty) and all(each(x) for x in v)


def table(v: Any) -> bool:
    return isinstance(v, dict)


# -- checking ----------------------------------------------------------------------------------------------

_BARE = re.compile(r"[A-Za-z0-9_-]+\Z")


def _name(parent: str, key: str) -> str:
    """``key`` under ``parent`` as TOML writes it (quoted when it is not a bare key)."""
    part = key if _BARE.match(key) else f'"{key}"'
    return f"{parent}.{part}" if parent else part


def did_you_mean(name: str, allowed: list[str], prefix: str = "") -> str:
    """`` (did you mean 'x'?)`` for the allowed name nearest ``name`` (shown after ``prefix``), or nothing
    when none is near."""
    near = difflib.get_close_matches(name, allowed, n=1)
    return f" (did you mean {prefix + near[0]!r}?)" if near else ""


def problems(raw: Mapping[str, Any], schema: Table, parent: str = "", item: str = "") -> list[str]:
    """Every problem of ``raw`` against ``schema``. A nested table's keys are named under ``parent``
    (``rates.plant``); an element of an array of tables is named by ``item`` (``[[signals]] #2``)."""
    prefix = f"{item}: " if item else ""
    allowed = sorted(schema.keys)
    out = [f"{prefix}unknown key {_name(parent, k)!r}{did_you_mean(k, allowed)}; allowed: {', '.join(allowed)}"
           for k in sorted(set(raw) - set(schema.keys))]
    out += [f"{prefix}missing {_name(parent, k)!r}" for k, key in schema.keys.items() if key.required and k not in raw]
    for k, key in schema.keys.items():
        if k in raw:
            out += _value_problems(raw[k], key, _name(parent, k), item)
    if not out and schema.check is not None:
        out += [prefix + p for p in schema.check(raw)]
    return out


def _value_problems(value: Any, key: Key, name: str, item: str) -> list[str]:
    if not key.ok(value):
        return [f"{item + ': ' if item else ''}{name} = {value!r}: allowed {key.allowed}"]
    out: list[str] = []
    if key.fields is not None:
        out += problems(value, key.fields, name, item)
    if key.entries is not None:
        for k, v in value.items():
            out += _value_problems(v, key.entries, _name(name, k), item)
    if key.items is not None:
        for i, element in enumerate(value):
            out += problems(element, key.items, item=f"[[{name}]] #{i + 1}")
    return out
