"""The public Python API for master scripts: load a scenario, edit it, run it, read the result.

::

    import orchestrate as sarc

    scn = sarc.load("ch2-p2p-sdcarc").set("plant.m", 4.0)
    res = sarc.simulate(scn, stop_time=2.0, backend="core")
    res["plant.x"], res.metrics["eM_um"], res.to_pandas()

A scenario is a bundled name (``orchestrate list``), a ``.toml``, a bare ``.ssd`` or an exported ``.ssp``;
its edits (:meth:`Scenario.set`, :meth:`~Scenario.replace_component`, :meth:`~Scenario.add_component`,
:meth:`~Scenario.connect`) are the command line's ``--set``, ``--replace``, ``--add``, ``--connect``.
:func:`simulate` runs it on the FMUs or on the cores in-process, with this master or with an SSP tool
(OSP libcosim, ecos), and returns a :class:`SimulationResult`. Errors are typed and carry the CLI's
messages: a configuration that cannot run raises :class:`ConfigurationError` (every problem at once) before anything runs; a run
that fails midway raises :class:`SimulationError` whose ``result`` holds everything recorded until then
(already written to ``out`` when one was given). Ctrl-C stops a run between two steps; its results so far
and ``failure.json`` are written to ``out``, then the signal takes its course (``KeyboardInterrupt``).

Memory: without ``out`` the whole record is kept (a run whose record would exceed
``RunConfig.memory_limit``, 1 GB, is refused before it starts). With ``out`` the record is written to
``out/results.csv`` as the run goes, in windows of rows, and the indices are computed on the way
(:class:`~orchestrate.metrics.StreamingIndices`, the same numbers): memory stays bounded for any
horizon. Such a result keeps its rows in memory too when they take at most
:data:`KEEP_IN_MEMORY_BYTES`; a longer run's :class:`SimulationResult` holds the metrics and points to
the file (reading a signal from it raises :class:`StreamedResultError`).
"""
from __future__ import annotations

import dataclasses
import difflib
import fnmatch
import json
import logging
import math
import shutil
import signal
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from fmus.common.contract import ParameterError
from orchestrate import metrics as metrics_mod
from orchestrate import plots, progress, ssp
from orchestrate.cosim import ConfigurationError, Master, Plan, Result, SimulationError
from orchestrate.cosim.types import OutputError, Signal, did_you_mean, write_rows
from orchestrate.extras import MissingExtraError
from orchestrate.outputs import (RowFile, RunFolder, check_folder, cut_to_whole_lines, locked, output_error, write_text,
                                 writing_to)
from orchestrate.cosim.inputs import InputTable, read_inputs
from orchestrate.scenario import Edit, RunOptions, Scenario, ScenarioError, load, names, prepare, recorded_columns
from orchestrate.ssp import SSPError

__all__ = ["load", "scenarios", "simulate", "read_result", "read_inputs", "export_ssp", "Scenario", "RunOptions",
           "SimulationResult", "InputTable",
           "ConfigurationError", "ParameterError", "ScenarioError", "SSPError", "SimulationError",
           "StreamedResultError", "OutputError", "MissingExtraError", "KEEP_IN_MEMORY_BYTES"]

log = logging.getLogger("orchestrate")

#: with ``out``, a record up to this size is kept in memory as well as written; a larger one is only
#: streamed to ``out/results.csv`` [bytes]
KEEP_IN_MEMORY_BYTES = 32 << 20
#: a run shows its progress (where a command turned it on) once it has lasted this long [s]
RUN_PROGRESS_DELAY = 2.0
#: rows per window of a streamed run (~1 MB for 30 signals)
STREAM_WINDOW_ROWS = 4096
#: a streamed run's tracking.png keeps each signal's extremes over at most this many intervals, about two per
#: pixel column: a zigzag over more costs the renderer memory in proportion to its length
PLOT_BUCKETS = 2_000


class StreamedResultError(LookupError):
    """The result's rows were streamed to its ``results.csv`` and are not in memory."""


def scenarios() -> list[str]:
    """The names of the bundled scenarios."""
    return names()


@dataclass(frozen=True)
class SimulationResult:
    """One run: labelled signals sampled at t_k = t0 + k h, the §7 indices, and what was run.

    ``res["plant.x"]`` is one signal (a float64 array, row k at ``res.time[k]``); ``res.columns`` names
    them all; ``res.signals`` is the whole record as a numpy structured array (``time`` first).
    """

    scenario: Scenario
    options: RunOptions
    #: the system as run (after the scenario's wiring edits)
    system: ssp.SystemStructure
    #: the master's record (data, timing, log messages)
    record: Result
    #: the indices of spec §7 (``eM_um``, ``eF_um``, ``L2e_um``, ``L2u_V``, ``Cu``) and run statistics
    metrics: dict[str, Any]
    #: the ``results.csv`` the rows were streamed to when they are not kept in memory, else None
    streamed: Path | None = None
    #: the folder :func:`simulate` left the run's files in: ``out``, or ``out/failed/`` for a run that failed
    #: where an earlier run's results are (they stay); None without ``out``
    folder: Path | None = None

    def _rows(self) -> Result:
        if self.streamed is not None:
            raise StreamedResultError(
                f"the {self.steps + 1} rows of this run were streamed to {self.streamed} and not kept in memory "
                f"(more than KEEP_IN_MEMORY_BYTES = {KEEP_IN_MEMORY_BYTES >> 20} MiB); read them from there, "
                "e.g. pandas.read_csv(path)")
        return self.record

    @property
    def time(self) -> np.ndarray:
        return self._rows().time

    @property
    def columns(self) -> list[str]:
        return list(self.record.columns)

    @property
    def data(self) -> np.ndarray:
        return self._rows().data

    @property
    def steps(self) -> int:
        return self.record.steps

    @property
    def failure(self) -> dict | None:
        """What failed (component, FMI call, time, message, last log lines), or None."""
        return self.record.failure

    @property
    def ok(self) -> bool:
        return self.record.failure is None

    def __getitem__(self, name: str) -> np.ndarray:
        return self._rows()[name]

    def __contains__(self, name: str) -> bool:
        return name in self.record.columns

    @property
    def signals(self) -> np.ndarray:
        """The record as a structured array: field ``time`` then one field per signal."""
        record = self._rows()
        dtype = [("time", "f8")] + [(c, "f8") for c in record.columns]
        out = np.empty(len(record.time), dtype=dtype)
        out["time"] = record.time
        for i, c in enumerate(record.columns):
            out[c] = record.data[:, i]
        return out

    def to_pandas(self):
        """A ``pandas.DataFrame`` indexed by time (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as e:
            raise ImportError("SimulationResult.to_pandas needs pandas: pip install pandas") from e
        record = self._rows()
        return pd.DataFrame(record.data, index=pd.Index(record.time, name="time"), columns=list(record.columns))

    def tracking_error(self) -> np.ndarray:
        """e = position − reference, the signals the scenario's indices use (spec §7)."""
        m = self.scenario.metrics
        return self[m["position"]] - self[m["reference"]]

    def plot(self, path: str | Path | None = None, signals: Sequence[str] | None = None):
        """The run's figure, saved to ``path`` (returns the path) or returned (a matplotlib ``Figure``).

        Without ``signals``: the figure ``tracking.png`` holds — position and reference, the tracking error
        over the run and zoomed on the move with the largest error (a run of many moves), the control
        input, the failure marked; titled with the scenario, its edits and how it was run. With
        ``signals``: those of :attr:`columns` (names or glob patterns, ``["plant.x", "controller.*"]``)
        against time, one panel per unit."""
        out = None if path is None else Path(path)
        if signals is not None:
            names = plots.match_signals(list(signals), self.columns)
            when, text = plots.failure_marker(self.failure)
            title = plots.run_title(self.scenario, self.options, self.failure, what=", ".join(names))
            return plots.signals_plot(self.time, {n: self[n] for n in names}, title, out, when, text)
        m = self.scenario.metrics
        return plots.tracking(_tracking_data(self.scenario, self.options, self.failure, self.time,
                                             self[m["position"]], self[m["reference"]], self[m["input"]]), out)

    def recorded_columns(self) -> list[str]:
        """What ``results.csv`` holds: by default the connected signals of the system as run (each
        connection's source output), the scheduled and driven inputs (``[[signals]]``, input tables), the
        index signals and the signals the scenario's ``record`` list and ``options.record`` name or match;
        with ``options.record_all`` every column of the record (every output of every component, then the
        scheduled and driven inputs)."""
        return recorded_columns(self.scenario, self.options, self.system, self.record.columns)

    def save(self, out: str | Path) -> Path:
        """Write ``results.csv``, ``metrics.json``, ``tracking.png`` (when ``options.plot``) and, after a
        failure, ``failure.json`` (first: it is the smallest and says the most) into the folder ``out``;
        files of an earlier run there are replaced. A streamed result's ``results.csv`` is copied; its
        figure is drawn as it streams, by :func:`simulate`. A write the disk refuses raises
        :class:`OutputError`, ``results.csv`` cut back to its whole rows."""
        out = Path(out)
        target = out
        try:
            out.mkdir(parents=True, exist_ok=True)
            if self.failure is not None:
                write_text(out / "failure.json", json.dumps(self.failure, indent=2) + "\n")
            else:
                (out / "failure.json").unlink(missing_ok=True)
            target = out / RUN_JSON
            write_text(target, json.dumps(_metadata(self), indent=2, default=str) + "\n")
            for i, tab in enumerate(self.options.inputs):
                target = out / _inputs_name(i)
                tab.write_csv(target)
            target = out / "results.csv"
            if self.streamed is None:
                self.record.write_csv(target, self.recorded_columns())
            elif self.streamed.resolve() != target.resolve():
                shutil.copyfile(self.streamed, target)
            write_text(out / "metrics.json", json.dumps(self.metrics, indent=2) + "\n")
            (out / "tracking.png").unlink(missing_ok=True)
            target = out / "tracking.png"
            if self.streamed is None and self.options.plot and self.steps >= 2 and "eM_um" in self.metrics:
                self.plot(target)
        except (OSError, OutputError) as e:
            cut_to_whole_lines(out / "results.csv")
            err = e if isinstance(e, OutputError) else output_error(e, Path(e.filename or target))
            if self.failure is None:  # the run was whole; its saving failed: say so where the disk allows
                failure = {"component": "master", "call": "write results", "time_s": None, "message": str(err),
                           "last_log_messages": []}
                try:
                    write_text(out / "failure.json", json.dumps(failure, indent=2) + "\n")
                except OutputError:
                    log.error("failure.json could not be written either: the disk is full")
            raise err from None
        return out


def record_problems(scen: Scenario, opts: RunOptions, columns: Sequence[str]) -> list[str]:
    """Every ``record`` name or pattern (the scenario's, ``options.record``) that matches no signal of the
    run, with the nearest names; the signals a run records are the outputs of its components and the
    inputs it schedules or drives."""
    problems = []
    for origin, patterns in (("record", opts.record), (f"{scen.name}: record", scen.record)):
        for p in patterns:
            if not any(fnmatch.fnmatchcase(c, p) for c in columns):
                near = difflib.get_close_matches(p, columns, n=3, cutoff=0.6)
                comp = p.partition(".")[0]
                same = [c for c in columns if c.partition(".")[0] == comp]
                hint = (f"did you mean {' or '.join(near)}?" if near else
                        f"signals of '{comp}': {', '.join(same)}" if same else
                        f"components: {', '.join(sorted({c.partition('.')[0] for c in columns}))}")
                problems.append(f"{origin} {p!r} matches no signal of the run; {hint}")
    return problems


#: the run's description in its folder: what :func:`read_result` reads back besides the rows
RUN_JSON = "run.json"


def _inputs_name(i: int) -> str:
    return "inputs.csv" if i == 0 else f"inputs-{i + 1}.csv"


def _metadata(res: SimulationResult) -> dict[str, Any]:
    """What :func:`read_result` needs besides ``results.csv``, ``metrics.json`` and ``failure.json``: the
    scenario and the options as run, and the record's statistics."""
    scen, opts, rec = res.scenario, res.options, res.record
    scenario = {f.name: getattr(scen, f.name) for f in fields(Scenario)}
    scenario["system_path"] = str(scen.system_path)
    scenario["signals"] = [dataclasses.asdict(x) for x in scen.signals]
    scenario["edits"] = [dataclasses.asdict(e) for e in scen.edits]
    options = {f.name: getattr(opts, f.name) for f in fields(RunOptions) if f.name != "inputs"}
    for key in ("fmu_dir", "out"):
        options[key] = None if options[key] is None else str(options[key])
    options["inputs"] = [{"file": _inputs_name(i), "interpolation": t.interpolation, "source": t.source}
                         for i, t in enumerate(opts.inputs)]
    return {"scenario": scenario, "options": options, "steps": rec.steps, "wall_s": rec.wall_s, "loop_s": rec.loop_s, "loop_cpu_s": rec.loop_cpu_s,
            "log_messages": rec.log_messages}


def _read_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ScenarioError(f"{path}: cannot read the run's {what} ({e})") from None


def read_result(folder: str | Path) -> SimulationResult:
    """The :class:`SimulationResult` a run saved into ``folder`` (``orchestrate run --out``,
    :meth:`SimulationResult.save`): the rows of ``results.csv`` (bit for bit: they are written in the
    shortest text that reads back as the same double), ``metrics.json``, ``failure.json`` when the run
    failed, and from ``run.json`` the scenario, the options (input tables from ``inputs*.csv``), steps,
    timing and log messages. Its columns are the saved ones (:meth:`~SimulationResult.recorded_columns`
    of the run). A folder without these files raises :class:`ScenarioError` naming what is missing."""
    folder = Path(folder)
    missing = [f for f in ("results.csv", "metrics.json", RUN_JSON) if not (folder / f).is_file()]
    if missing:
        raise ScenarioError(f"{folder}: not a run's folder (no {', '.join(missing)}; a run saved by orchestrate run "
                            "--out or SimulationResult.save holds them)")
    meta = _read_json(folder / RUN_JSON, "description")
    metrics = _read_json(folder / "metrics.json", "indices")
    failure = _read_json(folder / "failure.json", "failure") if (folder / "failure.json").is_file() else None
    sc = dict(meta["scenario"])
    sc["system_path"] = Path(sc["system_path"])
    sc["signals"] = tuple(Signal(x["target"], tuple(x["times"]), tuple(x["values"])) for x in sc["signals"])
    sc["edits"] = tuple(Edit(**e) for e in sc["edits"])
    sc["record"] = tuple(sc["record"])
    scen = Scenario(**sc)
    op = dict(meta["options"])
    for key in ("fmu_dir", "out"):
        op[key] = None if op[key] is None else Path(op[key])
    tables = []
    for t in op.pop("inputs"):
        tab = read_inputs(folder / t["file"], t["interpolation"])
        tables.append(replace(tab, source=t["source"]))
    opts = RunOptions(**op, inputs=tuple(tables))
    path = folder / "results.csv"
    try:
        with open(path, encoding="utf-8") as f:
            header = f.readline().rstrip("\n").split(",")
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=np.float64)
    except (OSError, ValueError) as e:
        raise ScenarioError(f"{path}: cannot read the run's rows ({e})") from None
    if header[0] != "time" or rows.shape[1] not in (0, len(header)):
        raise ScenarioError(f"{path}: a header 'time,component.variable,...' and rows of as many numbers expected")
    rows = rows.reshape(-1, len(header))
    record = Result(rows[:, 0].copy(), header[1:], np.ascontiguousarray(rows[:, 1:]), meta["steps"], meta["wall_s"],
                    failure, meta["log_messages"], loop_s=meta["loop_s"], loop_cpu_s=meta["loop_cpu_s"])
    return SimulationResult(scen, opts, None, record, metrics, folder=folder)


def _tracking_data(scen: Scenario, opts: RunOptions, failure: dict | None, t: np.ndarray, x: np.ndarray,
                   x_ref: np.ndarray, u: np.ndarray) -> plots.TrackingData:
    """What tracking.png shows of a run: its index signals, its title, its failure and planned horizon."""
    m = scen.metrics
    when, text = plots.failure_marker(failure)
    return plots.TrackingData(t, x, x_ref, u, plots.run_title(scen, opts, failure),
                              (m["position"], m["reference"], m["input"]), when, text,
                              opts.stop_time if opts.stop_time is not None else scen.stop_time)


def _options(options: RunOptions | None, kw: dict) -> RunOptions:
    opts = options or RunOptions()
    if not kw:
        return opts
    known = {f.name for f in fields(RunOptions)}
    unknown = sorted(set(kw) - known)
    if unknown:
        raise ConfigurationError([f"simulate: unknown option {k!r}" + (did_you_mean(k, sorted(known)) or
                                                                      f"; options: {', '.join(sorted(known))}")
                                  for k in unknown])
    if "inputs" in kw:
        kw = dict(kw, inputs=_tables(kw["inputs"]))
    return replace(opts, **kw)


def _tables(inputs: Any) -> tuple[InputTable, ...]:
    """``inputs=`` of :func:`simulate`: one table (anything :func:`read_inputs` reads) or a list of them."""
    if inputs is None:
        return ()
    if isinstance(inputs, (list, tuple)):
        return tuple(read_inputs(x) for x in inputs)
    return (read_inputs(inputs),)


def simulate(scenario: Scenario | str | Path, options: RunOptions | None = None, **kw: Any) -> SimulationResult:
    """Run ``scenario`` (a :class:`Scenario`, or a name or path for :func:`load`).

    ``options`` and/or keyword arguments set the :class:`RunOptions` fields (``stop_time``, ``step_size``,
    ``scheme``, ``backend``, ``engine``, ``record_all``, ``record``, ``inputs``, ``fmu_dir``, ``out``,
    ``plot``, ``record_rate``). ``record``: more signals for ``results.csv``, names or glob patterns
    (``"plant.*"``). ``inputs``: a table (or a list of them) driving inputs from time series, anything
    :func:`read_inputs` reads (a CSV file, a numpy structured array, a mapping of columns, a DataFrame);
    each column ``component.input`` replaces that input's connection, if it has one.
    Components stepping at their own rates are the scenario's (``scenario.with_rate("amp", 25000.0)``).
    Raises :class:`ConfigurationError` before anything runs, or :class:`SimulationError` (with
    ``.result``) when a component fails or diverges during the run.

    With ``out``: the folder is checked and locked (another live writer is refused), the run writes into
    a fresh folder inside it and its files are moved in place when it ends (:class:`~orchestrate.outputs.
    RunFolder`; ``result.folder`` says where they are: ``out``, or ``out/failed/`` for a failed run beside
    an earlier run's results, which stay). A write the disk refuses raises :class:`OutputError`, or — during
    a streamed run — stops it as a failure of component ``master``, the rows so far whole.
    """
    scen = scenario if isinstance(scenario, Scenario) else load(scenario)
    opts = _options(options, kw)
    prep = prepare(scen, opts)
    # engine ours: every problem of the configuration is found before anything is written
    planned = _planned(scen, prep, opts) if opts.engine == "ours" else None
    if opts.out is None:
        res = _run(scen, opts, prep, None, planned)
    else:
        out = check_folder(opts.out)
        with locked(out, f"run {scen.name}"), writing_to(out):
            folder = RunFolder(out)
            try:
                res = _run(scen, opts, prep, folder.path, planned)
            except BaseException:
                kept = folder.abandon()
                if kept is not None:
                    log.error("the partial results of the run are kept in %s/", kept)
                raise
            where = folder.install(res.ok)
            res = replace(res, folder=where,
                          streamed=where / "results.csv" if res.streamed is not None else None)
    if res.failure is not None:
        if res.failure.get("signal") is not None:
            # the master stopped between two steps and the results are saved: now the signal takes its
            # course (KeyboardInterrupt for Ctrl-C; the command line's handler ends the command)
            signal.raise_signal(res.failure["signal"])
        raise SimulationError.from_failure(res.failure, result=res)
    return res


def _planned(scen: Scenario, prep, opts: RunOptions) -> tuple[Master, Plan]:
    """This master for the run and its checked plan, with the record patterns checked against its columns
    (raises ConfigurationError listing every problem)."""
    master = prep.master(scheme=opts.scheme, backend=opts.backend, loop=opts.loop)
    plan = master.plan()
    problems = record_problems(scen, opts, plan.columns)
    if problems:
        raise ConfigurationError(problems)
    return master, plan


def _run(scen: Scenario, opts: RunOptions, prep, out: Path | None,
         planned: tuple[Master, Plan] | None = None) -> SimulationResult:
    """The run of :func:`simulate`, its files written into ``out`` (the run's fresh folder) when given;
    ``planned``: :func:`_planned` (engine ``ours``), made before ``out`` was."""
    if opts.engine != "ours":
        from orchestrate import ecos, libcosim, omsimulator

        record = {"libcosim": libcosim, "ecos": ecos, "omsimulator": omsimulator}[opts.engine].simulate(prep)
        problems = record_problems(scen, opts, record.columns)
        if problems:
            raise ConfigurationError(problems)
        res = SimulationResult(scen, opts, prep.system, record, _metrics(scen, prep, record))
        if out is not None:
            res.save(out)
        return res
    master, plan = planned if planned is not None else _planned(scen, prep, opts)
    # shown once the run has lasted RUN_PROGRESS_DELAY s, in simulated seconds (only where a command asked)
    with progress.task(prep.stop_time, f"run {scen.name}", "s simulated", delay=RUN_PROGRESS_DELAY,
                       interval=5.0) as bar:
        if bar.show:
            step = plan.record_step
            master = Master(prep.system, replace(master.config, on_progress=lambda rows: bar.set(rows * step)),
                            prep.parameters, ssp_archive=prep.archive)
        if out is not None and (plan.n_records + 1) * len(plan.columns) * 8 > KEEP_IN_MEMORY_BYTES:
            return _simulate_streamed(scen, opts, prep, master, plan, out)
        record = master.run(plan)
        bar.set(record.steps * plan.record_step)
    res = SimulationResult(scen, opts, prep.system, record, _metrics(scen, prep, record))
    if out is not None:
        res.save(out)
    return res


def _controller_stride(scen: Scenario, prep) -> int:
    """Recorded rows per sampling period of the controller (the component the index signal ``input`` comes
    from), when it steps slower than the rows are recorded; else 1."""
    grid = prep.grid
    comp = scen.metrics["input"].partition(".")[0]
    if grid is None or comp not in grid.factors:
        return 1
    f, r = grid.factors[comp], grid.record_every
    return f // r if f > r and f % r == 0 else 1


def _metrics(scen: Scenario, prep, record: Result) -> dict[str, Any]:
    """The §7 indices at the controller's sampling instants (the recorded rows, thinned to the controller's
    rate when it steps slower than they are recorded)."""
    d = _controller_stride(scen, prep)
    if d == 1:
        return metrics_mod.of_run(scen, record, prep.record_step)
    thin = replace(record, time=record.time[::d], data=record.data[::d], steps=-(-record.steps // d))
    return metrics_mod.of_run(scen, thin, prep.record_step * d)


class _PlotTrace:
    """The rows of tracking.png, kept while a run streams: every row of a short run; of a long one, in
    each interval of ``bucket`` rows the rows where e and u reach their minimum and maximum (the figure
    shows the same envelope at a fraction of the points), with the position and reference there. Stored in
    arrays allocated once: small arrays kept per window would fragment the heap of a long run (RSS grew
    ~4 bytes a row)."""

    def __init__(self, n_rows: int):
        d = max(1, math.ceil(n_rows / PLOT_BUCKETS))
        self.bucket = 1 if d <= 4 else d  # four extremes of up to four rows: every row
        size = n_rows if self.bucket == 1 else 4 * math.ceil(n_rows / self.bucket)
        self.t, self.x, self.x_ref, self.u = (np.empty(size) for _ in range(4))
        self.used = 0

    def add(self, t: np.ndarray, x: np.ndarray, x_ref: np.ndarray, u: np.ndarray) -> None:
        """Rows starting at a multiple of ``bucket`` (the windows are)."""
        d = self.bucket
        e = x - x_ref
        if d == 1:
            keep = slice(None)
        else:
            picks = []
            full = len(t) // d * d
            for lo, hi, shape in ((0, full, (-1, d)), (full, len(t), (1, -1))):  # whole buckets, then the rest
                if hi > lo:
                    E, U = e[lo:hi].reshape(shape), u[lo:hi].reshape(shape)
                    base = lo + np.arange(E.shape[0])[:, None] * E.shape[1]
                    ext = np.stack([np.argmin(E, 1), np.argmax(E, 1), np.argmin(U, 1), np.argmax(U, 1)], 1)
                    picks.append((base + ext).ravel())
            keep = np.unique(np.concatenate(picks))
        k = len(t[keep])
        for dest, src in ((self.t, t), (self.x, x), (self.x_ref, x_ref), (self.u, u)):
            dest[self.used:self.used + k] = src[keep]
        self.used += k

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.t[:self.used], self.x[:self.used], self.x_ref[:self.used], self.u[:self.used]


def _simulate_streamed(scen: Scenario, opts: RunOptions, prep, master: Master, plan: Plan,
                       out: Path) -> SimulationResult:
    """Run ``plan`` writing ``out/results.csv`` window by window, with the indices and the figure's rows
    computed on the way; the result holds no rows (``streamed``)."""
    columns = list(plan.columns)
    recorded = recorded_columns(scen, opts, prep.system, columns)
    idx = [columns.index(c) for c in recorded]
    t0, h, n = plan.start_time, plan.record_step, plan.n_records
    names = [scen.metrics.get(k) for k in ("position", "reference", "input")]
    have = all(name in columns for name in names)
    mass = have and "estimator.m_star_valid" in columns and "estimator.m_star" in columns
    steplike = mass and scen.parameters.get("trajectory", {}).get("profile") == "steplike"
    stream = metrics_mod.StreamingIndices(n, t0, h, mass=mass, steplike=steplike)
    trace = _PlotTrace(n + 1) if opts.plot and have else None
    window = (trace.bucket if trace else 1) * math.ceil(STREAM_WINDOW_ROWS / (trace.bucket if trace else 1))
    j = [columns.index(name) for name in names] if have else []
    jm = [columns.index("estimator.m_star_valid"), columns.index("estimator.m_star")] if mass else []
    csv_path = out / "results.csv"

    with RowFile(csv_path) as f:  # whole windows of rows: a write the disk refuses is cut back
        f.write(",".join(["time"] + recorded) + "\n")
        f.commit()

        refused: list[OutputError] = []

        def on_window(first: int, rows: np.ndarray) -> None:
            if refused:  # the disk refused a window: the run has stopped, this is its last partial window
                return
            t = t0 + np.arange(first, first + len(rows)) * h
            write_rows(f, np.column_stack([t, rows[:, idx]]))
            try:
                f.commit()
            except OutputError as e:
                refused.append(e)
                raise
            if have:
                x, x_ref, u = rows[:, j[0]], rows[:, j[1]], rows[:, j[2]]
                e = x - x_ref
                valid, m_star = (rows[:, jm[0]], rows[:, jm[1]]) if mass else (None, None)
                stream.add(e, u, valid=valid, m_star=m_star, x=x, x_ref=x_ref)
                if trace is not None:
                    trace.add(t, x, x_ref, u)

        cfg = replace(master.config, window_steps=window, on_window=on_window)
        record = Master(prep.system, cfg, prep.parameters, ssp_archive=prep.archive).run(plan)
    metrics = metrics_mod.of_run(scen, record, plan.record_step, stream=stream)
    res = SimulationResult(scen, opts, prep.system, record, metrics, streamed=csv_path)
    res.save(out)
    if trace is not None and record.steps >= 2 and "eM_um" in metrics:
        try:
            plots.tracking(_tracking_data(scen, opts, record.failure, *trace.arrays()), out / "tracking.png")
        except OSError as e:
            raise output_error(e, out / "tracking.png") from None
    return res


def export_ssp(scenario: Scenario | str | Path, out: str | Path, options: RunOptions | None = None,
           **kw: Any) -> Path:
    """Write ``scenario`` (with its edits and the run options' stop time and step) as a self-contained
    SSP archive ``out`` that other SSP tools (OSP libcosim, ecos) run unchanged."""
    from orchestrate import export as export_mod

    scen = scenario if isinstance(scenario, Scenario) else load(scenario)
    opts = _options(options, kw)
    if opts.inputs:
        raise ConfigurationError(["export_ssp: input tables (inputs) cannot be carried into an SSP archive (its Signal "
                                  "FMUs hold piecewise-constant schedules); give the schedule as the scenario's "
                                  "[[signals]], or run the tables with simulate"])
    return export_mod.export(scen, Path(out), opts)
