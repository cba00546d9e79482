"""The master's data model: its errors, signals on unconnected inputs, the run configuration, the result."""
from __future__ import annotations

import bisect
import difflib
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

__all__ = ["ConfigurationError", "OutputError", "SimulationError", "Signal", "RunConfig", "Result", "WindowSink",
           "ProgressSink", "PROGRESS_ROWS", "LOOPS", "close_matches", "did_you_mean", "write_rows"]

#: ``on_window(first_row_index, rows)``: receives every full window of a streamed run, then the last one
WindowSink = Callable[[int, np.ndarray], None]
#: ``on_progress(rows_done)``: hears where a run is, every ``RunConfig.progress_rows`` rows
ProgressSink = Callable[[int], None]
#: rows between two calls of ``on_progress`` (about 3 s of simulated time at 2.5 kHz; a multiple of the
#: divergence check's scan, which the loop also runs where it tells the progress)
PROGRESS_ROWS = 8192


def write_rows(f: TextIO, rows: np.ndarray) -> None:
    """Write the 2-D array ``rows`` to the text file ``f`` as CSV lines, every double in its shortest
    representation that reads back as the same double (Python's ``repr``): a run read back from its CSV is
    the run in memory, bit for bit. As fast as ``np.savetxt`` with a fixed ``%.15g``
    (see docs/decisions.md)."""
    if rows.size == 0:
        return
    line = ",".join(["%r"] * rows.shape[1]) + "\n"
    f.write("".join([line % tuple(row) for row in rows.tolist()]))


def close_matches(name: str, candidates: Iterable[str], n: int = 3) -> list[str]:
    """The ``candidates`` a user most likely meant by ``name``, in the order given: those whose last
    dotted part is ``name`` (``k1`` -> ``sdcarc.k1``), then the closest spellings of the whole name or of
    its last part (difflib, case ignored); at most ``n``."""
    cands = list(dict.fromkeys(candidates))
    low = name.lower()
    last = {c: c.lower().rsplit(".", 1)[-1] for c in cands}
    exact = [c for c in cands if last[c] == low or c.lower().endswith("." + low)]
    close = set(difflib.get_close_matches(low, [c.lower() for c in cands], n=n, cutoff=0.6))
    close_last = set(difflib.get_close_matches(low, list(last.values()), n=n, cutoff=0.75))
    near = [c for c in cands if c.lower() in close] + [c for c in cands if "." in c and last[c] in close_last]
    return list(dict.fromkeys(exact + near))[:n]


def did_you_mean(name: str, candidates: Iterable[str], n: int = 3) -> str:
    """``"; did you mean 'a' or 'b'?"`` for :func:`close_matches`, or ``""`` when nothing is close."""
    found = close_matches(name, candidates, n)
    if not found:
        return ""
    quoted = [f"'{c}'" for c in found]
    return "; did you mean " + (quoted[0] if len(quoted) == 1 else ", ".join(quoted[:-1]) + " or " + quoted[-1]) + "?"


class ConfigurationError(ValueError):
    """The system cannot be run as configured; ``problems`` lists every problem found."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__(problems[0] if len(problems) == 1 else
                         f"{len(problems)} problems:\n  - " + "\n  - ".join(problems))


class OutputError(RuntimeError):
    """Results could not be written (a full disk, a quota, a folder that became read-only): the message
    names the file and the cause; ``path`` and ``errno`` say which and why (see :mod:`orchestrate.outputs`)."""

    def __init__(self, message: str, path: Path | None = None, errno: int | None = None):
        super().__init__(message)
        self.path, self.errno = path, errno


class SimulationError(RuntimeError):
    """A component failed during the run. Carries what is needed for ``failure.json``."""

    def __init__(self, component: str, call: str, time: float, message: str, log_messages: list[str]):
        self.component, self.call, self.time, self.log_messages = component, call, time, log_messages
        super().__init__(f"{component}: {call} failed at t = {time:.6g} s: {message}")

    #: the partial result of the run that failed, where the caller keeps one (the public API does)
    result = None
    #: the number of the signal that interrupted the run (component ``master``), else None
    signal: int | None = None

    def as_dict(self) -> dict:
        return {"component": self.component, "call": self.call, "time_s": self.time,
                "message": str(self), "last_log_messages": self.log_messages}

    @classmethod
    def from_failure(cls, failure: dict, result=None) -> "SimulationError":
        """The error a failure record (``as_dict``, ``failure.json``) describes, carrying ``result``."""
        err = cls.__new__(cls)
        RuntimeError.__init__(err, failure["message"])
        err.component, err.call, err.time = failure["component"], failure["call"], failure["time_s"]
        err.log_messages, err.result = list(failure["last_log_messages"]), result
        err.signal = failure.get("signal")
        return err


@dataclass(frozen=True)
class Signal:
    """A piecewise-constant signal applied to an unconnected input: value[i] from times[i] on."""

    target: str
    times: tuple[float, ...]
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.times) != len(self.values) or not self.times:
            raise ValueError(f"signal {self.target}: times and values must be non-empty and of equal length")
        if any(b < a for a, b in zip(self.times, self.times[1:])):
            raise ValueError(f"signal {self.target}: times must be non-decreasing")

    @property
    def component(self) -> str:
        return self.target.partition(".")[0]

    @property
    def input(self) -> str:
        return self.target.partition(".")[2]

    def at(self, t: float) -> float:
        # same rule as fmus.signal.source.SignalSource, which carries the schedule in exported SSPs
        i = bisect.bisect_right(self.times, t + 1e-12) - 1
        return 0.0 if i < 0 else self.values[i]


#: the values of :attr:`RunConfig.loop`
LOOPS = ("auto", "compiled", "python")


@dataclass(frozen=True)
class RunConfig:
    stop_time: float
    step_size: float = 1.0 / 2500.0
    start_time: float = 0.0
    scheme: str = "gauss-seidel"
    backend: str = "fmu"
    signals: tuple[Signal, ...] = ()
    fmu_dir: Path | None = None
    #: forward FMU log messages of status OK too (debug)
    verbose_fmu_log: bool = False
    #: keep every step's wall time in ``Result.step_wall`` (benchmarks)
    record_step_times: bool = False
    #: streaming (long runs, soak): keep only ``window_steps`` rows in memory and hand every full window,
    #: and the last partial one, to ``on_window(first_row_index, rows)``; ``Result.data`` is then empty
    window_steps: int = 0
    on_window: WindowSink | None = None
    #: record row N, the exchange row at the stop time t_N = T after the last step (see the master's
    #: docstring for what it holds); off for consumers that summarize steps, not rows (soak)
    stop_row: bool = True
    #: a record kept in memory (not streaming) larger than this is refused before the run [bytes]
    memory_limit: int = 1 << 30
    #: (component, rate [Hz]) for components stepping at another rate than 1 / step_size (multi-rate,
    #: see :mod:`orchestrate.cosim.plan`)
    rates: tuple[tuple[str, float], ...] = ()
    #: the rate rows are recorded at [Hz]; None: the base rate 1 / step_size
    record_rate: float | None = None
    #: (component, where its rate was given: ``--rate``, ``s.toml: [rates]``), and where ``record_rate``
    #: was: the words a refused rate is reported in
    rate_labels: tuple[tuple[str, str], ...] = ()
    record_rate_label: str = "record_rate"
    #: tables driving inputs, each column into the input it names: :class:`orchestrate.cosim.inputs.InputTable`
    #: (not imported here: that module builds on these types)
    inputs: tuple = ()
    #: hears the number of rows done every ``progress_rows`` rows (a progress bar; never during a step)
    on_progress: ProgressSink | None = None
    progress_rows: int = PROGRESS_ROWS
    #: the stepping loop: 'compiled' (the plan's FMI calls from compiled code: every component an FMU),
    #: 'python' (the reference, the same calls from Python), 'auto' (compiled where it can run)
    loop: str = "auto"

    def __post_init__(self) -> None:
        problems = []
        if not (math.isfinite(self.step_size) and self.step_size > 0):
            problems.append(f"step_size = {self.step_size!r}: must be a finite number > 0 s")
        if not (math.isfinite(self.stop_time) and self.stop_time > self.start_time):
            problems.append(f"stop_time = {self.stop_time!r}: must be finite and > start_time = {self.start_time}")
        if self.scheme not in ("gauss-seidel", "jacobi"):
            problems.append(f"scheme = {self.scheme!r}: allowed 'gauss-seidel' or 'jacobi'")
        if self.backend not in ("fmu", "core"):
            problems.append(f"backend = {self.backend!r}: allowed 'fmu' or 'core'")
        if self.loop not in LOOPS:
            problems.append(f"loop = {self.loop!r}: allowed {', '.join(map(repr, LOOPS))}")
        if self.window_steps < 0 or (self.window_steps > 0) != (self.on_window is not None):
            problems.append("window_steps > 0 and on_window go together (streaming); window_steps = "
                            f"{self.window_steps!r}")
        if problems:
            raise ConfigurationError(problems)

    @property
    def n_steps(self) -> int:
        return int(round((self.stop_time - self.start_time) / self.step_size))

    @property
    def streaming(self) -> bool:
        return self.window_steps > 0


@dataclass
class Result:
    """Recorded signals: row k is the communication point t_k = t0 + k h.

    A complete run of N steps has N + 1 rows (the last one at the stop time, ``RunConfig.stop_row``);
    ``steps`` counts the steps done, so rows ``0 .. steps - 1`` are the sampling instants of the steps.

    A signal is read by its label, ``result["plant.x"]``; ``result.signals()`` maps every label to its
    column.
    """

    time: np.ndarray
    columns: list[str]
    data: np.ndarray
    steps: int
    wall_s: float
    failure: dict | None = None
    log_messages: dict[str, list[str]] = field(default_factory=dict)
    #: wall time of the stepping loop alone (no instantiation, initialization or teardown) [s]
    loop_s: float | None = None
    #: CPU time of this process over the stepping loop [s] (insensitive to other processes' load)
    loop_cpu_s: float | None = None
    #: wall time of each step [s], when ``RunConfig.record_step_times``
    step_wall: np.ndarray | None = None

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"no signal {name!r}; recorded: {', '.join(self.columns)}") from None

    def signals(self) -> dict[str, np.ndarray]:
        """Every recorded signal by its label (``component.variable``), as views of ``data``."""
        return {name: self.data[:, j] for j, name in enumerate(self.columns)}

    def write_csv(self, path: Path, columns: list[str] | None = None) -> None:
        """``time`` then the given columns (default all), each double as it reads back (:func:`write_rows`)."""
        cols = self.columns if columns is None else [c for c in self.columns if c in set(columns)]
        idx = [self.columns.index(c) for c in cols]
        with open(path, "w", encoding="utf-8") as f:
            f.write(",".join(["time"] + cols) + "\n")
            write_rows(f, np.column_stack([self.time, self.data[:, idx]]))
