"""The declared state of a core: which attributes evolve during a run, of what kind, and how they are read
and written back with every value checked.

A core class (and every object it holds that has a state of its own: a control law, a filter, an RLS)
declares ``STATE``, a mapping of attribute name to :class:`Kind`. Everything not declared is derived from
the parameters by ``initialize`` (constants, designs) or is a cache rebuilt on demand. The ports of a
:class:`~fmus.common.contract.Block` (its ``INPUTS`` and ``OUTPUTS``) are state too, declared once by the
ports themselves.

:func:`read` flattens an object's declared state into ``{path: value}`` with dotted paths
(``law.th1``, ``_regressors._filters.0.y``) and plain values only: ``float``, ``int``, ``bool``, ``str``,
``None`` and :class:`Array`. :func:`write` is its inverse onto an object built from the same parameters:
the paths must be exactly those the object itself declares (unknown or missing ones are refused), and
each value must be of its field's kind, within its range and of the object's own array shapes. Nothing
in the values names a class or a function: the structure comes from the object written to, never from
the data. Writing may stop half-way with :class:`StateError`; callers write to a fresh object and keep
it only when the whole write succeeded.
"""
from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["Array", "Bool", "Generator", "Integer", "Kind", "Matrix", "Nested", "Real", "StateError", "Text",
           "Vector", "paths", "read", "write"]

#: the internal state of random.Random (Mersenne Twister): 624 words and the position in them
_MT_WORDS = 624


class StateError(ValueError):
    """A state value that cannot be written: ``path`` names the field, the message says what is allowed."""

    def __init__(self, path: str, message: str):
        self.path, self.reason = path, message
        super().__init__(f"field '{path}': {message}")


@dataclass(frozen=True)
class Array:
    """A numeric array of a state: its shape and its items in row-major order (ints or floats)."""

    shape: tuple[int, ...]
    items: tuple
    integer: bool = False


def _describe(value: Any) -> str:
    if isinstance(value, Array):
        return f"{'an integer' if value.integer else 'a float64'} array of shape {value.shape}"
    return f"{type(value).__name__} {value!r}"[:120]


class Kind:
    """How one declared attribute is read into plain values and checked and written back."""

    def read(self, value: Any, path: str, out: dict) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def paths(self, value: Any, path: str) -> Iterator[str]:
        yield path

    def write(self, owner: Any, attr: str, path: str, values: Mapping, finite: bool) -> None:
        # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class Real(Kind):
    """A float64. ``finite=False``: inf/NaN are legitimate values (e.g. "no time yet" = -inf);
    ``optional``: None is one too (e.g. no previous sample before the first)."""

    finite: bool = True
    optional: bool = False

    def read(self, value, path, out):
        out[path] = None if value is None else float(value)

    def check(self, value, path, finite):
        if value is None and self.optional:
            return None
        if type(value) is not float:
            raise StateError(path, f"{_describe(value)}: allowed a float64{' or none' if self.optional else ''}")
        if finite and self.finite and not math.isfinite(value):
            raise StateError(path, f"{value!r}: allowed a finite number")
        return value

    def write(self, owner, attr, path, values, finite):
        setattr(owner, attr, self.check(values[path], path, finite))


@dataclass(frozen=True)
class Integer(Kind):
    """An int64 within ``[lo, hi]``."""

    lo: int
    hi: int

    def read(self, value, path, out):
        out[path] = int(value)

    def write(self, owner, attr, path, values, finite):
        v = values[path]
        if type(v) is not int or not self.lo <= v <= self.hi:
            raise StateError(path, f"{_describe(v)}: allowed an integer in [{self.lo}, {self.hi}]")
        setattr(owner, attr, v)


@dataclass(frozen=True)
class Bool(Kind):
    def read(self, value, path, out):
        out[path] = bool(value)

    def write(self, owner, attr, path, values, finite):
        v = values[path]
        if type(v) is not bool:
            raise StateError(path, f"{_describe(v)}: allowed a boolean")
        setattr(owner, attr, v)


@dataclass(frozen=True)
class Text(Kind):
    """A string; ``optional``: None is a value too."""

    optional: bool = False

    def read(self, value, path, out):
        out[path] = value

    def write(self, owner, attr, path, values, finite):
        v = values[path]
        if not (type(v) is str or (v is None and self.optional)):
            raise StateError(path, f"{_describe(v)}: allowed a string")
        setattr(owner, attr, v)


def _float_items(arr: Any, path: str, shape: tuple[int, ...], finite: bool) -> tuple:
    if not isinstance(arr, Array) or arr.integer or arr.shape != shape:
        raise StateError(path, f"{_describe(arr)}: allowed a float64 array of shape {shape} (the shape this "
                               "object has with these parameters)")
    if finite and not all(math.isfinite(x) for x in arr.items):
        raise StateError(path, "non-finite entry: allowed finite numbers")
    return arr.items


@dataclass(frozen=True)
class Vector(Kind):
    """A list of floats, its length fixed by the parameters (written in place: aliases stay aliases)."""

    finite: bool = True

    def read(self, value, path, out):
        out[path] = Array((len(value),), tuple(float(x) for x in value))

    def write(self, owner, attr, path, values, finite):
        target = getattr(owner, attr)
        target[:] = _float_items(values[path], path, (len(target),), finite and self.finite)


@dataclass(frozen=True)
class Matrix(Kind):
    """A list of equally long lists of floats (written in place, row by row)."""

    finite: bool = True

    def read(self, value, path, out):
        cols = len(value[0]) if value else 0
        out[path] = Array((len(value), cols), tuple(float(x) for row in value for x in row))

    def write(self, owner, attr, path, values, finite):
        target = getattr(owner, attr)
        cols = len(target[0]) if target else 0
        items = _float_items(values[path], path, (len(target), cols), finite and self.finite)
        for i, row in enumerate(target):
            row[:] = items[i * cols:(i + 1) * cols]


@dataclass(frozen=True)
class Generator(Kind):
    """A :class:`random.Random`: its version, its 624 words plus position, and the cached Gaussian
    (``<path>.version``, ``<path>.key``, ``<path>.gauss_next``), so the stream continues exactly."""

    def paths(self, value, path):
        yield from (f"{path}.version", f"{path}.key", f"{path}.gauss_next")

    def read(self, value, path, out):
        version, key, gauss_next = value.getstate()
        out[f"{path}.version"] = version
        out[f"{path}.key"] = Array((len(key),), tuple(key), integer=True)
        out[f"{path}.gauss_next"] = gauss_next

    def write(self, owner, attr, path, values, finite):
        rng = getattr(owner, attr)
        version = values[f"{path}.version"]
        if type(version) is not int or version != rng.getstate()[0]:
            raise StateError(f"{path}.version", f"{_describe(version)}: allowed {rng.getstate()[0]}")
        key = values[f"{path}.key"]
        shape = (_MT_WORDS + 1,)
        if not isinstance(key, Array) or not key.integer or key.shape != shape:
            raise StateError(f"{path}.key", f"{_describe(key)}: allowed an integer array of shape {shape}")
        words, pos = key.items[:_MT_WORDS], key.items[_MT_WORDS]
        if not all(0 <= w < 2**32 for w in words):
            raise StateError(f"{path}.key", "a word outside [0, 2^32): allowed 32-bit words")
        if not 0 <= pos <= _MT_WORDS:
            raise StateError(f"{path}.key", f"position {pos}: allowed an integer in [0, {_MT_WORDS}]")
        gauss_next = Real(optional=True).check(values[f"{path}.gauss_next"], f"{path}.gauss_next", True)
        rng.setstate((version, tuple(key.items), gauss_next))


@dataclass(frozen=True)
class Nested(Kind):
    """An object with a ``STATE`` of its own, or a tuple of such objects (paths ``<path>.<i>.<attr>``);
    ``optional``: the attribute may be None (not built yet), read as one field of value None."""

    optional: bool = False

    def paths(self, value, path):
        if value is None and self.optional:
            yield path
        elif isinstance(value, tuple):
            for i, item in enumerate(value):
                yield from paths(item, f"{path}.{i}.")
        else:
            yield from paths(value, path + ".")

    def read(self, value, path, out):
        if value is None and self.optional:
            out[path] = None
        elif isinstance(value, tuple):
            for i, item in enumerate(value):
                _read(item, f"{path}.{i}.", out)
        else:
            _read(value, path + ".", out)

    def write(self, owner, attr, path, values, finite):
        value = getattr(owner, attr)
        if value is None and self.optional:
            if values[path] is not None:
                raise StateError(path, f"{_describe(values[path])}: allowed none")
        elif isinstance(value, tuple):
            for i, item in enumerate(value):
                _write(item, f"{path}.{i}.", values, finite)
        else:
            _write(value, path + ".", values, finite)


def _declared(obj: Any) -> Mapping[str, Kind]:
    return getattr(type(obj), "STATE", {})


def paths(obj: Any, prefix: str = "", declared: Mapping[str, Kind] | None = None) -> Iterator[str]:
    """The paths of ``obj``'s state (``declared``, by default its class's ``STATE``), in declaration
    order: what :func:`write` requires."""
    for name, kind in (_declared(obj) if declared is None else declared).items():
        yield from kind.paths(getattr(obj, name), prefix + name)


def _read(obj: Any, prefix: str, out: dict, declared: Mapping[str, Kind] | None = None) -> None:
    for name, kind in (_declared(obj) if declared is None else declared).items():
        kind.read(getattr(obj, name), prefix + name, out)


def read(obj: Any, prefix: str = "", declared: Mapping[str, Kind] | None = None) -> dict[str, Any]:
    """``obj``'s state (``declared``, by default its class's ``STATE``) as ``{path: plain value}``."""
    out: dict[str, Any] = {}
    _read(obj, prefix, out, declared)
    return out


def _write(obj: Any, prefix: str, values: Mapping, finite: bool,
           declared: Mapping[str, Kind] | None = None) -> None:
    for name, kind in (_declared(obj) if declared is None else declared).items():
        kind.write(obj, name, prefix + name, values, finite)
    restored = getattr(type(obj), "state_restored", None)
    if restored is not None:  # derived quantities that depend on the state (e.g. a law's stage-2 gains)
        try:
            restored(obj)
        except StateError as err:
            raise StateError(prefix + err.path, err.reason) from None


def write(obj: Any, values: Mapping[str, Any], prefix: str = "", finite: bool = True,
          declared: Mapping[str, Kind] | None = None) -> None:
    """Set ``obj``'s state (``declared``, by default its class's ``STATE``) from ``values``, as
    :func:`read` gives them, checking every value.

    ``values`` must hold exactly the paths ``obj`` declares; ``finite=False`` lets the fields that must
    otherwise be finite hold inf/NaN (the state of an instance that failed on a non-finite value).
    Raises :class:`StateError` naming the first bad field.
    """
    want = list(paths(obj, prefix, declared))
    have = {k for k in values if k.startswith(prefix)}
    missing = [p for p in want if p not in have]
    unknown = sorted(have - set(want))
    if unknown:
        raise StateError(unknown[0], f"not a field of {type(obj).__name__} with these parameters (it has "
                                     f"{len(want)}: {', '.join(want[:6])}{', ...' if len(want) > 6 else ''})")
    if missing:
        raise StateError(missing[0], f"missing (a field of {type(obj).__name__} with these parameters)")
    _write(obj, prefix, values, finite, declared)
