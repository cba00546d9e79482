"""What a scenario runs, resolved as a run would resolve it: ``orchestrate info`` and ``Scenario.describe()``.

The components come from the checked plan of the run (:meth:`orchestrate.cosim.Master.plan`), so the
interface shown is the one the chosen backend uses; a configuration that cannot run raises the same
:class:`~orchestrate.cosim.ConfigurationError` a run would, before anything runs. This module holds the
description and how it reads; :meth:`orchestrate.scenario.Scenario.describe` prepares and plans the run
and hands both to :func:`build` (so that the description sits below the scenario, not beside it).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence

from fmus.registry import FMUS, core_class
from orchestrate.cosim.checks import start_value, unused_by_choice

__all__ = ["Description", "ComponentInfo", "ParameterInfo", "build", "FMU_DEFAULT"]

#: the source of a value no one gave: the FMU's own start value
FMU_DEFAULT = "FMU default"


@dataclass(frozen=True)
class ComponentInfo:
    name: str
    #: the FMU's modelName
    model: str
    #: the FMU file the run uses (``ARCHIVE.ssp!/resources/X.fmu`` inside an archive)
    fmu: str
    #: the component's communication rate [Hz]
    rate_hz: float
    #: whether its outputs depend on its inputs at the same instant (it steps first, Gauss–Seidel)
    feedthrough: bool


@dataclass(frozen=True)
class ParameterInfo:
    component: str
    name: str
    value: Any
    unit: str
    #: the allowed values, as a refusal states them
    range: str
    #: where the value comes from: ``FMU default``, the system file (its bindings), the scenario file,
    #: ``--set``, ``Scenario.set``
    source: str
    description: str
    #: None when the run uses it; else why not (``law = 'sdcarc'``: it is another law's)
    unused: str | None = None


@dataclass(frozen=True)
class Description:
    """A scenario as it would run: see :meth:`orchestrate.scenario.Scenario.describe`."""

    scenario: str
    description: str
    system: str
    stop_time: float
    step_size: float
    backend: str
    components: tuple[ComponentInfo, ...]
    parameters: tuple[ParameterInfo, ...]
    #: ``{"from": "a.y", "to": "b.u", "factor": 1.0, "offset": 0.0}``
    connections: tuple[dict, ...]
    #: ``{"target": "plant.u_dist", "times": [...], "values": [...]}``
    signals: tuple[dict, ...]
    #: the signals the indices use (position, reference, input)
    metrics: dict
    #: the columns of results.csv (besides ``time``)
    record: tuple[str, ...]

    def to_dict(self) -> dict:
        """Plain data (JSON-ready): ``orchestrate info --json``."""
        out = asdict(self)
        for p in out["parameters"]:  # inf is not JSON
            if isinstance(p["value"], float) and not math.isfinite(p["value"]):
                p["value"] = repr(p["value"])
        return out

    def text(self, unused: bool = False) -> str:
        """The description for a reader; ``unused``: also the parameters the run does not use (other
        laws'), which are left out by default."""
        lines = [f"scenario {self.scenario}: {self.description}" if self.description else f"scenario {self.scenario}",
                 f"system   {self.system}",
                 f"run      {self.stop_time:g} s in steps of {self.step_size:g} s ({1 / self.step_size:g} Hz), "
                 f"backend {self.backend}", "", "components:"]
        w = max(len(c.name) for c in self.components)
        for c in self.components:
            lines.append(f"  {c.name:<{w}}  {c.model:<11} {c.rate_hz:>8g} Hz  "
                         f"{'feed-through  ' if c.feedthrough else ''}{c.fmu}")
        shown = [p for p in self.parameters if unused or p.unused is None]
        for comp in self.components:
            rows = [p for p in shown if p.component == comp.name]
            if not rows:
                continue
            lines += ["", f"parameters of {comp.name} ({comp.model}):"]
            cells = [(p.name, _value_text(p.value), p.unit, p.range, p.source + (f"; unused: {p.unused}"
                                                                                   if p.unused else "")) for p in rows]
            widths = [max(len(r[i]) for r in cells) for i in range(4)]
            for r in cells:
                lines.append("  " + "  ".join(f"{r[i]:<{widths[i]}}" for i in range(4)) + "  " + r[4])
        hidden = len(self.parameters) - len(shown)
        if hidden:
            lines += ["", f"({hidden} parameters of laws or methods this run does not select are not shown; "
                          "--all shows them)"]
        lines += ["", "connections:"] + [
            f"  {k['from']} -> {k['to']}" + (f"  (x {k['factor']:g} + {k['offset']:g})"
                                             if (k["factor"], k["offset"]) != (1.0, 0.0) else "")
            for k in self.connections]
        if self.signals:
            lines += ["", "signals (piecewise constant):"] + [
                f"  {s['target']}: " + ", ".join(f"{v:g} from {t:g} s" for t, v in zip(s["times"], s["values"]))
                for s in self.signals]
        lines += ["", "indices on: " + ", ".join(f"{k} = {v}" for k, v in self.metrics.items()),
                  f"results.csv records {len(self.record)} signals: " + ", ".join(self.record)]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.text()


def _value_text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def _range_of(model: str, var) -> str:
    """The allowed values of a parameter: our cores' own statement, else the model description's."""
    if model in FMUS:
        for p in core_class(model).PARAMS:
            if p.name == var.name:
                return p.allowed()
    if var.type in ("Real", "Integer") and (var.min is not None or var.max is not None):
        return f"[{var.min if var.min is not None else '-inf'}, {var.max if var.max is not None else 'inf'}]"
    return ""


def build(scenario, opts, prep, plan, record: Sequence[str]) -> Description:
    """The description of ``scenario`` (an :class:`orchestrate.scenario.Scenario`) run with ``opts``: from
    its prepared run ``prep`` (:func:`orchestrate.scenario.prepare`), the run's checked ``plan`` and the
    columns it records (``record``)."""
    system_name = scenario.system_path.name
    base_hz = 1.0 / prep.step_size
    components, params = [], []
    for name, iface in plan.components.items():
        comp = prep.system.component(name)
        factor = plan.factor(name) / plan.base_every
        # inside an archive: the entry, not the temporary folder it is extracted to
        fmu = f"{prep.archive}!/{comp.source}" if prep.archive is not None else str(iface.path)
        components.append(ComponentInfo(name, iface.model_name, fmu, base_hz / factor, bool(iface.input_deps)))
        given = plan.parameters.get(name, {})
        for var in iface.variables.values():
            if var.causality != "parameter":
                continue
            if var.name in prep.parameters.get(name, {}):
                source = scenario.parameter_labels.get(f"{name}.{var.name}", scenario.name)
            elif var.name in comp.parameters:
                source = system_name
            else:
                source = FMU_DEFAULT
            value = given[var.name] if var.name in given else start_value(var)
            unused = unused_by_choice(iface, var.name, given)
            params.append(ParameterInfo(
                name, var.name, value, getattr(var, "unit", None) or "", _range_of(iface.model_name, var), source,
                var.description or "", None if unused is None else f"{unused[0]} = {unused[2]!r}"))
    connections = tuple({"from": f"{k.start_element}.{k.start_connector}", "to": f"{k.end_element}.{k.end_connector}",
                         "factor": k.factor, "offset": k.offset} for k in prep.system.connections)
    signals = tuple({"target": s.target, "times": list(s.times), "values": list(s.values)} for s in prep.signals)
    return Description(scenario.name, scenario.description, str(scenario.system_path), prep.stop_time,
                       prep.step_size, opts.backend, tuple(components), tuple(params), connections, signals,
                       dict(scenario.metrics), tuple(record))
