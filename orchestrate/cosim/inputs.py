"""Input tables: any input of any component driven from a time table, as fmpy's ``Input`` drives an FMU.

A table has a ``time`` column and one column per driven input, named ``component.input``. At each grid
instant t_k = t0 + k h the master writes the table's value at t_k into the input's column of the exchange
row, where the component reads it like any other input (the same path as a scenario's ``[[signals]]``):

* ``linear`` (the default, what fmpy does with a continuous Real input): linear interpolation between
  the two rows around t; at a time stamp given twice (a step: ``0.5,0`` then ``0.5,1``) the value after
  the step, from that instant on;
* ``hold`` (zero-order hold, what fmpy does with a discrete input): the value of the last row at or
  before t;
* both: before the first time stamp the first row's value, after the last the last row's; a time within
  ``math.isclose`` (relative 1e-9) of a time stamp counts as that time stamp.

These are the rules of ``fmpy.simulation.Input.interpolate`` (with ``after_event=True``, as fmpy's
co-simulation loop applies its input at every communication point), evaluated here for a whole window
of grid instants at once; a test checks them value for value against fmpy's own function. The values
are written into the exchange only at the instants where one of them changes, so a table costs the loop
nothing between its changes, and they are computed window by window as the loop goes: memory does not
grow with the horizon.
"""
from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np

from orchestrate.cosim.types import ConfigurationError

__all__ = ["INTERPOLATIONS", "InputTable", "EventStream", "read_inputs", "table_values"]

INTERPOLATIONS = ("linear", "hold")
#: grid instants evaluated at once while the loop runs
WINDOW = 1 << 15
#: math.isclose's default relative tolerance, which fmpy's Input uses
_REL_TOL = 1e-9


def _isclose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``math.isclose(a, b)`` element-wise (finite arguments)."""
    return (a == b) | (np.abs(a - b) <= _REL_TOL * np.maximum(np.abs(a), np.abs(b)))


@dataclass(frozen=True, eq=False)
class InputTable:
    """Rows ``times[i]``, ``values[i, j]`` for the inputs ``columns[j]`` (``component.input``).

    ``source`` names where the table came from (``input file PATH``, ``input table``) in messages. Equal tables have the
    same columns, interpolation and values, bit for bit."""

    times: np.ndarray
    columns: tuple[str, ...]
    values: np.ndarray
    interpolation: str = "linear"
    source: str = "input table"

    def __post_init__(self) -> None:
        problems = []
        where = self.source
        t = np.asarray(self.times, dtype=np.float64)
        v = np.asarray(self.values, dtype=np.float64)
        if v.ndim == 1:
            v = v.reshape(-1, 1)
        object.__setattr__(self, "times", t)
        object.__setattr__(self, "values", v)
        object.__setattr__(self, "columns", tuple(self.columns))
        if self.interpolation not in INTERPOLATIONS:
            problems.append(f"{where}: interpolation = {self.interpolation!r}: allowed "
                            f"{', '.join(map(repr, INTERPOLATIONS))}")
        if t.ndim != 1 or len(t) == 0:
            problems.append(f"{where}: no rows; allowed a table with a 'time' column and at least one row")
        elif not np.all(np.isfinite(t)):
            i = int(np.flatnonzero(~np.isfinite(t))[0])
            problems.append(f"{where}: row {i + 1}: time = {float(t[i])!r}: allowed a finite time [s]")
        elif np.any(np.diff(t) < 0):
            i = int(np.flatnonzero(np.diff(t) < 0)[0])
            problems.append(f"{where}: row {i + 2}: time = {float(t[i + 1])!r} s after {float(t[i])!r} s: times must be "
                            "non-decreasing (a time given twice is a step)")
        if not self.columns:
            problems.append(f"{where}: no input column; allowed columns named 'component.input' after 'time'")
        for c in self.columns:
            comp, dot, name = c.partition(".")
            if not (dot and comp and name):
                problems.append(f"{where}: column {c!r}: allowed 'component.input'")
        dup = sorted({c for c in self.columns if self.columns.count(c) > 1})
        if dup:
            problems.append(f"{where}: column(s) {', '.join(dup)} given twice")
        if v.ndim != 2 or v.shape != (len(t), len(self.columns)):
            problems.append(f"{where}: values of shape {v.shape}; allowed one per row and column "
                            f"({len(t)}, {len(self.columns)})")
        if problems:
            raise ConfigurationError(problems)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, InputTable):
            return NotImplemented
        return (self.columns == other.columns and self.interpolation == other.interpolation
                and self.times.tobytes() == other.times.tobytes() and self.values.tobytes() == other.values.tobytes())

    def __hash__(self) -> int:
        return hash((self.columns, self.interpolation, self.times.tobytes(), self.values.tobytes()))

    def at(self, t: np.ndarray | float) -> np.ndarray:
        """The values at the times ``t``: one row per time, one column per input."""
        return table_values(self.times, self.values, np.atleast_1d(np.asarray(t, dtype=np.float64)),
                            self.interpolation)

    def write_csv(self, path: Path) -> None:
        """``time`` then the columns, every double as it reads back (what :func:`read_inputs` reads)."""
        from orchestrate.cosim.types import write_rows

        with open(path, "w", encoding="utf-8") as f:
            f.write(",".join(("time",) + self.columns) + "\n")
            write_rows(f, np.column_stack([self.times, self.values]))


def table_values(times: np.ndarray, table: np.ndarray, t: np.ndarray, interpolation: str) -> np.ndarray:
    """The rows of ``table`` (``len(times)`` rows) at the times ``t``, by fmpy's rules (module docstring);
    one row per entry of ``t``."""
    n = len(times)
    if n < 2:
        return np.repeat(table[:1], len(t), axis=0)
    i0 = np.searchsorted(times, t, side="left")
    out = np.empty((len(t), table.shape[1]))
    first, last = i0 == 0, i0 == n
    out[first] = table[0]
    out[last] = table[-1]
    mid = ~(first | last)
    tm, im = t[mid], i0[mid]
    if interpolation == "hold":
        # the last row at or before t (within isclose), as fmpy's loop advancing i from i0 - 1
        i = im - 1
        while True:
            nxt = i + 1
            go = nxt < n
            go[go] = (times[nxt[go]] < tm[go]) | _isclose(tm[go], times[nxt[go]])
            if not go.any():
                break
            i[go] += 1
        out[mid] = table[i]
        return out
    # a time stamp given twice at t: the value after the step (the last row of the repeated stamps)
    event = _isclose(tm, times[im]) & (im < n - 1)
    event[event] = _isclose(times[im[event]], times[im[event] + 1])
    j = im[event]
    while True:
        go = j < n - 1
        go[go] = _isclose(times[j[go]], times[j[go] + 1])
        if not go.any():
            break
        j[go] += 1
    rows = np.empty((len(tm), table.shape[1]))
    rows[event] = table[j]
    lin = ~event
    a, tt = im[lin] - 1, tm[lin]
    t0, t1 = times[a], times[a + 1]
    w0 = ((t1 - tt) / (t1 - t0))[:, None]
    w1 = 1 - w0
    rows[lin] = w0 * table[a] + w1 * table[a + 1]
    out[mid] = rows
    return out


def _from_columns(data: Mapping[str, Any], interpolation: str, source: str) -> InputTable:
    names = list(data)
    if not names or names[0] != "time":
        raise ConfigurationError([f"{source}: the first column is {names[0] if names else 'missing'!r}; allowed "
                                  "'time' [s], then one column per input named 'component.input'"])
    try:
        times = np.asarray(data["time"], dtype=np.float64).ravel()
        values = np.column_stack([np.asarray(data[c], dtype=np.float64).ravel() for c in names[1:]]) \
            if len(names) > 1 else np.empty((len(times), 0))
    except (TypeError, ValueError) as e:
        raise ConfigurationError([f"{source}: the columns must hold numbers ({e})"]) from None
    return InputTable(times, tuple(names[1:]), values, interpolation, source)


def _read_csv(path: Path, interpolation: str) -> InputTable:
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigurationError([f"input file {source}: no such file"]) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigurationError([f"input file {source}: cannot be read ({e})"]) from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise ConfigurationError([f"input file {source}: empty; allowed a header 'time,component.input,...' "
                                  "and rows of numbers"])
    header = [h.strip().strip('"') for h in lines[0].split(",")]
    rows = []
    for no, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        if len(cells) != len(header):
            raise ConfigurationError([f"input file {source}: line {no}: {len(cells)} values for {len(header)} "
                                      "columns"])
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            bad = next(c for c in cells if not _is_float(c))
            raise ConfigurationError([f"input file {source}: line {no}: {bad.strip()!r} is not a number"]) from None
    table = np.array(rows, dtype=np.float64).reshape(len(rows), len(header))
    return _from_columns({h: table[:, j] for j, h in enumerate(header)}, interpolation, f"input file {source}")


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_inputs(source: Any, interpolation: str = "linear") -> InputTable:
    """An :class:`InputTable` from ``source``: a CSV file (header ``time,comp.input,...``, as fmpy's
    ``read_csv`` and our ``results.csv``), a numpy structured array or a mapping of columns (``time``
    first, as fmpy's ``simulate_fmu(input=...)`` takes), a ``pandas.DataFrame`` (a ``time`` column, or
    indexed by time), or an :class:`InputTable` (returned as it is)."""
    if isinstance(source, InputTable):
        return source
    if interpolation not in INTERPOLATIONS:
        raise ConfigurationError([f"interpolation = {interpolation!r}: allowed {', '.join(map(repr, INTERPOLATIONS))}"])
    if isinstance(source, (str, Path)):
        return _read_csv(Path(source), interpolation)
    if isinstance(source, np.ndarray) and source.dtype.names:
        return _from_columns({n: source[n] for n in source.dtype.names}, interpolation, "input table")
    if hasattr(source, "columns") and hasattr(source, "index"):  # a pandas DataFrame
        cols = list(source.columns)
        if "time" in cols:
            data = {"time": source["time"].to_numpy(), **{c: source[c].to_numpy() for c in cols if c != "time"}}
        else:
            data = {"time": source.index.to_numpy(), **{c: source[c].to_numpy() for c in cols}}
        return _from_columns(data, interpolation, "input table")
    if isinstance(source, Mapping):
        return _from_columns(dict(source), interpolation, "input table")
    raise ConfigurationError([f"inputs = {type(source).__name__}: allowed a CSV file path, a numpy structured array, "
                              "a mapping of columns (time first), a pandas DataFrame or an InputTable"])


SignalEvent = tuple[int, tuple[tuple[int, float], ...]]


class EventStream(Sequence):
    """The events of a plan (``(k, ((column, value), ...))``, k ascending) when input tables drive inputs:
    the scenario's signal events (given) merged with the tables' changes, computed window by window as the
    loop iterates. Indexing walks from the start (the loop only iterates; ``[0]`` is the first event)."""

    def __init__(self, fixed: tuple[SignalEvent, ...], tables: Sequence[tuple[InputTable, tuple[int, ...]]],
                 t0: float, h: float, n: int):
        self.fixed, self.tables, self.t0, self.h, self.n = fixed, tuple(tables), t0, h, n

    def _table_events(self) -> Iterator[SignalEvent]:
        """The instants where some table's value changes (bit for bit), with every table column's value."""
        cols = [c for _, cs in self.tables for c in cs]
        prev = None
        for lo in range(0, self.n, WINDOW):
            k = np.arange(lo, min(lo + WINDOW, self.n))
            t = self.t0 + k * self.h
            vals = np.column_stack([tab.at(t) for tab, _ in self.tables])
            bits = vals.view(np.int64)
            change = np.ones(len(k), dtype=bool)
            change[1:] = np.any(bits[1:] != bits[:-1], axis=1)
            if prev is not None:
                change[0] = bool(np.any(bits[0] != prev))
            prev = bits[-1].copy()
            for kk, row in zip(k[change].tolist(), vals[change].tolist()):
                yield kk, tuple(zip(cols, row))

    def __iter__(self) -> Iterator[SignalEvent]:
        fixed = iter(self.fixed)
        f = next(fixed, None)
        for ev in self._table_events():
            while f is not None and f[0] < ev[0]:
                yield f
                f = next(fixed, None)
            if f is not None and f[0] == ev[0]:
                yield ev[0], f[1] + ev[1]
                f = next(fixed, None)
            else:
                yield ev
        while f is not None:
            yield f
            f = next(fixed, None)

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def __bool__(self) -> bool:
        return bool(self.fixed) or (self.n > 0 and bool(self.tables))

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice) or i < 0:
            return tuple(self)[i]
        ev = next(islice(iter(self), i, None), None)
        if ev is None:
            raise IndexError(i)
        return ev

