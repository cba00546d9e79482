"""Scenarios: an SSP system (the wiring, with its parameter bindings) plus run settings (a TOML file).

``orchestrate/scenarios/<name>.toml``::

    description = "..."
    thesis = "S2.5 ..."                 # what the thesis reports for it (informative)
    system = "systems/p2p_loop.ssd"     # relative to the TOML file
    stop_time = 40.0
    step_size = 0.0004                  # optional; 1/2500 s by default
    [parameters.controller]             # applied on top of the .ssd's ParameterBindings
    law = "sarc"
    [[signals]]                         # piecewise-constant signals into unconnected inputs
    target = "plant.u_dist"
    times = [0.0, 3.0]
    values = [0.0, 1.0]
    record = ["plant.z"]                # also written to results.csv (connected signals always are)
    [metrics]                           # which signals the indices use (these are the defaults)
    position = "plant.x_meas"
    reference = "trajectory.x_d"
    input = "controller.u"
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from orchestrate import ssp
from orchestrate.engine import ConfigurationError, Signal

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
DEFAULT_STEP = 1.0 / 2500.0


class ScenarioError(ValueError):
    """Unknown scenario or malformed scenario file."""


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    system_path: Path
    stop_time: float
    step_size: float = DEFAULT_STEP
    thesis: str = ""
    parameters: dict = field(default_factory=dict)
    signals: tuple[Signal, ...] = ()
    metrics: dict = field(default_factory=lambda: {"position": "plant.x_meas", "reference": "trajectory.x_d",
                                                   "input": "controller.u"})
    #: signals written to results.csv besides the connected ones (``component.variable``)
    record: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict)

    def system(self) -> ssp.SystemStructure:
        return ssp.read(self.system_path)

    def with_parameters(self, overrides: dict) -> "Scenario":
        merged = {k: dict(v) for k, v in self.parameters.items()}
        for comp, values in overrides.items():
            merged.setdefault(comp, {}).update(values)
        return replace(self, parameters=merged)


def names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def from_ssp(path: Path) -> Scenario:
    """An exported archive run as it is: its own bindings, DefaultExperiment and step annotation."""
    system = ssp.read(path)
    if system.stop_time is None:
        raise ScenarioError(f"{path}: no DefaultExperiment stopTime; give --stop-time")
    return Scenario(name=path.stem, description=f"SSP archive {path.name}", system_path=path,
                    stop_time=system.stop_time, step_size=system.step_size or DEFAULT_STEP)


def load(name_or_path: str) -> Scenario:
    path = Path(name_or_path)
    if path.suffix == ".ssp":
        if not path.is_file():
            raise ScenarioError(f"SSP archive {path} does not exist")
        return from_ssp(path)
    if path.suffix != ".toml":
        path = SCENARIO_DIR / f"{name_or_path}.toml"
    if not path.exists():
        known = names()
        raise ScenarioError(f"unknown scenario {name_or_path!r}; known scenarios: {', '.join(known)}")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: {e}") from None
    allowed = {"description", "thesis", "system", "stop_time", "step_size", "parameters", "signals", "metrics",
               "record", "extra"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ScenarioError(f"{path}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")
    for key in ("system", "stop_time"):
        if key not in raw:
            raise ScenarioError(f"{path}: missing '{key}'")
    try:
        signals = tuple(Signal(s["target"], tuple(map(float, s["times"])), tuple(map(float, s["values"])))
                        for s in raw.get("signals", []))
    except (KeyError, TypeError, ValueError) as e:
        raise ScenarioError(f"{path}: bad [[signals]] entry: {e}") from None
    metrics = {"position": "plant.x_meas", "reference": "trajectory.x_d", "input": "controller.u"}
    metrics.update(raw.get("metrics", {}))
    return Scenario(name=path.stem, description=raw.get("description", ""), system_path=path.parent / raw["system"],
                    stop_time=float(raw["stop_time"]), step_size=float(raw.get("step_size", DEFAULT_STEP)),
                    thesis=raw.get("thesis", ""), parameters=raw.get("parameters", {}), signals=signals,
                    metrics=metrics, record=tuple(raw.get("record", ())), extra=raw.get("extra", {}))


# -- command-line edits of the wiring: all are data edits of the system structure -----------------------

def _endpoint(text: str, what: str) -> tuple[str, str]:
    elem, dot, conn = text.strip().partition(".")
    if not dot or not elem or not conn:
        raise ConfigurationError([f"{what} {text!r}: expected 'component.variable'"])
    return elem, conn


def edit_system(system: ssp.SystemStructure, replace_: list[str] = (), add: list[str] = (),
                connect: list[str] = ()) -> ssp.SystemStructure:
    """Apply ``--replace comp=path.fmu``, ``--add name=path.fmu`` and ``--connect 'a.y->b.u'`` edits.

    ``--connect`` replaces any existing connection into the same input. Returns a new structure.
    """
    import copy

    s = copy.deepcopy(system)
    problems = []
    names_ = {c.name for c in s.components}
    for item in replace_:
        name, eq, path = item.partition("=")
        if not eq:
            problems.append(f"--replace {item!r}: expected 'component=path.fmu'")
        elif name not in names_:
            problems.append(f"--replace {item!r}: no component '{name}' (components: {', '.join(sorted(names_))})")
        elif not Path(path).is_file():
            problems.append(f"--replace {item!r}: file '{path}' does not exist")
        else:
            s.component(name).source = str(Path(path).resolve())
    for item in add:
        name, eq, path = item.partition("=")
        if not eq or not name:
            problems.append(f"--add {item!r}: expected 'name=path.fmu'")
        elif name in names_:
            problems.append(f"--add {item!r}: a component '{name}' already exists")
        elif not Path(path).is_file():
            problems.append(f"--add {item!r}: file '{path}' does not exist")
        else:
            s.components.append(ssp.Component(name=name, source=str(Path(path).resolve())))
            names_.add(name)
    for item in connect:
        a, arrow, b = item.partition("->")
        if not arrow:
            problems.append(f"--connect {item!r}: expected 'component.output->component.input'")
            continue
        try:
            (se, sc), (ee, ec) = _endpoint(a, "--connect"), _endpoint(b, "--connect")
        except ConfigurationError as e:
            problems.extend(e.problems)
            continue
        s.connections = [k for k in s.connections if not (k.end_element == ee and k.end_connector == ec)]
        s.connections.append(ssp.Connection(se, sc, ee, ec))
    if problems:
        raise ConfigurationError(problems)
    return s


def parse_set(items: list[str]) -> dict:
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
