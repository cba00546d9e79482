"""Everything that can be wrong with a configuration, found before anything runs and reported at once.

:func:`check` locates and reads every component's FMU (the core backend takes the interface of the core an
FMU wraps from its Block class instead, and needs no FMU file) and checks the parameters, the .ssd's
connectors, the connections and the signals against the FMUs' variables; it raises one :class:`ConfigurationError`
listing every problem. A parameter value is checked against its variable's type and declared range
(``min``/``max`` of the model description) and, for this project's FMUs, by the component's own core with
the run's parameters (open bounds, choices, bounded families, cross-parameter rules): the check the FMU
makes at fmi2ExitInitializationMode, made before anything is instantiated. A value given for a law (or
another choice) the component does not run is refused: it would change nothing.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING

from fmus.common.contract import ParameterError
from fmus.registry import FMUS, core_class
from orchestrate.cosim import compiled
from orchestrate.cosim.components import Interface, block_interface, read_interface
from orchestrate.cosim.files import extract_fmu, resolve_source
from orchestrate.cosim.interrupt import Interrupted
from orchestrate.cosim.types import ConfigurationError, RunConfig, close_matches, did_you_mean
from orchestrate.ssp import Component, Connection, SystemStructure

if TYPE_CHECKING:
    from fmpy.model_description import ScalarVariable

__all__ = ["check", "parameters_of", "start_value", "unused_by_choice", "FMUS_NOT_FOUND"]

#: said once when one of this project's FMUs is not found
FMUS_NOT_FOUND = ("build this project's FMUs with `orchestrate build` (into dist/fmus/ of a checkout), or name the "
                  "folder that holds them with --fmu-dir or the SARC_FMU_DIR environment variable")
#: a component's parameters are listed in a message only up to this many (the controller has ~130)
LIST_AT_MOST = 30


def parameters_of(comp: Component, overrides: Mapping[str, Mapping[str, object]]) -> dict[str, object]:
    """The parameters ``comp`` is run with: the .ssd's bindings, then the overrides (``--set``)."""
    params = dict(comp.parameters)
    params.update(overrides.get(comp.name, {}))
    return params


def check(system: SystemStructure, config: RunConfig, overrides: Mapping[str, Mapping[str, object]],
          ssp_root: Path | None = None) -> dict[str, Interface]:
    """Every component's interface, in the system's order; raises ConfigurationError on any problem."""
    problems: list[str] = []
    comps = _read(system, config, ssp_root, problems)
    names = {c.name for c in system.components}
    for comp in system.components:
        c = comps.get(comp.name)
        if c is None:
            continue
        problems.extend(_parameter_problems(comp, c, parameters_of(comp, overrides), overrides.get(comp.name, {})))
        problems.extend(_connector_problems(comp, c))
    for name in overrides:
        if name not in names:
            problems.append(f"--set names unknown component '{name}'{did_you_mean(name, names)}")
    seen_inputs: dict[tuple[str, str], str] = {}
    for k in system.connections:
        problems.extend(_connection_problems(k, comps, names))
        problems.extend(_unit_problems(k, comps))
        key = (k.end_element, k.end_connector)
        if key in seen_inputs:
            problems.append(f"input '{k.end_element}.{k.end_connector}' is connected twice "
                            f"({seen_inputs[key]} and {k})")
        seen_inputs[key] = str(k)
    for s in config.signals:
        elem, conn = s.component, s.input
        c = comps.get(elem)
        if elem not in names:
            problems.append(f"signal {s.target}: no component '{elem}'{did_you_mean(elem, names)}")
        elif c is not None and (c.var(conn) is None or c.var(conn).causality != "input"):
            problems.append(f"signal {s.target}: '{conn}' is not an input of '{elem}'")
        elif (elem, conn) in seen_inputs:
            problems.append(f"signal {s.target}: the input is already connected ({seen_inputs[(elem, conn)]})")
    signalled = {s.target for s in config.signals}
    driven: dict[str, str] = {}
    for tab in config.inputs:
        for target in tab.columns:
            elem, _, conn = target.partition(".")
            c = comps.get(elem)
            what = f"{tab.source}: column {target}"
            if elem not in names:
                problems.append(f"{what}: no component '{elem}' (components: {', '.join(sorted(names))})")
            elif c is not None and (c.var(conn) is None or c.var(conn).causality != "input"):
                problems.append(f"{what}: '{conn}' is not an input of '{elem}' (inputs: {', '.join(c.inputs)})")
            elif c is not None and c.var(conn).type != "Real":
                problems.append(f"{what}: '{target}' is of type {c.var(conn).type}; only Real inputs can be driven")
            elif (elem, conn) in seen_inputs:
                problems.append(f"{what}: the input is connected ({seen_inputs[(elem, conn)]}); a table replaces "
                                "its connection only through the scenario's run (orchestrate.scenario.prepare)")
            elif target in signalled:
                problems.append(f"{what}: the scenario's [[signals]] drive this input too; drop one of them")
            elif target in driven:
                problems.append(f"{what}: another table ({driven[target]}) drives this input too; drop one of them")
            driven.setdefault(target, tab.source)
    problems.extend(compiled.problems(config, [c.name for c in system.components]))
    if problems:
        raise ConfigurationError(problems)
    return comps


def _read(system: SystemStructure, config: RunConfig, ssp_root: Path | None,
          problems: list[str]) -> dict[str, Interface]:
    """The interfaces of the FMUs that can be found and read (backend ``core``: of the cores they name); the
    others' problems into ``problems``."""
    read = _core_interface if config.backend == "core" else _fmu_interface
    comps = {}
    ours_missing = False
    for comp in system.components:
        interface = read(system, comp, config, ssp_root, problems)
        if interface is not None:
            comps[comp.name] = interface
        elif (config.backend == "fmu" and PurePosixPath(comp.source or "").stem in FMUS
              and resolve_source(system, comp, config.fmu_dir, ssp_root) is None):
            ours_missing = True
    if ours_missing:
        problems.append(FMUS_NOT_FOUND)
    return comps


def _fmu_interface(system: SystemStructure, comp: Component, config: RunConfig, ssp_root: Path | None,
                   problems: list[str]) -> Interface | None:
    """Backend ``fmu``: the interface read from the FMU file of ``comp``, extracted with its binary checked."""
    path = resolve_source(system, comp, config.fmu_dir, ssp_root)
    if path is None:
        problems.append(f"component '{comp.name}': FMU '{comp.source}' not found"
                        + (f" (looked in {system.base} and {config.fmu_dir})" if system.base else ""))
        return None
    try:
        interface = read_interface(path)
        # extracted now: a damaged archive is reported with the rest
        unzipped = Path(extract_fmu(path))
    except Interrupted:  # a signal while unpacking: the program stops, the FMU is not to blame
        raise
    except Exception as e:  # noqa: BLE001 - any unreadable FMU is reported with the others
        problems.append(f"component '{comp.name}': cannot read {path}: {e}")
        return None
    if interface.model_identifier is None:
        problems.append(f"component '{comp.name}': {path.name} is not a co-simulation FMU")
        return None
    # a missing binary or a wrong modelIdentifier: refused now, not at instantiate
    binaries = unzipped / "binaries" / "linux64"
    if not (binaries / f"{interface.model_identifier}.so").is_file():
        found = sorted(p.name for p in binaries.glob("*.so")) if binaries.is_dir() else []
        problems.append(f"component '{comp.name}': {path.name} has no binary for Linux x86-64 named after "
                        f"its modelIdentifier '{interface.model_identifier}' (binaries/linux64/"
                        f"{interface.model_identifier}.so; found: {', '.join(found) or 'none'})")
        return None
    return interface


def _core_interface(system: SystemStructure, comp: Component, config: RunConfig, ssp_root: Path | None,
                    problems: list[str]) -> Interface | None:
    """Backend ``core``: the interface of the core of the FMU ``comp`` names, from its Block class; no FMU
    file is needed. The FMU is named by its file name (``resources/Plant.fmu``); a file of another name,
    where it is found, by the model name of its model description."""
    model = PurePosixPath(comp.source or "").stem
    if model not in FMUS and (path := resolve_source(system, comp, config.fmu_dir, ssp_root)) is not None:
        try:
            model = read_interface(path).model_name
        except Interrupted:
            raise
        except Exception as e:  # noqa: BLE001 - any unreadable FMU is reported with the others
            problems.append(f"component '{comp.name}': cannot read {path}: {e}")
            return None
    if model not in FMUS:
        problems.append(f"component '{comp.name}': backend 'core' needs one of this project's FMUs "
                        f"({', '.join(f'{name}.fmu' for name in FMUS)}), not '{comp.source}'"
                        + (f" (model '{model}')" if model != PurePosixPath(comp.source or "").stem else ""))
        return None
    return block_interface(model)


#: fmi2Integer is a 32-bit int: a larger value would wrap modulo 2**32 on its way into the FMU
INT32_MIN, INT32_MAX = -2**31, 2**31 - 1


def start_value(v: ScalarVariable) -> object:
    """The start value of ``v`` (the FMU's default) as a Python value of its type, or None."""
    text = v.start
    if text is None:
        return None
    if v.type == "Real":
        return float(text)
    if v.type in ("Integer", "Enumeration"):
        return int(text)
    if v.type == "Boolean":
        return text in ("true", "1")
    return text


def unused_by_choice(c: Interface, pname: str, params: Mapping[str, object]) -> tuple[str, str, object] | None:
    """For a parameter of one of our FMUs named after a choice (``pid.Kp``: law ``pid``) that the values
    ``params`` (else the FMU's defaults) do not select: ``(choice parameter, the value that would use it,
    the value this run has)``, e.g. ``("law", "pid", "sdcarc")``; None for a parameter the run uses."""
    owner, dot, _ = pname.partition(".")
    if not dot or pname not in c.variables or c.model_name not in FMUS:
        return None
    for p in core_class(c.model_name).PARAMS:
        if p.choices and owner in p.choices and p.name in c.variables:
            now = params.get(p.name, start_value(c.variables[p.name]))
            if now != owner:
                return p.name, owner, now
    return None


def _parameter_problems(comp: Component, c: Interface, params: Mapping[str, object],
                        given: Mapping[str, object]) -> list[str]:
    """The parameters ``params`` of ``comp`` against its FMU: names (with the closest ones when unknown, the
    list of its parameters once), types, declared ranges, and for our FMUs the core's own check; ``given``:
    the values of the scenario and the edits (a value for a law the component does not run is refused)."""
    known = [n for n, x in c.variables.items() if x.causality == "parameter"]
    spec = core_class(c.model_name) if c.model_name in FMUS else None
    own = {p.name: p for p in spec.PARAMS} if spec is not None else {}
    choices = {p.name: p.choices for p in own.values() if p.choices}
    problems, unknown, checked = [], [], {}
    for pname, value in params.items():
        v = c.var(pname)
        if v is None or v.causality != "parameter":
            unknown.append(pname)
            continue
        why = _value_problem(v, value, ranges=pname not in own)
        if why is None and pname in own:
            try:  # the core's own statement of the range (open bounds, choices)
                own[pname].check(value)
            except ParameterError as e:
                why = f"{value!r} is invalid: allowed {e.allowed}"
        if why is not None:
            problems.append(f"component '{comp.name}': parameter '{pname}' = {why}")
        else:
            checked[pname] = value

    selected = {params.get(n, start_value(c.variables[n])) for n in choices if n in c.variables}
    cands = sorted(known, key=lambda k: k.partition(".")[0] not in selected)  # the selected law's first
    far = []
    for pname in unknown:
        if close_matches(pname, cands):
            problems.append(f"component '{comp.name}': no parameter '{pname}'{did_you_mean(pname, cands)}")
        else:
            far.append(f"'{pname}'")
    if far:
        listed = ", ".join(sorted(known)) if len(known) <= LIST_AT_MOST else "`orchestrate info SCENARIO` lists them"
        problems.append(f"component '{comp.name}': no parameter {', '.join(far)} ({c.model_name} has "
                        f"{len(known)} parameters: {listed})")
    for pname in given:
        unused = unused_by_choice(c, pname, params)
        if unused is not None:
            choice, owner, now = unused
            alt = f"{now}.{pname.partition('.')[2]}"
            hint = f"'{comp.name}.{alt}' is the one {choice} = '{now}' uses, " if alt in c.variables else ""
            problems.append(f"component '{comp.name}': parameter '{pname}' would change nothing: it is used "
                            f"only when {choice} = '{owner}', and this run has {choice} = '{now}' ({hint}or set "
                            f"{comp.name}.{choice}={owner})")
    if spec is not None and not problems and checked:
        defaults = {n: start_value(c.variables[n]) for n in known if c.variables[n].start is not None}
        try:  # the FMU's check at fmi2ExitInitializationMode, on the same values, before anything runs
            spec(**{**defaults, **checked})
        except ParameterError as e:
            problems.append(f"component '{comp.name}': {e}")
    return problems


def _value_problem(v: ScalarVariable, value: object, ranges: bool = True) -> str | None:
    """Why ``value`` cannot be given to FMI variable ``v`` (its type, its declared ``min``/``max``, and
    for an Integer the 32-bit range of fmi2Integer), or None; ``ranges=False``: not the declared range
    (a core states it more exactly: an open bound, a unit)."""
    kind = v.type
    if kind == "Real":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif kind in ("Integer", "Enumeration"):
        ok = (isinstance(value, int) and not isinstance(value, bool)) or \
            (isinstance(value, float) and math.isfinite(value) and value == int(value))
        if ok and not INT32_MIN <= value <= INT32_MAX:
            return (f"{value!r} is outside the range of an FMI {kind} (32 bits): allowed an integer in "
                    f"[{INT32_MIN}, {INT32_MAX}]")
    elif kind == "Boolean":
        ok = isinstance(value, bool) or value in (0, 1)
    else:
        ok = isinstance(value, str)
    if not ok:
        return f"{value!r} is not a{'n' if kind[0] in 'IE' else ''} {kind} value"
    if ranges and kind in ("Real", "Integer"):
        lo = float(v.min) if v.min is not None else None
        hi = float(v.max) if v.max is not None else None
        x = float(value)
        if not math.isfinite(x) or (lo is not None and x < lo) or (hi is not None and x > hi):
            unit = getattr(v, "unit", None) or (v.declaredType.unit if getattr(v, "declaredType", None) else None)
            a = "-inf" if lo is None else v.min
            b = "inf" if hi is None else v.max
            what = "integer" if kind == "Integer" else "number"
            return f"{value!r} is invalid: allowed a finite {what} in [{a}, {b}]{' ' + unit if unit else ''}"
    return None


def _connector_problems(comp: Component, c: Interface) -> list[str]:
    """The .ssd's declared connectors against the FMU's variables: name, kind and type must agree."""
    problems = []
    kinds = {"input": ("input",), "output": ("output",), "parameter": ("parameter",),
             "calculatedParameter": ("calculatedParameter",), "inout": ("input", "output")}
    for name, (kind, typ) in comp.connectors.items():
        v = c.var(name)
        if v is None:  # only a problem if connected (reported with the connection): --replace may drop it
            continue
        if kind in kinds and v.causality not in kinds[kind]:
            problems.append(f"component '{comp.name}': connector '{name}' is declared {kind} in the .ssd but "
                            f"is an {v.causality} of {c.model_name}")
        if typ is not None and typ != v.type and not (typ == "Enumeration" and v.type == "Integer"):
            problems.append(f"component '{comp.name}': connector '{name}' is declared {typ} in the .ssd but "
                            f"is of type {v.type} in {c.model_name}")
    return problems


def _connection_problems(k: Connection, comps: Mapping[str, Interface], names: set[str]) -> list[str]:
    """Both ends of ``k`` exist, are an output into an input, and are Real."""
    problems = []
    for elem, conn, kind in ((k.start_element, k.start_connector, "output"),
                             (k.end_element, k.end_connector, "input")):
        if elem not in names:
            problems.append(f"connection {k}: no component '{elem}'{did_you_mean(elem, names)}")
            continue
        c = comps.get(elem)
        if c is None:
            continue
        v = c.var(conn)
        if v is None:
            ports = c.outputs if kind == "output" else c.inputs
            hint = did_you_mean(conn, ports) or f" ({kind}s: {', '.join(ports)})"
            problems.append(f"connection {k}: component '{elem}' has no variable '{conn}'{hint}")
        elif v.causality != kind:
            problems.append(f"connection {k}: '{elem}.{conn}' is an {v.causality}, not an {kind}")
        elif v.type != "Real":
            problems.append(f"connection {k}: '{elem}.{conn}' is of type {v.type}; only Real "
                            "signals can be connected")
    return problems


def _unit_problems(k: Connection, comps: Mapping[str, Interface]) -> list[str]:
    """A connection without a conversion between variables of different declared units."""
    a, b = comps.get(k.start_element), comps.get(k.end_element)
    va = a.var(k.start_connector) if a is not None else None
    vb = b.var(k.end_connector) if b is not None else None
    ua, ub = getattr(va, "unit", None), getattr(vb, "unit", None)
    if ua and ub and ua != ub and k.factor == 1.0 and k.offset == 0.0:
        return [f"connection {k}: unit mismatch, {ua} into {ub} (give a LinearTransformation if intended)"]
    return []

