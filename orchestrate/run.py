"""One scenario run: system + edits → master → results.csv, metrics.json, tracking.png (and failure.json)."""
from __future__ import annotations

import json
import logging
import os

import numpy as np
from dataclasses import dataclass, field
from pathlib import Path

from orchestrate import metrics as metrics_mod
from orchestrate import plots
from orchestrate.engine import ConfigurationError, Master, Result, RunConfig
from orchestrate.scenario import Scenario, edit_system

log = logging.getLogger("orchestrate")
REPO = Path(__file__).resolve().parent.parent
DEFAULT_FMU_DIR = REPO / "dist" / "fmus"


def fmu_dir() -> Path:
    return Path(os.environ.get("SARC_FMU_DIR", DEFAULT_FMU_DIR))


@dataclass(frozen=True)
class RunOptions:
    """Everything a run can change besides the scenario itself (the CLI's options)."""

    out: Path | None = None
    stop_time: float | None = None
    step_size: float | None = None
    set: dict = field(default_factory=dict)
    replace: tuple[str, ...] = ()
    add: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    scheme: str = "gauss-seidel"
    backend: str = "fmu"
    #: "ours" (this master) or "libcosim" (the scenario exported to SSP and run by OSP libcosim)
    engine: str = "ours"
    plot: bool = True
    #: write every output of every component to results.csv (default: the connected signals, scheduled
    #: inputs, the index signals and the scenario's ``record`` list)
    record_all: bool = False
    fmu_dir: Path | None = None


@dataclass
class Outcome:
    scenario: Scenario
    result: Result
    metrics: dict
    out: Path | None

    @property
    def ok(self) -> bool:
        return self.result.failure is None


def recorded_columns(scenario: Scenario, system, result: Result) -> list[str]:
    """The connected signals of the system as run (after --add/--connect edits), plus the requested ones."""
    cols = {f"{k.start_element}.{k.start_connector}" for k in system.connections}
    cols |= {s.target for s in scenario.signals} | set(scenario.metrics.values()) | set(scenario.record)
    cols |= {c for c in result.columns if c.startswith("signal_")}
    return [c for c in result.columns if c in cols]


def compute_metrics(scenario: Scenario, result: Result) -> dict:
    m = {"steps": result.steps, "wall_s": round(result.wall_s, 4),
         "us_per_step": round(1e6 * result.wall_s / max(result.steps, 1), 2),
         "sim_time_s": round(result.steps * scenario.step_size, 6)}
    try:
        e = result[scenario.metrics["position"]] - result[scenario.metrics["reference"]]
        u = result[scenario.metrics["input"]]
    except KeyError as err:
        m["metrics_error"] = str(err)
        return m
    if result.steps >= 2:
        m.update(metrics_mod.indices(result.time, e, u))
        if "estimator.m_star_valid" in result.columns:
            steplike = scenario.parameters.get("trajectory", {}).get("profile") == "steplike"
            m.update(metrics_mod.mass_switch(result.time, e, result["estimator.m_star_valid"],
                                             result["estimator.m_star"], result[scenario.metrics["position"]],
                                             result[scenario.metrics["reference"]] if steplike else None))
    return m


def _run_libcosim(scenario: Scenario, opts: RunOptions) -> tuple[Result, object]:
    """Export, then run in OSP libcosim (Jacobi). Row k is libcosim's sample at t_k, k = 0..N-1."""
    import tempfile
    import time as _time

    from fmpy import read_model_description

    from orchestrate import libcosim
    from orchestrate.export import build_system, export

    if opts.scheme != "gauss-seidel" or opts.backend != "fmu":
        raise ConfigurationError(["--engine libcosim runs the exported FMUs with libcosim's own (Jacobi) "
                                  "algorithm; --scheme and --backend do not apply"])
    system, files = build_system(scenario, opts)
    signals = []
    for comp in system.components:
        md = read_model_description(str(files[comp.name]))
        signals += [(comp.name, v.name) for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    stop = system.stop_time
    with tempfile.TemporaryDirectory(prefix="sarc_libcosim_") as tmp:
        archive = export(scenario, Path(tmp) / f"{scenario.name}.ssp", opts)
        t0 = _time.perf_counter()
        failure = None
        try:
            data = libcosim.run_ssp(archive, stop, system.step_size, signals)
        except (libcosim.LibcosimError, ValueError) as e:
            data, failure = None, {"component": "libcosim", "call": "simulate_until", "time_s": None,
                                   "message": str(e), "last_log_messages": []}
        wall = _time.perf_counter() - t0
    if data is None:
        return Result(np.empty(0), [], np.empty((0, 0)), 0, wall, failure), system
    cols = [f"{c}.{v}" for c, v in signals]
    n = len(data["t"]) - 1
    return Result(data["t"][:n], cols, np.column_stack([data[c][:n] for c in cols]), n, wall), system


def run(scenario: Scenario, opts: RunOptions = RunOptions()) -> Outcome:
    if opts.engine == "libcosim":
        result, system = _run_libcosim(scenario, opts)
        return _finish(scenario, system, result, opts)
    if opts.engine != "ours":
        raise ConfigurationError([f"engine = {opts.engine!r}: allowed 'ours' or 'libcosim'"])
    system = edit_system(scenario.system(), list(opts.replace), list(opts.add), list(opts.connect))
    scen = scenario.with_parameters(opts.set)
    cfg = RunConfig(stop_time=opts.stop_time if opts.stop_time is not None else scenario.stop_time,
                    step_size=opts.step_size if opts.step_size is not None else scenario.step_size,
                    scheme=opts.scheme, backend=opts.backend, signals=scenario.signals,
                    fmu_dir=opts.fmu_dir or fmu_dir())
    archive = scenario.system_path if scenario.system_path.suffix == ".ssp" else None
    result = Master(system, cfg, scen.parameters, ssp_archive=archive).run()
    return _finish(scenario, system, result, opts)


def _finish(scenario: Scenario, system, result: Result, opts: RunOptions) -> Outcome:
    m = compute_metrics(scenario, result)
    out = None
    if opts.out is not None:
        out = Path(opts.out)
        out.mkdir(parents=True, exist_ok=True)
        result.write_csv(out / "results.csv", None if opts.record_all else recorded_columns(scenario, system, result))
        (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
        (out / "failure.json").unlink(missing_ok=True)  # from an earlier run into the same folder
        if result.failure is not None:
            (out / "failure.json").write_text(json.dumps(result.failure, indent=2) + "\n")
        if opts.plot and result.steps >= 2 and "eM_um" in m:
            e = result[scenario.metrics["position"]] - result[scenario.metrics["reference"]]
            plots.tracking(result.time, e, result[scenario.metrics["input"]],
                           f"{scenario.name}: {scenario.description}", out / "tracking.png")
    return Outcome(scenario, result, m, out)


__all__ = ["run", "RunOptions", "Outcome", "ConfigurationError", "compute_metrics"]
