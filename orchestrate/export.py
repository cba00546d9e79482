"""``orchestrate export``: a scenario as a self-contained SSP archive any SSP tool can run.

The archive holds every FMU under ``resources/``, the system structure with all parameter values bound
inline (the .ssd's own bindings, then the scenario's, then ``--set``), the run length as
DefaultExperiment and the communication step as an annotation. Input schedules (``[[signals]]``), which
our master applies directly, become Signal FMU components wired to their targets.
"""
from __future__ import annotations

import copy
from pathlib import Path

from fmpy import read_model_description

from orchestrate import ssp
from orchestrate.engine import ConfigurationError
from orchestrate.run import RunOptions, fmu_dir
from orchestrate.scenario import Scenario, edit_system
from fmus.signal.source import format_schedule


def _source_file(system: ssp.SystemStructure, comp: ssp.Component, fmus: Path) -> Path | None:
    p = Path(comp.source)
    for cand in ([p] if p.is_absolute() else [system.base / p if system.base else p, fmus / p.name]):
        if cand.is_file():
            return cand
    return None


def build_system(scenario: Scenario, opts: RunOptions = RunOptions()) -> tuple[ssp.SystemStructure, dict]:
    """The scenario's system with every edit, binding and signal made explicit; FMU files by component."""
    fmus = opts.fmu_dir or fmu_dir()
    system = edit_system(scenario.system(), list(opts.replace), list(opts.add), list(opts.connect))
    system = copy.deepcopy(system)
    params = scenario.with_parameters(opts.set).parameters
    for comp in system.components:
        comp.parameters.update(params.get(comp.name, {}))
    for s in scenario.signals:
        target, _, port = s.target.partition(".")
        name = f"signal_{target}_{port}"
        system.components.append(ssp.Component(name=name, source="resources/Signal.fmu",
                                                parameters={"schedule": format_schedule(s.times, s.values)}))
        system.connections.append(ssp.Connection(name, "y", target, port))
    system.start_time = 0.0
    system.stop_time = opts.stop_time if opts.stop_time is not None else scenario.stop_time
    system.step_size = opts.step_size if opts.step_size is not None else scenario.step_size
    files, problems = {}, []
    for comp in system.components:
        f = _source_file(system, comp, fmus)
        if f is None:
            problems.append(f"component '{comp.name}': FMU '{comp.source}' not found (build with 'orchestrate build')")
        else:
            files[comp.name] = f
    if problems:
        raise ConfigurationError(problems)
    return system, files


def export(scenario: Scenario, out: Path, opts: RunOptions = RunOptions()) -> Path:
    system, files = build_system(scenario, opts)
    by_file: dict[Path, str] = {}
    for comp in system.components:
        f = files[comp.name].resolve()
        if f not in by_file:
            stem, n = f.stem, 1
            name = f.name
            while name in by_file.values():
                n += 1
                name = f"{stem}_{n}{f.suffix}"
            by_file[f] = name
        comp.source = f"resources/{by_file[f]}"
    kinds: dict = {}
    for comp in system.components:
        md = read_model_description(str(files[comp.name]))
        variables = {v.name: v for v in md.modelVariables}
        used = {k.start_connector for k in system.connections if k.start_element == comp.name} | \
               {k.end_connector for k in system.connections if k.end_element == comp.name}
        kinds[comp.name] = {n: (variables[n].causality, variables[n].type) for n in sorted(used) if n in variables}
    archive_files = {name: path for path, name in by_file.items()}
    import shutil
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        renamed = {}
        for name, path in archive_files.items():
            target = Path(tmp) / name
            shutil.copyfile(path, target)
            renamed[name] = target
        return ssp.write_ssp(system, renamed, out, connector_kinds=kinds)
