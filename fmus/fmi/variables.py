"""Parameters and ports of a core as FMI variables, the units table, and the model description parts
pythonfmu 0.7.0 does not write (``UnitDefinitions``, ``unit``/``min``/``max``, ``ModelStructure``, the
``VendorAnnotations`` that declare the parameter defaults resource).

Parameter defaults resource. An FMU may carry ``resources/``:data:`DEFAULTS_FILE`, a JSON object of
parameter name -> value: its parameters then start from those values instead of the core's defaults, at
fmi2Instantiate and after fmi2Reset, and its model description's start values say the same. The export
of a scenario writes such FMUs (:mod:`orchestrate.variant`), so that a tool which applies none of an
archive's bindings runs the scenario's system. The built FMUs carry no such file; their model description
declares that they apply one (:func:`write_vendor_annotations`), which is how the export knows.
"""
from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial
from pythonfmu.variables import ScalarVariable

__all__ = ["UNITS", "KINDS", "DEFAULTS_FILE", "DEFAULTS_TOOL", "DefaultsError", "parse_defaults", "UnitReal",
           "RangedInteger", "parameter_variable", "input_variable", "output_variable", "read_defaults", "write_unit_definitions",
           "write_model_structure", "write_vendor_annotations"]

#: the file of ``resources/`` whose parameter values replace the core's defaults (see the module docstring)
DEFAULTS_FILE = "parameter_defaults.json"
#: the ``VendorAnnotations`` tool under which the model description declares :data:`DEFAULTS_FILE`
DEFAULTS_TOOL = "SARC-FMI"

#: SI base-unit exponents (kg, m, s, A) of every unit the FMUs use
UNITS: dict[str, dict[str, int]] = {
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
    "1/s3": {"s": -3},
    "1/m": {"m": -1},
    "1/m2": {"m": -2},
    "s/m": {"s": 1, "m": -1},
    "kg": {"kg": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "N/V": {"s": 1, "A": 1, "m": -1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "V/m": {"kg": 1, "m": 1, "s": -3, "A": -1},
    "V.s/m": {"kg": 1, "m": 1, "s": -2, "A": -1},
    "V.s2/m": {"kg": 1, "m": 1, "s": -1, "A": -1},
    "N.s2/m": {"kg": 1},
    "N/(m.s)": {"kg": 1, "s": -3},
    "m/(s2.V)": {"kg": -1, "m": -1, "s": 1, "A": 1},
    "kg/s": {"kg": 1, "s": -1},
    "rad/s": {"s": -1},
    "1/(s2.V2)": {"kg": -2, "m": -4, "s": 4, "A": 2},
    "V.m/s": {"kg": 1, "m": 3, "s": -4, "A": -1},
    "m/(s.V)": {"kg": -1, "m": -1, "s": 2, "A": 1},
    "V/m3": {"kg": 1, "m": -1, "s": -3, "A": -1},
    "V.s2/m3": {"kg": 1, "m": -1, "s": -1, "A": -1},
}

#: FMI type name -> pythonfmu variable class (a get/set request names the type it expects)
KINDS: dict[str, type[ScalarVariable]] = {"Real": Real, "Integer": Integer, "Boolean": Boolean,
                                          "String": String}


class DefaultsError(ValueError):
    """The parameter defaults resource of an FMU cannot be read or applied (the FMU does not instantiate)."""


def read_defaults(resources: str | None) -> dict[str, Any]:
    """The values of ``resources``/:data:`DEFAULTS_FILE` by parameter name; empty when there is none.

    Only the form is checked here (a JSON object); the names and values are checked against the core's
    parameters by whoever applies them."""
    if not resources:
        return {}
    path = os.path.join(resources, DEFAULTS_FILE)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except FileNotFoundError:
        return {}
    except (OSError, UnicodeDecodeError) as err:
        raise DefaultsError(f"resources/{DEFAULTS_FILE} cannot be read: {err}") from None
    return parse_defaults(text)


def parse_defaults(text: str | bytes) -> dict:
    """The parameter name -> value object of a defaults resource's text; :class:`DefaultsError` if it is
    not one."""
    import json  # only FMUs that carry the file need it

    try:
        values = json.loads(text)
    except ValueError as err:
        raise DefaultsError(f"resources/{DEFAULTS_FILE} is not valid JSON: {err}") from None
    if not isinstance(values, dict):
        raise DefaultsError(f"resources/{DEFAULTS_FILE} holds a JSON {type(values).__name__}: allowed an object "
                            "of parameter name -> value")
    return values


class UnitReal(Real):
    """pythonfmu's Real plus unit/min/max, which it does not emit."""

    def __init__(self, name: str, unit: str = "", vmin: float | None = None, vmax: float | None = None,
                 **kwargs: Any):
        super().__init__(name, **kwargs)
        if unit and unit not in UNITS:
            raise KeyError(f"unit {unit!r} of variable {name!r} is not in fmus.fmi.variables.UNITS")
        self.unit, self.vmin, self.vmax = unit, vmin, vmax

    def to_xml(self) -> Element:
        node = super().to_xml()
        real = node.find("Real")
        if self.unit:
            real.set("unit", self.unit)
        if self.vmin is not None:
            real.set("min", f"{self.vmin:.16g}")
        if self.vmax is not None:
            real.set("max", f"{self.vmax:.16g}")
        return node


class RangedInteger(Integer):
    """pythonfmu's Integer plus min/max."""

    def __init__(self, name: str, vmin: float | None = None, vmax: float | None = None, **kwargs: Any):
        super().__init__(name, **kwargs)
        self.vmin, self.vmax = vmin, vmax

    def to_xml(self) -> Element:
        node = super().to_xml()
        integer = node.find("Integer")
        if self.vmin is not None:
            integer.set("min", str(int(self.vmin)))
        if self.vmax is not None:
            integer.set("max", str(int(self.vmax)))
        return node


def parameter_variable(p: Any, getter: Callable[[], Any], setter: Callable[[Any], None]) -> ScalarVariable:
    """The FMI variable of the core parameter ``p`` (a :class:`~fmus.common.contract.Param`)."""
    common = dict(causality=Fmi2Causality.parameter,
                  variability=Fmi2Variability.tunable if p.tunable else Fmi2Variability.fixed,
                  description=p.description or p.name, start=p.default, getter=getter, setter=setter)
    kind = p.kind
    if kind == "real":
        return UnitReal(p.name, p.unit, p.min, p.max, **common)
    if kind == "integer":
        return RangedInteger(p.name, p.min, p.max, **common)
    if kind == "boolean":
        return Boolean(p.name, **common)
    desc = f"{common['description']} ({' | '.join(p.choices)})" if p.choices else common["description"]
    common["description"] = desc
    return String(p.name, **common)


def input_variable(port: Any, getter: Callable[[], float], setter: Callable[[float], None]) -> UnitReal:
    """The FMI variable of the core input ``port`` (a :class:`~fmus.common.contract.Port`)."""
    return UnitReal(port.name, port.unit, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                    description=port.description, start=port.start, getter=getter, setter=setter)


def output_variable(port: Any, getter: Callable[[], float]) -> UnitReal:
    """The FMI variable of the core output ``port``."""
    return UnitReal(port.name, port.unit, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                    description=port.description, initial=Fmi2Initial.calculated, getter=getter)


def write_unit_definitions(root: Element, variables: Iterable[ScalarVariable]) -> None:
    """Insert ``UnitDefinitions`` (every unit the variables use) after ``CoSimulation``."""
    used = sorted({v.unit for v in variables if isinstance(v, UnitReal) and v.unit})
    if used:
        units = Element("UnitDefinitions")
        for name in used:
            unit = SubElement(units, "Unit", name=name)
            SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})
        cosim = root.find("CoSimulation")
        root.insert(list(root).index(cosim) + 1, units)


def write_model_structure(root: Element, variables: Iterable[ScalarVariable], feedthrough: bool) -> None:
    """Replace ``ModelStructure`` by the outputs with their dependencies and the initial unknowns with theirs.

    With ``feedthrough`` every output depends on every input (so a master can order the components).
    At initialization the outputs are computed from the parameters and the inputs set so far (a get in
    Initialization Mode gives the values at t0): an initial unknown depends on every parameter, and on
    every input only with ``feedthrough``. Written out, because a missing ``dependencies`` means "depends
    on every known" (FMI 2.0), every input included: a tool that orders initialization by them would see
    an algebraic loop through each state block's outputs.
    """
    variables = list(variables)
    index = {v.value_reference: i + 1 for i, v in enumerate(variables)}
    inputs = [index[v.value_reference] for v in variables if v.causality == Fmi2Causality.input]
    parameters = [index[v.value_reference] for v in variables if v.causality == Fmi2Causality.parameter]
    deps = " ".join(map(str, inputs)) if feedthrough else ""
    init_deps = " ".join(map(str, sorted(parameters + (inputs if feedthrough else []))))
    structure = root.find("ModelStructure")
    for child in list(structure):
        structure.remove(child)
    outputs = [index[v.value_reference] for v in variables if v.causality == Fmi2Causality.output]
    if outputs:
        out_node = SubElement(structure, "Outputs")
        init_node = Element("InitialUnknowns")
        for i in outputs:
            attrs = {"index": str(i), "dependencies": deps}
            if deps:
                attrs["dependenciesKind"] = " ".join("dependent" for _ in inputs)
            SubElement(out_node, "Unknown", attrs)
            SubElement(init_node, "Unknown", {"index": str(i), "dependencies": init_deps})
        structure.append(init_node)


def write_vendor_annotations(root: Element) -> None:
    """Declare, before ``ModelVariables``, that the FMU applies ``resources/``:data:`DEFAULTS_FILE` when it
    carries one (``<Tool name="SARC-FMI"><ParameterDefaults resource="..."/></Tool>``)."""
    annotations = Element("VendorAnnotations")
    tool = SubElement(annotations, "Tool", name=DEFAULTS_TOOL)
    SubElement(tool, "ParameterDefaults", resource=DEFAULTS_FILE)
    model_variables = root.find("ModelVariables")
    root.insert(list(root).index(model_variables), annotations)
