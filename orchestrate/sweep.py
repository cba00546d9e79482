"""``orchestrate sweep SPEC.toml``: many closed-loop runs of one scenario over a parameter grid or a seeded
Monte-Carlo sample, in parallel worker processes (each with its own FMU instances).

Spec (``orchestrate/sweeps/*.toml`` are bundled examples)::

    description = "..."
    scenario = ["ch2-p2p-sdcarc", "ch2-p2p-pid"]   # a name or .toml path; a list: the first that exists
    stop_time = 10.0                   # optional, default the scenario's
    backend = "fmu"                    # or "core" (the same cores in-process, faster)
    metrics = ["eM_um", "eF_um"]       # columns of the summary plot (all indices are recorded)
    samples = 20                       # Monte-Carlo draws (only with [random]); default 1
    seed = 1                           # seed of the draws
    [[signals]]                        # optional: replace (same target) or add scenario signals
    target = "plant.u_dist"
    times = [0.0, 3.0]
    values = [0.0, 1.0]
    [grid]                             # cartesian product of the lists
    "plant.m" = [1.5, 3.0, 4.5, 6.0]
    "signal.plant.u_dist.values.1" = [0.5, 1.0]
    [random]                           # drawn per run from numpy's default_rng(seed)
    "plant.noise_seed" = { integers = [0, 1000] }
    "signal.plant.u_dist.times.1" = { uniform = [2.0, 4.0] }

Parameter keys: ``component.parameter`` (as ``--set``; e.g. ``plant.m``, ``controller.pid.Kp``,
``plant.noise_seed``) or ``signal.<component>.<input>.values.<i>`` / ``.times.<i>`` (entry i of a
signal: amplitude and timing of a disturbance). Distributions: ``uniform = [lo, hi]``,
``normal = [mean, std]``, ``integers = [lo, hi]`` (inclusive), ``choice = [...]``. The file is checked
against :data:`SCHEMA` (every problem named at once); its keys against the scenario's components,
their parameters and its signals before any run (:func:`check_names`, with the nearest name).

Runs = grid points × samples, in a fixed order; each has an id derived from its parameters. Results go
to ``OUT/results.csv`` (one row per run: id, parameters, status, error, metrics), appended as runs
finish, so an interrupted sweep resumes where it stopped (rows with status ok or failed are kept, runs
that errored are retried). A run that fails is a row with its error, never a lost sweep. At the end
``results.parquet`` is written too when pyarrow is installed, and ``summary.png`` plots the metrics.

Executors (:class:`orchestrate.runs.Executor`): a local Dask cluster (``--workers N`` processes, one
thread each: pythonfmu FMUs of one process share one interpreter), a plain process pool (``--executor
processes``), or an existing Dask distributed cluster (``--scheduler tcp://host:8786``), whose workers must
have this package installed and the FMU folder at the same path.
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, as a package before 3.11
    import tomli as tomllib

from orchestrate import api, plots, schema
from orchestrate import scenario as scenario_mod
from orchestrate.cosim import Signal
from orchestrate.outputs import check_folder, locked, write_text, writing_to
from orchestrate.errors import USER_ERRORS
from orchestrate.extras import require
from orchestrate.progress import task as progress_task
from orchestrate.runs import (Executor, ResultsTable, SweepError, changed_keys, check_scheduler, config_key,
                              read_json, run_id, sorted_rows)
from orchestrate.schema import Key

__all__ = ["Spec", "SweepError", "SCHEMA", "METRICS", "load_spec", "runs", "configuration", "check_names", "run_one",
           "sweep"]

log = logging.getLogger("orchestrate")
SWEEP_DIR = Path(__file__).resolve().parent / "sweeps"
METRICS = ("eM_um", "eF_um", "L2e_um", "L2u_V", "Cu", "steps", "wall_s", "us_per_step")
FIXED = ("run_id", "status", "error")
#: how ``sweep --executor`` names the executors (:data:`orchestrate.runs.EXECUTORS`)
POOLS = ("dask", "processes")


@dataclass
class Spec:
    name: str
    scenario: str
    description: str = ""
    stop_time: float | None = None
    backend: str = "fmu"
    metrics: tuple[str, ...] = ("eM_um", "eF_um")
    samples: int = 1
    seed: int = 0
    signals: list = field(default_factory=list)
    grid: dict = field(default_factory=dict)
    random: dict = field(default_factory=dict)

    @property
    def keys(self) -> list[str]:
        return list(self.grid) + [k for k in self.random if k not in self.grid]


def _key_problem(table: str, key: str) -> str | None:
    if key.startswith("signal."):
        parts = key.split(".")
        if len(parts) != 5 or parts[3] not in ("values", "times") or not parts[4].isdigit():
            return (f"{table} key {key!r}: expected 'signal.<component>.<input>.values.<i>' or "
                    "'.times.<i>'")
        return None
    comp, dot, param = key.partition(".")
    if not dot or not comp or not param:
        return (f"{table} key {key!r}: expected 'component.parameter' (e.g. 'plant.m') or "
                "'signal.<component>.<input>.values.<i>'")
    return None


def _distribution(v: Any) -> bool:
    if not (isinstance(v, dict) and len(v) == 1):
        return False
    kind, a = next(iter(v.items()))
    if kind == "choice":
        return schema.array_of(schema.scalar, non_empty=True)(a)
    if not (isinstance(a, list) and len(a) == 2):
        return False
    if kind == "integers":
        return all(schema.integer(-2**63)(x) for x in a) and a[0] <= a[1]
    if kind in ("uniform", "normal"):
        return all(schema.finite(x) for x in a) and (a[0] <= a[1] if kind == "uniform" else a[1] >= 0)
    return False


def _spec_problems(raw: Mapping[str, Any]) -> list[str]:
    out = [p for table in ("grid", "random") for key in raw.get(table, {}) if (p := _key_problem(table, key))]
    samples = raw.get("samples", 1)
    if samples > 1 and not raw.get("random"):
        out.append(f"samples = {samples} needs a [random] table (the draws are of its keys)")
    return out


#: the keys of a sweep spec (the module docstring shows them in use)
SCHEMA = schema.Table({
    "description": Key("a string", schema.string),
    "scenario": Key("a scenario name or .toml path, or a non-empty array of them",
                    lambda v: isinstance(v, str) or schema.array_of(schema.string, non_empty=True)(v), required=True),
    "stop_time": Key("a finite number > 0 [s]", schema.positive),
    "backend": Key("'fmu' or 'core'", schema.one_of("fmu", "core")),
    "metrics": Key(f"an array of {', '.join(METRICS)}", schema.array_of(schema.one_of(*METRICS))),
    "samples": Key("an integer >= 1", schema.integer(1)),
    "seed": Key("an integer >= 0", schema.integer(0)),
    "signals": scenario_mod.SIGNALS,
    "grid": Key("a table [grid] of key = [values]", schema.table,
                entries=Key("a non-empty array of numbers, booleans or strings",
                            schema.array_of(schema.scalar, non_empty=True))),
    "random": Key("a table [random] of key = {distribution = [...]}", schema.table,
                  entries=Key("one of {uniform = [lo, hi]} (lo <= hi), {normal = [mean, std]} (std >= 0), "
                              "{integers = [lo, hi]} (integers, inclusive), {choice = [value, ...]}", _distribution)),
}, check=_spec_problems)


def _spec_path(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = SWEEP_DIR / f"{name_or_path}.toml"
    if not path.exists():
        known = sorted(p.stem for p in SWEEP_DIR.glob("*.toml"))
        raise SweepError(f"unknown sweep {name_or_path!r}{schema.did_you_mean(name_or_path, known)}; bundled: "
                         f"{', '.join(known)}")
    return path


def _chosen_scenario(path: Path, candidates: str | list[str]) -> str:
    """The first of ``candidates`` that exists: a bundled name, or a .toml path (relative to the spec)."""
    cands = [candidates] if isinstance(candidates, str) else list(candidates)
    for c in cands:
        p = Path(c)
        if p.suffix == ".toml":
            full = p if p.is_absolute() else path.parent / p
            if full.exists():
                return str(full)
        elif (scenario_mod.SCENARIO_DIR / f"{c}.toml").exists():
            return c
    raise SweepError(f"{path}: none of the scenarios {cands} exists"
                     f"{schema.did_you_mean(cands[0], scenario_mod.names())}; known: {', '.join(scenario_mod.names())}")


def load_spec(name_or_path: str) -> Spec:
    """The sweep spec of a bundled name or a .toml path; :class:`SweepError` naming every problem of the
    file (:data:`SCHEMA`). The parameter names are checked against the scenario by :func:`check_names`."""
    path = _spec_path(name_or_path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:
        raise SweepError(f"{path}: not a UTF-8 text file ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{path}: {e}") from None
    problems = schema.problems(raw, SCHEMA)
    if problems:
        raise SweepError(f"{path}: " + "; ".join(problems))
    return Spec(name=path.stem, scenario=_chosen_scenario(path, raw["scenario"]),
                description=raw.get("description", ""),
                stop_time=float(raw["stop_time"]) if "stop_time" in raw else None,
                backend=raw.get("backend", "fmu"), metrics=tuple(raw.get("metrics", ("eM_um", "eF_um"))),
                samples=raw.get("samples", 1), seed=raw.get("seed", 0), signals=list(raw.get("signals", [])),
                grid=dict(raw.get("grid", {})), random=dict(raw.get("random", {})))


def _with_signals(scen: scenario_mod.Scenario, signals: list[dict]) -> scenario_mod.Scenario:
    """``scen`` with the spec's ``[[signals]]``, each replacing the scenario's into the same target."""
    if not signals:
        return scen
    own = {s.target: s for s in scen.signals}
    for s in signals:
        own[s["target"]] = Signal(s["target"], tuple(float(x) for x in s["times"]),
                                  tuple(float(x) for x in s["values"]))
    return dataclasses.replace(scen, signals=tuple(own.values()))


def check_names(spec: Spec, fmu_dir: Path) -> None:
    """Refuse, before any run, a spec whose ``[grid]`` or ``[random]`` key names no parameter of a component
    of its scenario (``component.parameter``) or no entry of one of its signals: one :class:`SweepError`
    naming every such key with the nearest existing name. Also raises what every run would fail on (an
    FMU not found, a wiring edit that cannot be applied): :class:`ConfigurationError`."""
    scen = _with_signals(api.load(spec.scenario), spec.signals)
    prep = scenario_mod.prepare(scen, scenario_mod.RunOptions(stop_time=spec.stop_time, backend=spec.backend,
                                                              fmu_dir=fmu_dir))
    plan = prep.master(backend=spec.backend).plan()
    signals = {s.target: s for s in scen.signals}
    problems = []
    for table, keys in (("grid", spec.grid), ("random", spec.random)):
        for key in keys:
            if key.startswith("signal."):
                _, comp, port, what, index = key.split(".")
                sig = signals.get(f"{comp}.{port}")
                if sig is None:
                    problems.append(f"{table} key {key!r}: the scenario has no signal into {comp}.{port}"
                                    f"{schema.did_you_mean(f'{comp}.{port}', list(signals))} (signals: "
                                    f"{', '.join(signals) or 'none'})")
                elif int(index) >= len(sig.times):
                    problems.append(f"{table} key {key!r}: signal {sig.target} has {len(sig.times)} {what} "
                                    f"(indices 0 to {len(sig.times) - 1})")
                continue
            comp, _, param = key.partition(".")
            if comp not in plan.components:
                problems.append(f"{table} key {key!r}: no component {comp!r} in scenario {scen.name}"
                                f"{schema.did_you_mean(comp, list(plan.components))}; components: "
                                f"{', '.join(plan.components)}")
                continue
            params = [n for n, v in plan.components[comp].variables.items() if v.causality == "parameter"]
            if param not in params:
                near = schema.did_you_mean(param, params, prefix=f"{comp}.")
                problems.append(f"{table} key {key!r}: component {comp!r} has no parameter {param!r}"
                                + (near or f"; its parameters: {', '.join(sorted(params))}"))
    if problems:
        raise SweepError(f"sweep {spec.name} on {scen.name}: " + "; ".join(problems))


def runs(spec: Spec) -> list[dict]:
    """Every run's parameters, in a fixed order (grid order, then sample index)."""
    import numpy as np

    rng = np.random.default_rng(spec.seed)
    points = [dict(zip(spec.grid, combo)) for combo in itertools.product(*spec.grid.values())] or [{}]
    out = []
    for point in points:
        for _ in range(spec.samples if spec.random else 1):
            params = dict(point)
            for key, dist in spec.random.items():
                kind, a = next(iter(dist.items()))
                if kind == "uniform":
                    v = float(rng.uniform(a[0], a[1]))
                elif kind == "normal":
                    v = float(rng.normal(a[0], a[1]))
                elif kind == "integers":
                    v = int(rng.integers(a[0], a[1], endpoint=True))
                else:
                    v = a[int(rng.integers(len(a)))]
                params[key] = v
            out.append(params)
    return out


def _sha(paths: list[Path]) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode() + b"\0" + p.read_bytes())
    return h.hexdigest()[:16]


def configuration(spec: Spec, fmu_dir: Path) -> dict[str, object]:
    """Everything besides a run's own parameters that its numbers depend on: the scenario's files, the
    spec's run settings, the FMU files it runs (FMU backend) or the cores' source (core backend). Rows of
    an ``--out`` are reused only under the same configuration."""
    given = Path(spec.scenario)
    toml = given if given.suffix == ".toml" else scenario_mod.SCENARIO_DIR / f"{spec.scenario}.toml"
    scen = scenario_mod.load(spec.scenario)
    system = scen.system()
    conf: dict[str, object] = {"scenario": _sha([toml, scen.system_path]), "stop_time": spec.stop_time,
                               "backend": spec.backend, "signals": spec.signals}
    if spec.backend == "fmu":
        files = sorted({fmu_dir / Path(c.source).name for c in system.components
                        if (fmu_dir / Path(c.source).name).is_file()})
        conf["fmus"] = _sha(files)
    else:
        import fmus

        root = Path(fmus.__file__).parent
        conf["cores"] = _sha(sorted(root.rglob("*.py")))
    return conf


# -- one run (executed in a worker process) -------------------------------------------------------------

def run_one(scenario: str, params: dict, stop_time: float | None, backend: str, signals: list,
            fmu_dir: str | None, config: str = "") -> dict:
    """One run: returns its row (parameters, status, error, metrics). Never raises for a bad run."""
    row = {"run_id": run_id(params, config), **params, "status": "ok", "error": ""}
    try:
        scen = _with_signals(api.load(scenario), signals).set_many(params)
        try:
            res = api.simulate(scen, stop_time=stop_time, backend=backend, plot=False,
                               fmu_dir=Path(fmu_dir) if fmu_dir else None)
        except api.SimulationError as err:
            res = err.result
            # the FMU's own last complaint says why (e.g. which parameter it refused)
            said = [m for m in res.failure["last_log_messages"] if not m.startswith("[OK]")][-2:]
            # an interrupted run is not a result: an error row, rerun when the sweep resumes
            row["status"] = "error" if err.signal is not None else "failed"
            row["error"] = " | ".join([res.failure["message"]] + said)
        except USER_ERRORS as err:  # refused before it ran (a value out of range): failed, not rerun
            row["status"], row["error"] = "failed", str(err)
            return row
        for key in METRICS:
            if key in res.metrics:
                row[key] = res.metrics[key]
    except Exception as e:  # noqa: BLE001 - a bad run is a row with its error
        row["status"], row["error"] = "error", f"{type(e).__name__}: {e}"
    return row


def _columns(spec: Spec) -> list[str]:
    return ["run_id"] + spec.keys + ["status", "error"] + list(METRICS)


# -- the sweep: its jobs -----------------------------------------------------------------------------------

def _executor(pool: str, workers: int | None, scheduler: str | None) -> Executor:
    """The executor of ``sweep --executor`` (:data:`POOLS`), checked before anything runs: a pool of
    processes, or a Dask cluster (local, or the one at ``scheduler``)."""
    if pool not in POOLS:
        raise SweepError(f"sweep executor {pool!r}: allowed {', '.join(POOLS)}")
    kind = "processes" if pool == "processes" and scheduler is None else "dask"
    executor = Executor(kind, (os.cpu_count() or 1) if workers is None else workers, scheduler, label="sweep")
    if scheduler is not None:
        check_scheduler(scheduler)
    return executor


def _resumed_configuration(spec: Spec, out: Path, fmu: Path, fresh: bool) -> dict:
    """This sweep's configuration, stamped into ``out``; :class:`SweepError` naming what changed when ``out``
    holds the results of another one (unless ``fresh``)."""
    conf = configuration(spec, fmu)
    stamp = out / "sweep-config.json"
    if not fresh and stamp.exists() and (out / "results.csv").exists():
        changed = changed_keys(read_json(stamp), conf)
        if changed:
            raise SweepError(f"{out} holds results of another configuration (changed: {', '.join(changed)}); "
                             "use --fresh to discard them or another --out")
    write_text(stamp, json.dumps(conf, indent=2, sort_keys=True) + "\n")
    return conf


def _run(tasks: list[tuple], executor: Executor, table: ResultsTable, counts: dict, progress: bool) -> None:
    """Run ``tasks`` (:func:`run_one`'s arguments), each row appended to ``table`` as it completes. A task
    whose worker was lost is an error row (rerun when the sweep resumes)."""
    if not tasks:
        return
    with executor, progress_task(len(tasks), "sweep", "runs", show=progress) as bar:
        for i, row in executor.imap(run_one, tasks):
            if "run_id" not in row:
                params, key = tasks[i][1], tasks[i][6]
                row = {"run_id": run_id(params, key), **params, **row}
            counts[row["status"]] = counts.get(row["status"], 0) + 1
            table.add(row)
            bar.update()


def sweep(spec: Spec, out: Path, workers: int | None = None, scheduler: str | None = None,
          backend: str = "dask", fresh: bool = False, progress: bool = True, fmu_dir: Path | None = None) -> dict:
    """Run (or resume) the sweep on ``backend`` (:data:`POOLS`); returns a summary (counts, wall time,
    paths). Its executor options and parameter names (:func:`check_names`) are checked and the output
    folder checked and locked (:mod:`orchestrate.outputs`) before any run; a write the disk refuses stops the
    sweep with :class:`~orchestrate.outputs.OutputError`, the rows so far whole."""
    if backend == "dask" or scheduler is not None:
        require("dask", "orchestrate sweep --executor dask")
    executor = _executor(backend, workers, scheduler)
    fmu = Path(fmu_dir or scenario_mod.fmu_dir()).resolve()
    check_names(spec, fmu)
    out = check_folder(out, "sweep --out")
    with locked(out, f"sweep {spec.name}"), writing_to(out):
        key = config_key(_resumed_configuration(spec, out, fmu, fresh))
        all_runs = runs(spec)
        ids = [run_id(p, key) for p in all_runs]
        table = ResultsTable(out / "results.csv", _columns(spec), fresh, numeric={m: 0.0 for m in METRICS},
                             ids=set(ids))
        tasks = [(spec.scenario, p, spec.stop_time, spec.backend, spec.signals, str(fmu), key)
                 for p, rid in zip(all_runs, ids) if rid not in table.kept]
        counts = {"ok": 0, "failed": 0, "error": 0}
        for r in table.kept.values():
            counts[r["status"]] += 1
        t0 = time.perf_counter()
        try:
            _run(tasks, executor, table, counts, progress)
        finally:
            table.close()
        wall = time.perf_counter() - t0
        summary = {"spec": spec.name, "scenario": spec.scenario, "runs": len(all_runs), "ran_now": len(tasks),
                   "resumed": len(all_runs) - len(tasks), **counts, "wall_s": round(wall, 3),
                   "workers": None if scheduler else executor.workers, "scheduler": scheduler}
        return _finish(spec, out, ids, summary)


def _finish(spec: Spec, out: Path, ids: list[str], summary: dict) -> dict:
    """The sweep's files once its runs are done: results.csv in the runs' order, results.parquet (with
    pyarrow), summary.png and sweep.json (``summary`` and the paths)."""
    order = {rid: i for i, rid in enumerate(ids)}
    rows = sorted_rows(out / "results.csv", _columns(spec), lambda r: order.get(r["run_id"], len(order)))
    parquet = _write_parquet(out / "results.parquet", rows, spec)
    plot = plots.summary_plot(spec, rows, out / "summary.png")
    summary = {**summary, "results": str(out / "results.csv"), "parquet": str(parquet) if parquet else None,
               "plot": str(plot) if plot else None}
    write_text(out / "sweep.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _write_parquet(path: Path, rows: list[dict], spec: Spec) -> Path | None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    cols = {}
    for c in _columns(spec):
        vals = [r.get(c, "") for r in rows]
        cols[c] = vals if c in FIXED else [_num(v) for v in vals]
    pq.write_table(pa.table(cols), path)
    return path
