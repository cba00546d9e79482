"""One scenario run: system + edits → master → results.csv, metrics.json, tracking.png (and failure.json)."""
from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

from orchestrate import metrics as metrics_mod
from orchestrate import plots
from orchestrate.master import ConfigurationError, Master, Result, RunConfig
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
    plot: bool = True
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
    return m


def run(scenario: Scenario, opts: RunOptions = RunOptions()) -> Outcome:
    system = edit_system(scenario.system(), list(opts.replace), list(opts.add), list(opts.connect))
    scen = scenario.with_parameters(opts.set)
    cfg = RunConfig(stop_time=opts.stop_time if opts.stop_time is not None else scenario.stop_time,
                    step_size=opts.step_size if opts.step_size is not None else scenario.step_size,
                    scheme=opts.scheme, backend=opts.backend, signals=scenario.signals,
                    fmu_dir=opts.fmu_dir or fmu_dir())
    archive = scenario.system_path if scenario.system_path.suffix == ".ssp" else None
    result = Master(system, cfg, scen.parameters, ssp_archive=archive).run()
    m = compute_metrics(scenario, result)
    out = None
    if opts.out is not None:
        out = Path(opts.out)
        out.mkdir(parents=True, exist_ok=True)
        result.write_csv(out / "results.csv")
        (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
        for name in ("failure.json",):
            (out / name).unlink(missing_ok=True)
        if result.failure is not None:
            (out / "failure.json").write_text(json.dumps(result.failure, indent=2) + "\n")
        if opts.plot and result.steps >= 2 and "eM_um" in m:
            e = result[scenario.metrics["position"]] - result[scenario.metrics["reference"]]
            plots.tracking(result.time, e, result[scenario.metrics["input"]],
                           f"{scenario.name}: {scenario.description}", out / "tracking.png")
    return Outcome(scenario, result, m, out)


__all__ = ["run", "RunOptions", "Outcome", "ConfigurationError", "compute_metrics"]
