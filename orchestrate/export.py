"""``orchestrate export``: a scenario as a self-contained SSP archive any SSP tool can run.

The archive holds every FMU under ``resources/``, the system structure with all parameter values bound
inline (the .ssd's own bindings, then the scenario's), the run length as DefaultExperiment and the
communication step as an annotation. Each of our FMUs with bound values is there as a variant that carries
those values as its own defaults (:mod:`orchestrate.variant`), so that a tool applying none of the bindings
runs the same system; the bindings stay for the tools that apply them. A multi-rate run (``--rate``) is written on its grid: the base step
annotation is the grid step (the finest rate), and each component whose step differs carries OSP's
``osp:StepSizeHint`` (its own step): libcosim steps it every hint / base step base steps. Input schedules (``[[signals]]``), which our master applies
directly, become Signal FMU components wired to their targets.

Each value is written in its FMU variable's type (``--set plant.m=4`` as ``ssv:Real``): SSP tools apply a
binding only in the variable's own type, and libcosim skips a mismatch with a warning of its own (it ran
``m = 4`` as the default 3.34). OSP libcosim and ecos apply everything else these archives hold (parameter
sets, signal components, linear transformations: ``tests/tools/test_engines.py``) but for the values of FMI
Enumeration parameters: written as ``ssv:Integer`` both run the FMU's start value, written as
``ssv:Enumeration`` libcosim fails and ecos refuses the archive. The export keeps ``ssv:Integer`` (what our
master applies) and warns, naming each such parameter, on the ``orchestrate`` logger (the command line
prints it).
"""
from __future__ import annotations

import copy
import json
import logging
import shutil
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Callable

import numpy as np

from fmpy import read_model_description

from fmus.signal.source import format_schedule
from orchestrate import ssp, variant
from orchestrate.cosim import ConfigurationError, Result, extract_ssp, resolve_source
from orchestrate.scenario import Prepared, RunOptions, Scenario, prepare

__all__ = ["archive_fmus", "build_system", "carried_defaults", "export", "run_exported", "step_hint", "typed",
           "write_archive"]

log = logging.getLogger("orchestrate")


def typed(value, fmi_type: str):
    """``value`` (checked against the variable by the configuration checks) in the Python type that
    :func:`orchestrate.ssp.to_xml` writes as the FMI variable type ``fmi_type``."""
    if fmi_type == "Real":
        return float(value)
    if fmi_type in ("Integer", "Enumeration"):
        return int(value)
    if fmi_type == "Boolean":
        return bool(value)
    return str(value)


def step_hint(factor: int, step: float) -> float:
    """The ``osp:StepSizeHint`` of a component stepping every ``factor`` grid steps of ``step`` [s].

    libcosim converts the hint to whole nanoseconds by truncation, then takes floor(hint / base step):
    a hint of exactly ``factor * step`` may become a nanosecond less once in binary, and the component
    would step every ``factor - 1`` base steps. Half a nanosecond more lands in the right nanosecond.
    """
    return (factor * round(step * 1e9) + 0.5) / 1e9


def build_system(prep: Prepared) -> tuple[ssp.SystemStructure, dict[str, Path]]:
    """The prepared system with every binding and signal made explicit; FMU files by component."""
    system = copy.deepcopy(prep.system)
    for comp in system.components:
        comp.parameters.update(prep.parameters.get(comp.name, {}))
    for s in prep.signals:
        target, _, port = s.target.partition(".")
        name = f"signal_{target}_{port}"
        system.components.append(ssp.Component(name=name, source="resources/Signal.fmu",
                                                parameters={"schedule": format_schedule(s.times, s.values)}))
        system.connections.append(ssp.Connection(name, "y", target, port))
    system.start_time = 0.0
    system.stop_time = prep.stop_time
    system.step_size = prep.step_size
    if prep.grid is not None:
        system.step_size = prep.grid.step_size
        for comp in system.components:
            # the schedules' Signal FMUs step on the grid: their values change at grid instants, as the
            # master applies them
            f = prep.grid.factors.get(comp.name, 1)
            comp.step_size_hint = None if f == 1 else step_hint(f, prep.grid.step_size)
    files, problems = {}, []
    ssp_root = extract_ssp(prep.archive, (c.source for c in system.components)) if prep.archive is not None else None
    for comp in system.components:
        f = resolve_source(system, comp, prep.fmu_dir, ssp_root)
        if f is None:
            problems.append(f"component '{comp.name}': FMU '{comp.source}' not found (build with 'orchestrate build')")
        else:
            files[comp.name] = f
    if problems:
        raise ConfigurationError(problems)
    return system, files


def write_archive(prep: Prepared, out: Path,
                  built: tuple[ssp.SystemStructure, dict[str, Path]] | None = None) -> Path:
    """Write the prepared run as the SSP archive ``out``; ``built`` is :func:`build_system`'s result when the
    caller already has it (every FMU is found and read once)."""
    system, files = build_system(prep) if built is None else (copy.deepcopy(built[0]), built[1])
    kinds: dict = {}
    carried: dict[str, dict] = {}
    for comp in system.components:
        md = read_model_description(str(files[comp.name]))
        variables = {v.name: v for v in md.modelVariables}
        used = {k.start_connector for k in system.connections if k.start_element == comp.name} | \
               {k.end_connector for k in system.connections if k.end_element == comp.name}
        kinds[comp.name] = {n: (variables[n].causality, variables[n].type) for n in sorted(used) if n in variables}
        comp.parameters = {n: typed(v, variables[n].type) if n in variables else v for n, v in comp.parameters.items()}
        for n, v in comp.parameters.items():
            if n in variables and variables[n].type == "Enumeration":
                log.warning("export: component '%s': parameter '%s' = %r is an FMI Enumeration, which SSP tools do "
                            "not apply (OSP libcosim 0.0.6 and ecos 0.7.2 run its start value %s); our master "
                            "applies it", comp.name, n, v, variables[n].start)
        carried[comp.name] = carried_defaults(comp, files[comp.name], variables)
    contents = archive_fmus(system, files, carried)
    with tempfile.TemporaryDirectory() as tmp:
        renamed = {}
        for name, (path, values) in contents.items():
            target = Path(tmp) / name
            if values:
                variant.write_variant(path, target, values)
            else:
                shutil.copyfile(path, target)
            renamed[name] = target
        return ssp.write_ssp(system, renamed, out, connector_kinds=kinds)


def carried_defaults(comp: ssp.Component, fmu: Path, variables: dict) -> dict:
    """The bound values of ``comp`` that its FMU in the archive carries as its own defaults (see
    :mod:`orchestrate.variant`): all of them for an FMU that applies a defaults resource; none for another
    FMU, with a warning naming those that a tool applying no bindings would not run (Enumerations have
    their own warning)."""
    if not comp.parameters:
        return {}
    with zipfile.ZipFile(fmu) as z:
        accepts = variant.accepts_defaults(z.read(variant.MODEL_DESCRIPTION))
    if accepts:
        return dict(comp.parameters)
    lost = [n for n in comp.parameters if n not in variables or variables[n].type != "Enumeration"]
    if lost:
        log.warning("export: component '%s': its FMU %s applies no parameter defaults resource, so %s %s in the "
                    "archive's bindings only: a tool that applies no bindings runs the FMU's own start values",
                    comp.name, fmu.name, ", ".join(f"'{n}'" for n in lost), "is" if len(lost) == 1 else "are")
    return {}


def archive_fmus(system: ssp.SystemStructure, files: dict[str, Path],
                 carried: dict[str, dict]) -> dict[str, tuple[Path, dict]]:
    """The FMU files of the archive by name under ``resources/``, each as (source FMU, defaults it carries;
    empty: the FMU as it is); every component's ``source`` is set to its file. Components of one FMU with
    the same defaults share a file; a file keeps its FMU's name unless its FMU has several (then
    ``<FMU>_<first component>.fmu``)."""
    keys: dict[str, tuple[Path, str]] = {}
    for comp in system.components:
        values = carried.get(comp.name) or {}
        keys[comp.name] = (files[comp.name].resolve(), json.dumps(values, sort_keys=True) if values else "")
    per_path: dict[Path, list[str]] = {}
    first: dict[tuple[Path, str], str] = {}
    for comp in system.components:
        key = keys[comp.name]
        first.setdefault(key, comp.name)
        if key[1] not in per_path.setdefault(key[0], []):
            per_path[key[0]].append(key[1])
    contents: dict[str, tuple[Path, dict]] = {}
    names: dict[tuple[Path, str], str] = {}
    for key, comp_name in first.items():
        path, values = key
        stem = path.stem if len(per_path[path]) == 1 or not values else f"{path.stem}_{comp_name}"
        name, n = f"{stem}{path.suffix}", 1
        while name in contents:
            n += 1
            name = f"{stem}_{n}{path.suffix}"
        names[key] = name
        contents[name] = (path, carried[comp_name] if values else {})
    for comp in system.components:
        comp.source = f"resources/{names[keys[comp.name]]}"
    return contents


def export(scenario: Scenario, out: Path, opts: RunOptions | None = None) -> Path:
    """The scenario (with its edits, and the options' stop time, step and FMU folder) as ``out``."""
    return write_archive(prepare(scenario, opts), Path(out))


def run_arguments(ssp_path: str | Path, stop_time: float, step_size: float) -> tuple[Path, int]:
    """The archive and the number of steps of an SSP tool's run (libcosim, ecos), checked; ValueError naming
    the bad argument and what is allowed."""
    if not (0.0 < step_size < float("inf")):
        raise ValueError(f"step_size = {step_size!r} s: allowed a finite number > 0")
    n = int(round(stop_time / step_size))
    if n < 1 or abs(n * step_size - stop_time) > 1e-9 * max(1.0, stop_time):
        raise ValueError(f"stop_time = {stop_time!r} s must be a positive multiple of step_size = "
                         f"{step_size!r} s")
    path = Path(ssp_path).resolve()
    if not path.exists():
        raise ValueError(f"ssp_path {str(path)!r} does not exist")
    return path, n


def run_in_child(module: str, ssp_path: str | Path, stop_time: float, step_size: float,
                 signals: list[tuple[str, str]], timeout: float | None,
                 failed: type[Exception], unavailable: type[Exception] | None = None) -> dict[str, np.ndarray]:
    """``module.run_ssp_inprocess(...)`` of an SSP tool's adapter in a child process, which leaves with
    ``os._exit`` once the data are written: the tools load the Python FMUs into the process from C++, and
    their teardown beside the interpreter has been seen to corrupt the heap at exit; a child also keeps
    the caller safe from a crash of a native component. A ValueError in the child (bad arguments) is
    raised as ValueError, the module's ``unavailable`` exception as itself, anything else as ``failed``."""
    import json
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(prefix=f"sarc_{module.rsplit('.', 1)[-1]}_") as tmp:
        out = Path(tmp) / "out.npz"
        args = json.dumps([str(ssp_path), stop_time, step_size, signals, str(out)])
        code = ("import json, os, sys\n"
                "import numpy as np\n"
                f"import {module} as tool\n"
                "p, stop, h, sig, out = json.loads(sys.argv[1])\n"
                "try:\n"
                "    data = tool.run_ssp_inprocess(p, stop, h, [tuple(s) for s in sig])\n"
                "    np.savez(out, **data)\n"
                "    code = 0\n"
                "except ValueError as e:\n"
                "    print(e, file=sys.stderr); code = 3\n"
                f"except {'tool.' + unavailable.__name__ if unavailable else '()'} as e:\n"
                "    print(e, file=sys.stderr); code = 5\n"
                "except Exception as e:\n"
                "    print(type(e).__name__ + ':', e, file=sys.stderr); code = 4\n"
                "sys.stdout.flush(); sys.stderr.flush(); os._exit(code)\n")
        p = subprocess.run([sys.executable, "-c", code, args], capture_output=True, text=True, timeout=timeout)
        if p.returncode == 3:
            raise ValueError(p.stderr.strip())
        if p.returncode == 5 and unavailable is not None:
            raise unavailable(p.stderr.strip())
        if p.returncode != 0 or not out.exists():
            raise failed(p.stderr.strip() or f"{module} child exited with status {p.returncode}")
        with np.load(out) as z:
            return {k: z[k] for k in z.files}


def run_exported(prep: Prepared, run: Callable, engine: str, errors: tuple[type[Exception], ...]) -> Result:
    """The prepared scenario written to a temporary archive and run by an SSP tool's ``run(archive,
    stop_time, step_size, signals)`` (:func:`orchestrate.libcosim.run_ssp`, :func:`orchestrate.ecos.run_ssp`).

    Row k of the record is the tool's sample at t_k, k = 0..N (the stop time), of every Real output of every
    component; an exception of ``errors`` is the record's ``failure`` (component ``engine``).
    """
    system, files = build_system(prep)
    signals = []
    for comp in system.components:
        md = read_model_description(str(files[comp.name]))
        signals += [(comp.name, v.name) for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    with tempfile.TemporaryDirectory(prefix=f"sarc_{engine}_") as tmp:
        archive = write_archive(prep, Path(tmp) / f"{prep.scenario.name}.ssp", (system, files))
        t0 = time.perf_counter()
        failure = None
        try:
            data = run(archive, system.stop_time, system.step_size, signals)
        except errors as e:
            data, failure = None, {"component": engine, "call": "run", "time_s": None, "message": str(e),
                                   "last_log_messages": []}
        wall = time.perf_counter() - t0
    if data is None:
        return Result(np.empty(0), [], np.empty((0, 0)), 0, wall, failure)
    cols = [f"{c}.{v}" for c, v in signals]
    # N steps, N + 1 samples: the last at the stop time, as the master records it; a multi-rate run's
    # rows at the record rate, as the master records them
    every = prep.grid.record_every if prep.grid is not None else 1
    rows = np.column_stack([data[c] for c in cols])[::every]
    return Result(data["t"][::every], cols, rows, len(rows) - 1, wall)
