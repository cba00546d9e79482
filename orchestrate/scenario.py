"""Scenarios: an SSP system (the wiring, with its parameter bindings) plus run settings, and their edits.

This module is the one place where a scenario is resolved: a bundled name, a ``.toml``, a bare ``.ssd``
or an exported ``.ssp`` becomes a :class:`Scenario`; the edits of the command line and of the Python
API (``set``, ``replace``, ``add``, ``connect``) are methods returning a new scenario; and
:func:`prepare` turns a scenario and the run options into what the master, the export, the bench, the
soak and the sweeps run (the edited system, the parameter values, the signals, the run settings).

A scenario file (``orchestrate/scenarios/<name>.toml``; the README's "Scenario files" section has a
complete example, run as a test)::

    description = "..."
    thesis = "S2.5 ..."                 # what the thesis reports for it (informative)
    system = "systems/p2p_loop.ssd"     # relative to the TOML file; "bundled:systems/p2p_loop.ssd" names
                                        # a bundled system from anywhere
    stop_time = 40.0
    step_size = 0.0004                  # optional; 1/2500 s by default
    record = ["plant.z"]                # also written to results.csv (connected signals always are)
    [parameters.controller]             # applied on top of the .ssd's ParameterBindings
    law = "sarc"
    [[signals]]                         # piecewise-constant signals into unconnected inputs
    target = "plant.u_dist"
    times = [0.0, 3.0]
    values = [0.0, 1.0]
    [rates]                             # optional: components stepping at their own rate [Hz] (multi-rate)
    amp = 25000.0                       # an integer multiple or divisor of the base rate 1 / step_size
    [metrics]                           # which signals the indices use (these are the defaults)
    position = "plant.x_meas"
    reference = "trajectory.x_d"
    input = "controller.u"

Top-level keys come before the first table (``[parameters.…]``, ``[[signals]]``, …): in TOML a key
after a table header belongs to that table.
"""
from __future__ import annotations

import copy
import dataclasses
import fnmatch
import logging
import math
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, as a package before 3.11
    import tomli as tomllib

from fmubuild import default_fmu_dir
from orchestrate import schema, ssp
from orchestrate.cosim import ConfigurationError, Master, RateGrid, RunConfig, Signal, rate_grid
from orchestrate.cosim.inputs import InputTable
from orchestrate.cosim.plan import MAX_STEPS
from orchestrate.cosim.types import LOOPS, did_you_mean
from orchestrate.describe import Description, build as build_description
from orchestrate.schema import Key


__all__ = ["Scenario", "ScenarioError", "RunOptions", "Prepared", "load", "names", "prepare", "parse_set",
           "fmu_dir", "horizon_problems", "recorded_columns", "system_path", "SCENARIO_DIR", "DEFAULT_STEP", "BUNDLED", "SCHEMA",
           "SIGNAL", "SIGNALS"]

log = logging.getLogger("orchestrate")

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
DEFAULT_STEP = 1.0 / 2500.0
DEFAULT_METRICS = {"position": "plant.x_meas", "reference": "trajectory.x_d", "input": "controller.u"}
#: a scenario file's ``system = "bundled:systems/x.ssd"`` names a system of the bundled scenarios' folder
BUNDLED = "bundled:"


class ScenarioError(ValueError):
    """Unknown scenario or malformed scenario file."""


def fmu_dir() -> Path:
    """Where this project's built FMUs are: ``$SARC_FMU_DIR``, else ``dist/fmus`` of a checkout, else the
    user cache folder an installed package builds them into on first use (:func:`fmubuild.default_fmu_dir`)."""
    return default_fmu_dir()


@dataclass(frozen=True)
class Edit:
    """One edit of the wiring: ``replace`` (component, FMU path), ``add`` (name, FMU path) or
    ``connect`` (``comp.output``, ``comp.input``)."""

    kind: str
    a: str
    b: str


@dataclass(frozen=True)
class Scenario:
    """A system and its run settings. Immutable: every edit returns a new scenario."""

    name: str
    description: str
    system_path: Path
    stop_time: float
    step_size: float = DEFAULT_STEP
    thesis: str = ""
    #: component -> {parameter: value}, applied on top of the system's own ParameterBindings
    parameters: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    signals: tuple[Signal, ...] = ()
    metrics: Mapping[str, str] = field(default_factory=lambda: dict(DEFAULT_METRICS))
    #: signals written to results.csv besides the connected ones (``component.variable``, or glob patterns
    #: such as ``plant.*``)
    record: tuple[str, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=dict)
    #: wiring edits applied by :meth:`system`, in order
    edits: tuple[Edit, ...] = ()
    #: component -> its own communication rate [Hz] (multi-rate; the others step at 1 / step_size)
    rates: Mapping[str, float] = field(default_factory=dict)
    #: component -> where its rate was given (``--rate``, ``s.toml: [rates]``): the words a refusal uses
    rate_labels: Mapping[str, str] = field(default_factory=dict)
    #: ``component.parameter`` -> where its value in ``parameters`` was given (``s.toml``, ``--set``,
    #: ``Scenario.set``), as :meth:`describe` shows it; not compared: the same values are the same scenario
    parameter_labels: Mapping[str, str] = field(default_factory=dict, compare=False)

    # -- the system as run ------------------------------------------------------------------------------
    def system(self) -> ssp.SystemStructure:
        """The system structure with this scenario's wiring edits applied (every problem at once)."""
        return _apply_edits(ssp.read(self.system_path), self.edits)

    @property
    def archive(self) -> Path | None:
        """The ``.ssp`` archive the system comes from, if any (its FMUs are inside)."""
        return self.system_path if self.system_path.suffix == ".ssp" else None

    # -- edits --------------------------------------------------------------------------------------------
    def with_parameters(self, overrides: Mapping[str, Mapping[str, Any]],
                        label: str = "Scenario.with_parameters") -> Scenario:
        """Parameter values ``{component: {parameter: value}}`` on top of the current ones; ``label``:
        where they come from, as :meth:`describe` says."""
        merged = {k: dict(v) for k, v in self.parameters.items()}
        labels = dict(self.parameter_labels)
        for comp, values in overrides.items():
            merged.setdefault(comp, {}).update(values)
            labels.update({f"{comp}.{name}": label for name in values})
        return replace(self, parameters=merged, parameter_labels=labels)

    def describe(self, options: RunOptions | None = None) -> Description:
        """What this scenario runs, resolved with ``options`` (an
        :class:`orchestrate.describe.Description`): the components and their FMU files, every parameter
        with its effective value, unit, range and where the value comes from (FMU default, the system's
        bindings, the scenario file, an edit), the connections, signals, rates and recorded columns.
        Raises :class:`ConfigurationError` as a run would, before anything runs."""
        opts = options or RunOptions()
        prep = prepare(self, opts)
        plan = prep.master(scheme=opts.scheme, backend=opts.backend, loop=opts.loop).plan()
        return build_description(self, opts, prep, plan, recorded_columns(self, opts, prep.system, plan.columns))

    def set(self, key: str, value: Any) -> Scenario:
        """One value: ``component.parameter`` (a parameter of a component; names may hold dots, e.g.
        ``controller.sdcarc.k1``) or ``signal.component.input.times|values.INDEX`` (an entry of the
        scenario's schedule into that input)."""
        if key.startswith("signal."):
            return self._set_signal_entry(key, value)
        comp, dot, param = key.partition(".")
        if not dot or not comp or not param:
            raise ConfigurationError([f"set {key!r}: expected 'component.parameter' or "
                                      "'signal.component.input.times|values.INDEX'"])
        return self.with_parameters({comp: {param: value}}, "Scenario.set")

    def set_many(self, values: Mapping[str, Any]) -> Scenario:
        """:meth:`set` for every ``key: value`` of ``values``."""
        scen = self
        for key, value in values.items():
            scen = scen.set(key, value)
        return scen

    def with_rate(self, component: str, hz: float, label: str = "Scenario.with_rate") -> Scenario:
        """Step ``component`` at ``hz`` [Hz], an integer multiple or divisor of the base rate within
        MAX_RATE_RATIO of it (checked when the scenario is prepared, against its system and step);
        ``label``: where the rate comes from, as a refusal names it."""
        return replace(self, rates={**self.rates, component: hz}, rate_labels={**self.rate_labels, component: label})

    def replace_component(self, component: str, fmu: str | Path) -> Scenario:
        """Run ``component`` on another FMU with compatible ports."""
        return replace(self, edits=self.edits + (Edit("replace", component, str(fmu)),))

    def add_component(self, name: str, fmu: str | Path) -> Scenario:
        """Add a component (wire it with :meth:`connect`)."""
        return replace(self, edits=self.edits + (Edit("add", name, str(fmu)),))

    def connect(self, source: str, target: str) -> Scenario:
        """Connect output ``comp.output`` to input ``comp.input``, replacing any connection into it."""
        return replace(self, edits=self.edits + (Edit("connect", source, target),))

    def edited(self, set: Mapping[str, Mapping[str, Any]] | None = None, replace: tuple[str, ...] = (),
               add: tuple[str, ...] = (), connect: tuple[str, ...] = (), rate: tuple[str, ...] = ()) -> Scenario:
        """The command line's edits: ``--set`` (parsed by :func:`parse_set`), ``--replace comp=path.fmu``,
        ``--add name=path.fmu``, ``--connect 'a.y->b.u'``, ``--rate comp=HZ``. Every malformed item is
        reported at once."""
        scen = self.with_parameters(set or {}, "--set")
        problems = []
        for item in rate:
            name, eq, text = item.partition("=")
            try:
                hz = float(text)
            except ValueError:
                hz = None
            if not eq or not name.strip() or hz is None:
                problems.append(f"--rate {item!r}: expected 'component=HZ' (a rate in Hz, an integer multiple or "
                                "divisor of the base rate)")
                continue
            scen = scen.with_rate(name.strip(), hz, "--rate")
        for opt, items, sep in (("replace", replace, "="), ("add", add, "="), ("connect", connect, "->")):
            for item in items:
                a, found, b = item.partition(sep)
                if not found or not a.strip() or not b.strip():
                    want = {"replace": "'component=path.fmu'", "add": "'name=path.fmu'",
                            "connect": "'component.output->component.input'"}[opt]
                    problems.append(f"--{opt} {item!r}: expected {want}")
                    continue
                scen = dataclasses.replace(scen, edits=scen.edits + (Edit(opt, a.strip(), b.strip()),))
        if problems:
            raise ConfigurationError(problems)
        return scen

    def _set_signal_entry(self, key: str, value: Any) -> Scenario:
        parts = key.split(".")
        if len(parts) != 5 or parts[3] not in ("times", "values") or not parts[4].isdigit():
            raise ConfigurationError([f"set {key!r}: expected 'signal.component.input.times|values.INDEX'"])
        target, what, idx = f"{parts[1]}.{parts[2]}", parts[3], int(parts[4])
        sig = next((s for s in self.signals if s.target == target), None)
        if sig is None:
            raise ConfigurationError([f"set {key!r}: the scenario has no signal into {target} (signals: "
                                      f"{', '.join(s.target for s in self.signals) or 'none'})"])
        seq = list(sig.times if what == "times" else sig.values)
        if idx >= len(seq):
            raise ConfigurationError([f"set {key!r}: signal {target} has {len(seq)} {what}"])
        try:
            seq[idx] = float(value)
        except (TypeError, ValueError):
            raise ConfigurationError([f"set {key!r} = {value!r}: allowed a number"]) from None
        new = Signal(target, tuple(seq), sig.values) if what == "times" else Signal(target, sig.times, tuple(seq))
        return replace(self, signals=tuple(new if s is sig else s for s in self.signals))


def names() -> list[str]:
    """The bundled scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def _from_system_file(path: Path) -> Scenario:
    """A bare ``.ssd`` or an exported ``.ssp`` run as it is: its own bindings, DefaultExperiment and step."""
    system = ssp.read(path)
    if system.stop_time is None:
        raise ScenarioError(f"{path}: no DefaultExperiment stopTime; give a stop time")
    kind = "SSP archive" if path.suffix == ".ssp" else "system structure"
    step = system.step_size or DEFAULT_STEP
    # a component's osp:StepSizeHint (an exported multi-rate run) is its rate, on the archive's base step
    rates = {c.name: 1.0 / (max(1, round(c.step_size_hint / step)) * step) for c in system.components
             if c.step_size_hint is not None}
    return Scenario(name=path.stem, description=f"{kind} {path.name}", system_path=path,
                    stop_time=system.stop_time, step_size=step, rates=rates,
                    rate_labels={k: f"{path.name}: osp:StepSizeHint" for k in rates})


def _signal_problems(sig: Mapping[str, Any]) -> list[str]:
    times, values = sig["times"], sig["values"]
    out = []
    if any(b < a for a, b in zip(times, times[1:])):
        out.append(f"times = {times!r}: must be non-decreasing")
    if len(values) != len(times):
        out.append(f"{len(times)} times but {len(values)} values")
    return out


#: one ``[[signals]]`` entry of a scenario or sweep file
SIGNAL = schema.Table({
    "target": Key("'component.input'", schema.endpoint, required=True),
    "times": Key("a non-empty array of finite numbers [s]", schema.array_of(schema.finite, non_empty=True),
                 required=True),
    # a non-finite value is allowed: it is how a fault is injected into an input
    "values": Key("an array of numbers", schema.array_of(schema.is_number), required=True),
}, check=_signal_problems)

SIGNALS = Key("an array of tables [[signals]] with target, times and values", schema.array_of(schema.table),
              items=SIGNAL)

#: the keys of a scenario file (the module docstring shows them in use)
SCHEMA = schema.Table({
    "description": Key("a string", schema.string),
    "thesis": Key("a string", schema.string),
    "system": Key("the path of an .ssd or .ssp file (a string)", lambda v: isinstance(v, str) and bool(v),
                  required=True),
    "stop_time": Key("a finite number > 0 [s]", schema.positive, required=True),
    "step_size": Key("a finite number > 0 [s]", schema.positive),
    "parameters": Key("tables [parameters.COMPONENT] of name = value", schema.table,
                      entries=Key("a table [parameters.COMPONENT] of name = value", schema.table,
                                  entries=Key("a number, boolean or string", schema.scalar))),
    "signals": SIGNALS,
    "metrics": Key("a table [metrics] of 'component.variable' strings", schema.table, fields=schema.Table(
        {k: Key(f"a 'component.variable' string (default {v!r})", schema.endpoint) for k, v in DEFAULT_METRICS.items()})),
    "record": Key("an array of 'component.variable' strings or glob patterns ('plant.*')",
                  schema.array_of(schema.endpoint)),
    "rates": Key("a table [rates] of component = rate [Hz]", schema.table,
                 entries=Key("a finite rate > 0 Hz, an integer multiple or divisor of the base rate 1 / step_size",
                             schema.positive)),
    "extra": Key("a table", schema.table),
})


def system_path(toml: Path, system: str) -> Path:
    """The system file a scenario file ``toml`` names: relative to the file, or with the prefix
    ``bundled:`` relative to the bundled scenarios' folder (``bundled:systems/p2p_loop.ssd``)."""
    if system.startswith(BUNDLED):
        return SCENARIO_DIR / system[len(BUNDLED):]
    return toml.parent / system


def _bundled_systems() -> list[str]:
    return sorted(f"{BUNDLED}{p.relative_to(SCENARIO_DIR)}" for p in (SCENARIO_DIR / "systems").glob("*.ssd"))


def load(name_or_path: str | Path) -> Scenario:
    """A bundled scenario by name (``orchestrate list``), or a ``.toml``, ``.ssd`` or ``.ssp`` file."""
    path = Path(name_or_path)
    if path.suffix in (".ssp", ".ssd"):
        if not path.is_file():
            raise ScenarioError(f"{'SSP archive' if path.suffix == '.ssp' else 'system structure'} {path} "
                                "does not exist")
        return _from_system_file(path)
    if path.suffix != ".toml":
        path = SCENARIO_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        if Path(name_or_path).suffix == ".toml":
            raise ScenarioError(f"scenario file {path} does not exist")
        known = names()
        hint = did_you_mean(str(name_or_path), known)
        raise ScenarioError(f"unknown scenario {str(name_or_path)!r}{hint} (`orchestrate list` shows the "
                            f"{len(known)} bundled ones; a file path ends in .toml, .ssd or .ssp)" if hint else
                            f"unknown scenario {str(name_or_path)!r}; bundled scenarios: {', '.join(known)} "
                            "(a file path ends in .toml, .ssd or .ssp)")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{path}: not a UTF-8 text file ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: {e}") from None
    problems = schema.problems(raw, SCHEMA)
    system = raw.get("system")
    if isinstance(system, str) and system and not system_path(path, system).is_file():
        problems.append(f"system = {system!r}: no such file {system_path(path, system)}"
                        + (f" (bundled systems: {', '.join(_bundled_systems())})" if system.startswith(BUNDLED)
                           else f"; a bundled system is named '{BUNDLED}systems/NAME.ssd'"))
    if problems:
        raise ScenarioError(f"{path}: " + problems[0] if len(problems) == 1 else
                            f"{path}: {len(problems)} problems:\n  - " + "\n  - ".join(problems))
    signals = tuple(Signal(s["target"], tuple(map(float, s["times"])), tuple(map(float, s["values"])))
                    for s in raw.get("signals", []))
    labels = {f"{comp}.{name}": path.name for comp, values in raw.get("parameters", {}).items() for name in values}
    return Scenario(name=path.stem, description=raw.get("description", ""), system_path=system_path(path, raw["system"]),
                    stop_time=float(raw["stop_time"]), step_size=float(raw.get("step_size", DEFAULT_STEP)),
                    thesis=raw.get("thesis", ""), parameters=raw.get("parameters", {}), signals=signals,
                    metrics={**DEFAULT_METRICS, **raw.get("metrics", {})}, record=tuple(raw.get("record", ())),
                    extra=raw.get("extra", {}), rates={k: float(v) for k, v in raw.get("rates", {}).items()},
                    rate_labels={k: f"{path.name}: [rates]" for k in raw.get("rates", {})}, parameter_labels=labels)


# -- the wiring edits: data edits of the system structure ------------------------------------------------

def _endpoint(text: str) -> tuple[str, str] | None:
    elem, dot, conn = text.strip().partition(".")
    return (elem, conn) if dot and elem and conn else None


def _apply_edits(system: ssp.SystemStructure, edits: tuple[Edit, ...]) -> ssp.SystemStructure:
    if not edits:
        return system
    s = copy.deepcopy(system)
    problems = []
    names_ = {c.name for c in s.components}
    for e in edits:
        if e.kind in ("replace", "add"):
            what = f"--{e.kind} {e.a}={e.b}"
            if e.kind == "replace" and e.a not in names_:
                problems.append(f"{what}: no component '{e.a}'" + (did_you_mean(e.a, sorted(names_)) or
                                                                    f" (components: {', '.join(sorted(names_))})"))
            elif e.kind == "add" and e.a in names_:
                problems.append(f"{what}: a component '{e.a}' already exists")
            elif not Path(e.b).is_file():
                problems.append(f"{what}: file '{e.b}' does not exist")
            elif e.kind == "replace":
                s.component(e.a).source = str(Path(e.b).resolve())
            else:
                s.components.append(ssp.Component(name=e.a, source=str(Path(e.b).resolve())))
                names_.add(e.a)
        else:
            src, dst = _endpoint(e.a), _endpoint(e.b)
            if src is None or dst is None:
                problems.append(f"--connect '{e.a}->{e.b}': expected 'component.output->component.input'")
                continue
            s.connections = [k for k in s.connections if (k.end_element, k.end_connector) != dst]
            s.connections.append(ssp.Connection(*src, *dst))
    if problems:
        raise ConfigurationError(problems)
    return s


def parse_set(items: list[str] | tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """``comp.param=value`` strings -> {comp: {param: value}}; numbers and true/false are converted."""
    out: dict = {}
    problems = []
    for item in items:
        key, eq, text = item.partition("=")
        comp, dot, param = key.partition(".")
        if not eq or not dot or not comp or not param:
            problems.append(f"--set {item!r}: expected 'component.parameter=value'")
            continue
        text = text.strip()
        value: object
        if text.lower() in ("true", "false"):
            value = text.lower() == "true"
        else:
            try:
                value = int(text) if text.lstrip("+-").isdigit() else float(text)
            except ValueError:
                value = text
        out.setdefault(comp, {})[param] = value
    if problems:
        raise ConfigurationError(problems)
    return out


# -- run options and the resolved run -------------------------------------------------------------------

SCHEMES = ("gauss-seidel", "jacobi")
BACKENDS = ("fmu", "core")
ENGINES = ("ours", "libcosim", "ecos", "omsimulator")


@dataclass(frozen=True)
class RunOptions:
    """How to run a scenario (everything but the scenario's own content; edits are on :class:`Scenario`)."""

    stop_time: float | None = None
    step_size: float | None = None
    scheme: str = "gauss-seidel"
    #: "fmu" (the FMUs through raw FMI calls) or "core" (the same cores in-process)
    backend: str = "fmu"
    #: the master's stepping loop: "auto" (compiled when every component is an FMU), "compiled" or
    #: "python" (the reference); :attr:`orchestrate.cosim.RunConfig.loop`
    loop: str = "auto"
    #: "ours" (this master), or "libcosim" / "ecos" / "omsimulator" (the scenario exported to SSP and run by
    #: that SSP tool)
    engine: str = "ours"
    #: write every output of every component to results.csv (default: the connected signals, scheduled
    #: inputs, the index signals and the scenario's ``record`` list)
    record_all: bool = False
    #: where the system's ``resources/*.fmu`` are (default :func:`fmu_dir`)
    fmu_dir: Path | None = None
    #: folder for results.csv, metrics.json, tracking.png (and failure.json); None writes nothing
    out: Path | None = None
    plot: bool = True
    #: the rate the rows are recorded at [Hz] (a rate on the run's grid); None: the base rate 1 / step_size
    record_rate: float | None = None
    #: where ``record_rate`` was given (the command line says ``--record-rate``): the words a refusal uses
    record_rate_label: str = "record_rate"
    #: more signals to write to results.csv: ``component.variable`` names or glob patterns (``plant.*``,
    #: ``*.u``), on top of the default selection (``--record``)
    record: tuple[str, ...] = ()
    #: tables driving inputs from time series (``--input-file``; :func:`orchestrate.cosim.inputs.read_inputs`);
    #: a driven input's connection, if it has one, is replaced by the table
    inputs: tuple[InputTable, ...] = ()

    def __post_init__(self):
        problems = []
        if isinstance(self.record, str):
            object.__setattr__(self, "record", (self.record,))
        object.__setattr__(self, "record", tuple(self.record))
        if isinstance(self.inputs, InputTable):
            object.__setattr__(self, "inputs", (self.inputs,))
        object.__setattr__(self, "inputs", tuple(self.inputs))
        for pattern in self.record:
            if not isinstance(pattern, str) or not pattern.strip():
                problems.append(f"record {pattern!r}: allowed 'component.variable' or a glob pattern such as 'plant.*'")
        for tab in self.inputs:
            if not isinstance(tab, InputTable):
                problems.append(f"inputs: {type(tab).__name__}: allowed InputTable (orchestrate.read_inputs)")
        if self.inputs and self.engine != "ours":
            problems.append(f"engine {self.engine!r}: input tables (inputs, --input-file) drive inputs in this master "
                            "only; allowed engine 'ours'")
        for name, value, allowed in (("scheme", self.scheme, SCHEMES), ("backend", self.backend, BACKENDS),
                                     ("engine", self.engine, ENGINES), ("loop", self.loop, LOOPS)):
            if value not in allowed:
                problems.append(f"{name} = {value!r}: allowed {', '.join(map(repr, allowed))}")
        for name in ("stop_time", "step_size"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                problems.append(f"{name} = {value!r}: allowed a finite number > 0 s")
        if self.engine != "ours" and (self.scheme != "gauss-seidel" or self.backend != "fmu" or self.loop != "auto"):
            problems.append(f"engine {self.engine!r} runs the exported FMUs with the tool's own (Jacobi) "
                            "algorithm; scheme, backend and loop do not apply")
        if problems:
            raise ConfigurationError(problems)


@dataclass(frozen=True)
class Prepared:
    """A scenario resolved for running: what every engine and tool starts from."""

    scenario: Scenario
    system: ssp.SystemStructure
    #: component -> {parameter: value} on top of the system's bindings
    parameters: dict[str, dict[str, Any]]
    signals: tuple[Signal, ...]
    stop_time: float
    step_size: float
    fmu_dir: Path
    archive: Path | None
    #: the grid of the run: the components' factors and the record stride (:func:`orchestrate.cosim.plan.rate_grid`)
    grid: RateGrid | None = None
    rates: tuple[tuple[str, float], ...] = ()
    record_rate: float | None = None
    rate_labels: tuple[tuple[str, str], ...] = ()
    record_rate_label: str = "record_rate"
    #: the tables driving inputs (:attr:`RunOptions.inputs`)
    inputs: tuple[InputTable, ...] = ()
    #: the system's connections the tables replace (``a.y -> b.u`` strings), in the system's order
    replaced: tuple[str, ...] = ()

    def run_config(self, **kw: Any) -> RunConfig:
        """The master's configuration for this run; ``kw`` sets the other :class:`RunConfig` fields."""
        return RunConfig(stop_time=self.stop_time, step_size=self.step_size, signals=self.signals,
                         fmu_dir=self.fmu_dir, rates=self.rates, record_rate=self.record_rate,
                         rate_labels=self.rate_labels, record_rate_label=self.record_rate_label,
                         inputs=self.inputs, **kw)

    def master(self, **kw: Any) -> Master:
        """The master of this run (its system, parameters and archive), configured by :meth:`run_config`."""
        return Master(self.system, self.run_config(**kw), self.parameters, ssp_archive=self.archive)

    @property
    def record_step(self) -> float:
        """The time between two recorded rows [s]."""
        return self.grid.step_size * self.grid.record_every if self.grid is not None else self.step_size




def horizon_problems(stop_time: float, step_size: float) -> list[str]:
    """Why ``stop_time`` cannot be run in whole steps of ``step_size`` (empty when it can)."""
    n = stop_time / step_size
    if n < 1.0 - 1e-9:
        return [f"step_size = {step_size!r} s is longer than stop_time = {stop_time!r} s: the run would have no step"]
    if n > MAX_STEPS:
        return [f"stop_time / step_size = {n:.3g} steps: allowed at most {MAX_STEPS:.0e} (step_size = "
                f"{step_size!r} s)"]
    k = round(n)
    if abs(n - k) > 1e-9 * max(1.0, n):
        lo, hi = math.floor(n) * step_size, math.ceil(n) * step_size
        return [f"stop_time = {stop_time!r} s is not a whole number of steps of {step_size!r} s ({n:.6g} steps); "
                f"use stop_time = {lo:.12g} or {hi:.12g}"]
    return []


def recorded_columns(scen: Scenario, opts: RunOptions, system: ssp.SystemStructure | None,
                     columns: Sequence[str]) -> list[str]:
    """The columns of ``results.csv`` of ``scen`` run with ``opts`` on ``system`` (as run), among the
    master's ``columns``: the connected signals, scheduled and driven inputs, index and ``signal_`` columns
    and the record patterns; every column with ``record_all``, or for a result read back (``system`` None,
    whose columns are the saved ones). See :meth:`orchestrate.api.SimulationResult.recorded_columns`."""
    if opts.record_all or system is None:
        return list(columns)
    cols = {f"{k.start_element}.{k.start_connector}" for k in system.connections}
    cols |= {s.target for s in scen.signals} | set(scen.metrics.values())
    cols |= {c for tab in opts.inputs for c in tab.columns}
    cols |= {c for c in columns if c.startswith("signal_")}
    cols |= {c for c in columns if any(fnmatch.fnmatchcase(c, p) for p in scen.record + opts.record)}
    return [c for c in columns if c in cols]


def prepare(scenario: Scenario, opts: RunOptions | None = None) -> Prepared:
    """Resolve ``scenario`` with ``opts``: the edited system, parameter values, signals and run settings.

    Raises :class:`ConfigurationError` when the horizon is not a whole number of steps (nothing is run
    shorter or longer than asked) or the wiring edits cannot be applied.
    """
    opts = opts or RunOptions()
    stop = opts.stop_time if opts.stop_time is not None else scenario.stop_time
    step = opts.step_size if opts.step_size is not None else scenario.step_size
    problems = horizon_problems(stop, step)
    if problems:
        raise ConfigurationError(problems)
    system, replaced = _driven(scenario, scenario.system(), opts.inputs)
    rates = tuple(scenario.rates.items())
    labels = tuple((k, scenario.rate_labels.get(k, "rate")) for k in scenario.rates)
    grid = rate_grid(step, dict(rates), system, round(stop / step), opts.record_rate, dict(labels),
                     opts.record_rate_label)
    if opts.engine in ("ecos", "omsimulator") and len(set(grid.factors.values())) > 1:
        raise ConfigurationError([f"engine '{opts.engine}' steps every component at the system's one step (it "
                                  "reads no osp:StepSizeHint): a multi-rate run (--rate) runs with engine 'ours' "
                                  "or 'libcosim'"])
    return Prepared(scenario=scenario, system=system,
                    parameters={k: dict(v) for k, v in scenario.parameters.items()},
                    signals=scenario.signals, stop_time=stop, step_size=step,
                    fmu_dir=Path(opts.fmu_dir) if opts.fmu_dir is not None else fmu_dir(),
                    archive=scenario.archive, grid=grid, rates=rates, record_rate=opts.record_rate,
                    rate_labels=labels, record_rate_label=opts.record_rate_label, inputs=opts.inputs,
                    replaced=replaced)


def _driven(scenario: Scenario, system: ssp.SystemStructure,
            inputs: tuple[InputTable, ...]) -> tuple[ssp.SystemStructure, tuple[str, ...]]:
    """``system`` without the connections into the inputs the tables drive (the table replaces a connection
    of the system); a driven input that a ``--connect`` edit or the scenario's ``[[signals]]`` also feed is
    refused: the user asked for two sources, and neither is to win silently."""
    if not inputs:
        return system, ()
    problems = []
    connected = {e.b.replace(" ", ""): e.a for e in scenario.edits if e.kind == "connect"}
    signalled = {s.target for s in scenario.signals}
    driven = {}
    for tab in inputs:
        for target in tab.columns:
            if target in connected:
                problems.append(f"{tab.source}: column {target}: '--connect {connected[target]}->{target}' feeds this "
                                "input too; drop one of them")
            elif target in signalled:
                problems.append(f"{tab.source}: column {target}: the scenario's [[signals]] drive this input too; drop "
                                "one of them")
            driven.setdefault(target, tab.source)
    if problems:
        raise ConfigurationError(problems)
    s = copy.deepcopy(system)
    keep, replaced = [], []
    for k in s.connections:
        target = f"{k.end_element}.{k.end_connector}"
        if target in driven:
            replaced.append(str(k))
            log.info("%s drives %s in place of its connection %s", driven[target], target, k)
        else:
            keep.append(k)
    s.connections = keep
    return s, tuple(replaced)
