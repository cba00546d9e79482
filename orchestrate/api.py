"""The public Python API for master scripts: load a scenario, edit it, run it, read the result.

::

    import orchestrate as sarc

    scn = sarc.load("ch2-p2p-sdcarc").set("plant.m", 4.0)
    res = sarc.simulate(scn, stop_time=2.0, backend="core")
    res["plant.x"], res.metrics["eM_um"], res.to_pandas()

A scenario is a bundled name (``orchestrate list``), a ``.toml``, a bare ``.ssd`` or an exported ``.ssp``;
its edits (:meth:`Scenario.set`, :meth:`~Scenario.replace_component`, :meth:`~Scenario.add_component`,
:meth:`~Scenario.connect`) are the command line's ``--set``, ``--replace``, ``--add``, ``--connect``.
:func:`simulate` runs it on the FMUs or on the cores in-process, with this master or with OSP libcosim,
and returns a :class:`SimulationResult`. Errors are typed and carry the CLI's messages: a configuration
that cannot run raises :class:`ConfigurationError` (every problem at once) before anything runs; a run
that fails midway raises :class:`SimulationError` whose ``result`` holds everything recorded until then
(already written to ``out`` when one was given).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from fmus.common.block import ParameterError
from orchestrate import metrics as metrics_mod
from orchestrate import plots, ssp
from orchestrate.engine import ConfigurationError, Master, Result, SimulationError
from orchestrate.scenario import RunOptions, Scenario, ScenarioError, load, names, prepare
from orchestrate.ssp import SSPError
from orchestrate.sweep import SweepError

__all__ = ["load", "scenarios", "simulate", "export_ssp", "Scenario", "RunOptions", "SimulationResult",
           "ConfigurationError", "ParameterError", "ScenarioError", "SSPError", "SimulationError", "USER_ERRORS"]

#: errors a user can fix by changing the input: the CLI prints their message and exits with status 2
USER_ERRORS: tuple[type[Exception], ...] = (ConfigurationError, ScenarioError, SSPError, SweepError, ParameterError)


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

    @property
    def time(self) -> np.ndarray:
        return self.record.time

    @property
    def columns(self) -> list[str]:
        return list(self.record.columns)

    @property
    def data(self) -> np.ndarray:
        return self.record.data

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
        return self.record[name]

    def __contains__(self, name: str) -> bool:
        return name in self.record.columns

    @property
    def signals(self) -> np.ndarray:
        """The record as a structured array: field ``time`` then one field per signal."""
        dtype = [("time", "f8")] + [(c, "f8") for c in self.record.columns]
        out = np.empty(len(self.record.time), dtype=dtype)
        out["time"] = self.record.time
        for i, c in enumerate(self.record.columns):
            out[c] = self.record.data[:, i]
        return out

    def to_pandas(self):
        """A ``pandas.DataFrame`` indexed by time (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as e:
            raise ImportError("SimulationResult.to_pandas needs pandas: pip install pandas") from e
        return pd.DataFrame(self.record.data, index=pd.Index(self.record.time, name="time"),
                            columns=list(self.record.columns))

    def tracking_error(self) -> np.ndarray:
        """e = position − reference, the signals the scenario's indices use (spec §7)."""
        m = self.scenario.metrics
        return self[m["position"]] - self[m["reference"]]

    def plot(self, path: str | Path) -> Path:
        """The thesis-style figure (tracking error and control input against time) saved to ``path``."""
        return plots.tracking(self.time, self.tracking_error(), self[self.scenario.metrics["input"]],
                              f"{self.scenario.name}: {self.scenario.description}", Path(path))

    def recorded_columns(self) -> list[str]:
        """What ``results.csv`` holds by default: the connected signals of the system as run, scheduled
        inputs, the index signals and the scenario's ``record`` list."""
        if self.options.record_all:
            return self.columns
        scen = self.scenario
        cols = {f"{k.start_element}.{k.start_connector}" for k in self.system.connections}
        cols |= {s.target for s in scen.signals} | set(scen.metrics.values()) | set(scen.record)
        cols |= {c for c in self.record.columns if c.startswith("signal_")}
        return [c for c in self.record.columns if c in cols]

    def save(self, out: str | Path) -> Path:
        """Write ``results.csv``, ``metrics.json``, ``tracking.png`` (when ``options.plot``) and, after a
        failure, ``failure.json`` into the folder ``out``; files of an earlier run there are replaced."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        self.record.write_csv(out / "results.csv", self.recorded_columns())
        (out / "metrics.json").write_text(json.dumps(self.metrics, indent=2) + "\n")
        (out / "failure.json").unlink(missing_ok=True)
        (out / "tracking.png").unlink(missing_ok=True)
        if self.failure is not None:
            (out / "failure.json").write_text(json.dumps(self.failure, indent=2) + "\n")
        if self.options.plot and self.steps >= 2 and "eM_um" in self.metrics:
            self.plot(out / "tracking.png")
        return out


def _options(options: RunOptions | None, kw: dict) -> RunOptions:
    opts = options or RunOptions()
    if not kw:
        return opts
    known = {f.name for f in fields(RunOptions)}
    unknown = sorted(set(kw) - known)
    if unknown:
        raise ConfigurationError([f"simulate: unknown option {k!r}; options: {', '.join(sorted(known))}"
                                  for k in unknown])
    return replace(opts, **kw)


def _check_out(out: Path) -> None:
    """The results folder must be writable before the run starts, not after it."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigurationError([f"out = {str(out)!r}: cannot write results there ({e.strerror or e})"]) from None


def simulate(scenario: Scenario | str | Path, options: RunOptions | None = None, **kw: Any) -> SimulationResult:
    """Run ``scenario`` (a :class:`Scenario`, or a name or path for :func:`load`).

    ``options`` and/or keyword arguments set the :class:`RunOptions` fields (``stop_time``, ``step_size``,
    ``scheme``, ``backend``, ``engine``, ``record_all``, ``fmu_dir``, ``out``, ``plot``). Raises
    :class:`ConfigurationError` before anything runs, or :class:`SimulationError` (with ``.result``) when
    a component fails during the run.
    """
    scen = scenario if isinstance(scenario, Scenario) else load(scenario)
    opts = _options(options, kw)
    prep = prepare(scen, opts)
    if opts.out is not None:
        _check_out(Path(opts.out))
    if opts.engine == "libcosim":
        from orchestrate import libcosim

        record = libcosim.simulate(prep)
    else:
        cfg = prep.run_config(scheme=opts.scheme, backend=opts.backend)
        record = Master(prep.system, cfg, prep.parameters, ssp_archive=prep.archive).run()
    res = SimulationResult(scen, opts, prep.system, record,
                           metrics_mod.of_run(scen, record, prep.step_size))
    if opts.out is not None:
        res.save(opts.out)
    if record.failure is not None:
        raise SimulationError.from_failure(record.failure, result=res)
    return res


def export_ssp(scenario: Scenario | str | Path, out: str | Path, options: RunOptions | None = None,
           **kw: Any) -> Path:
    """Write ``scenario`` (with its edits and the run options' stop time and step) as a self-contained
    SSP archive ``out`` that other SSP tools (OSP libcosim) run unchanged."""
    from orchestrate import export as export_mod

    scen = scenario if isinstance(scenario, Scenario) else load(scenario)
    return export_mod.export(scen, Path(out), _options(options, kw))
