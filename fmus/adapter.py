"""Thin pythonfmu adapter: turns a core :class:`~fmus.common.block.Block` into an FMI 2.0 co-simulation slave.

An FMU script only says which core it wraps (see ``fmus/plant/plant_fmu.py``)::

    class Plant(adapter.BlockSlave):
        CORE = model.LinearMotor

pythonfmu 0.7.0 frees the script module's namespace on every instantiation; ``BlockSlave.__init_subclass__``
balances that (see there), so scripts need nothing special.

The adapter declares one FMI variable per parameter and port of the core (with unit, range and
description), maps inputs and outputs straight onto the core's attributes, and at
``exitInitializationMode`` builds the core from the parameter values. Everything FMI-specific that
pythonfmu leaves out is completed here when the model description is written: ``UnitDefinitions``,
``unit``/``min``/``max`` on every variable, ``ModelStructure`` output dependencies (so a master can
order the components) and ``InitialUnknowns``.

What a host sees on bad input (pythonfmu maps any Python exception to fmi2Fatal): the refusal is logged
first, category ``logStatusError``, as ``<instance>: parameter '<name>' = <value> is invalid: allowed
<range>``, then the call returns fmi2Fatal. A ``do_step`` that cannot be taken returns fmi2Discard.
"""
from __future__ import annotations

import math
import operator
import sys
from typing import ClassVar
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from fmus import __version__
from fmus.common.block import Block, Param, ParameterError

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


_PINNED_MODULE_DICTS: list[dict] = []


class _UnitReal(Real):
    """pythonfmu's Real plus unit/min/max, which it does not emit."""

    def __init__(self, name: str, unit: str = "", vmin=None, vmax=None, **kwargs):
        super().__init__(name, **kwargs)
        if unit and unit not in UNITS:
            raise KeyError(f"unit {unit!r} of variable {name!r} is not in fmus.adapter.UNITS")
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


class _RangedInteger(Integer):
    def __init__(self, name: str, vmin=None, vmax=None, **kwargs):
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


class BlockSlave(Fmi2Slave):
    """Generic FMI adapter for one core block; subclasses set ``CORE`` (and may add a description)."""

    CORE: ClassVar[type[Block]]
    author = "SARC-FMI project"
    license = "MIT"
    version = __version__
    default_experiment = DefaultExperiment(start_time=0.0, step_size=0.0004)
    log_categories = {
        "logStatusWarning": "Messages with fmi2Warning status (e.g. advisory design checks).",
        "logStatusError": "Messages with fmi2Error status (refused parameters or inputs).",
        "logStatusFatal": "Messages with fmi2Fatal status.",
        "logAll": "All messages, including informational ones.",
    }

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # pythonfmu 0.7.0's fmi2Instantiate (findClass) re-executes the FMU script in its module's
        # __dict__ and then Py_DECREFs that dict, a borrowed reference: the dict is freed while the module
        # still uses it and the next instantiation in the process crashes (upstream issue #228). Each
        # execution of the script's class statement lands here first, so one reference kept per
        # execution balances that DECREF. Kept forever, like the module itself.
        module = sys.modules.get(cls.__module__)
        if module is not None:
            _PINNED_MODULE_DICTS.append(module.__dict__)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        core = self.CORE
        self.description = (core.__doc__ or core.__name__).strip().splitlines()[0]
        self._params = {p.name: p.default for p in core.PARAMS}
        self.core = core()
        self._initialized = False
        self._advised = False
        for p in core.PARAMS:
            self.register_variable(self._param_variable(p))
        for port in core.INPUTS:
            self.register_variable(_UnitReal(
                port.name, port.unit, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                description=port.description, start=port.start,
                getter=self._attr_getter(port.name), setter=self._attr_setter(port.name)))
        for port in core.OUTPUTS:
            self.register_variable(_UnitReal(
                port.name, port.unit, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                description=port.description, initial=Fmi2Initial.calculated,
                getter=self._attr_getter(port.name)))
        names = [port.name for port in core.INPUTS]
        self._input_values = (operator.attrgetter(*names) if len(names) > 1 else
                              (lambda c, n=names[0]: (getattr(c, n),)) if names else (lambda c: ()))

    # -- variable plumbing ---------------------------------------------------------------------------
    def _attr_getter(self, name):
        return lambda: getattr(self.core, name)

    def _attr_setter(self, name):
        return lambda v: setattr(self.core, name, v)

    def _param_variable(self, p: Param):
        params = self._params
        get = lambda: params[p.name]  # noqa: E731

        def put(value, p=p):
            if self._initialized and not p.tunable:
                self._refuse(ParameterError(p.name, value, "no change after initialization (fixed parameter)"))
            params[p.name] = value

        common = dict(causality=Fmi2Causality.parameter,
                      variability=Fmi2Variability.tunable if p.tunable else Fmi2Variability.fixed,
                      description=p.description or p.name, start=p.default, getter=get, setter=put)
        kind = p.kind
        if kind == "real":
            return _UnitReal(p.name, p.unit, p.min, p.max, **common)
        if kind == "integer":
            return _RangedInteger(p.name, p.min, p.max, **common)
        if kind == "boolean":
            return Boolean(p.name, **common)
        desc = f"{common['description']} ({' | '.join(p.choices)})" if p.choices else common["description"]
        common["description"] = desc
        return String(p.name, **common)

    def _refuse(self, err: Exception):
        self.log(f"{self.instance_name}: {err}", Fmi2Status.error, "logStatusError")
        raise err

    # -- FMI calls -----------------------------------------------------------------------------------
    # pythonfmu's get_real/set_real test every variable with isinstance(var, Real), which for a subclass
    # of Real (our _UnitReal) goes through ABCMeta.__instancecheck__: ~0.2 µs a variable, several µs per
    # closed-loop step. Same behaviour here with the accessors looked up once; any other reference
    # falls back to pythonfmu's own method and its TypeError.
    def get_real(self, vrs):
        get = self.__dict__.get("_real_getters")
        if get is None:
            get = self._real_getters = {vr: v.getter for vr, v in self.vars.items() if isinstance(v, Real)}
        try:
            return [float(get[vr]()) for vr in vrs]
        except KeyError:
            return super().get_real(vrs)

    def set_real(self, vrs, values):
        put = self.__dict__.get("_real_setters")
        if put is None:
            put = self._real_setters = {vr: v.setter for vr, v in self.vars.items()
                                        if isinstance(v, Real) and v.setter is not None}
        try:
            for vr, value in zip(vrs, values):
                put[vr](value)
        except KeyError:
            super().set_real(vrs, values)

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._t0 = start_time

    def exit_initialization_mode(self):
        old = self.core
        try:
            core = self.CORE(**self._params)
        except ParameterError as err:
            self._refuse(err)
        for port in self.CORE.INPUTS:
            setattr(core, port.name, getattr(old, port.name))
        core.initialize(getattr(self, "_t0", 0.0))
        self.core = core
        self._initialized = True
        self.log(f"{self.instance_name}: initialized {type(core).__name__}", Fmi2Status.ok, "logAll")

    def do_step(self, current_time: float, step_size: float) -> bool:
        if not self._initialized:
            self.log(f"{self.instance_name}: doStep before initialization", Fmi2Status.error, "logStatusError")
            return False
        core = self.core
        # one C-level sum: NaN or inf if any input is (or on overflow); the loop then names the input
        if not math.isfinite(sum(self._input_values(core))):
            for port in self.CORE.INPUTS:
                if not math.isfinite(getattr(core, port.name)):
                    self.log(f"{self.instance_name}: input '{port.name}' = {getattr(core, port.name)!r} at "
                             f"t = {current_time:.6g} s is not finite; step refused", Fmi2Status.discard,
                             "logStatusError")
                    return False
        if not self._advised:
            # design checks that depend on the step (e.g. k_s T/m of the LuGre law) are known only now
            self._advised = True
            for text in getattr(core, "init_warnings", lambda h: [])(step_size):
                self.log(f"{self.instance_name}: {text}", Fmi2Status.warning, "logStatusWarning")
        core.step(current_time, step_size)
        return True

    # -- model description completion ----------------------------------------------------------------
    def to_xml(self, model_options=dict()) -> Element:  # noqa: B006 - signature of the base class
        root = super().to_xml(model_options)
        used = sorted({v.unit for v in self.vars.values() if isinstance(v, _UnitReal) and v.unit})
        if used:
            units = Element("UnitDefinitions")
            for name in used:
                unit = SubElement(units, "Unit", name=name)
                SubElement(unit, "BaseUnit", {k: str(e) for k, e in UNITS[name].items()})
            cosim = root.find("CoSimulation")
            root.insert(list(root).index(cosim) + 1, units)

        index = {v.value_reference: i + 1 for i, v in enumerate(self.vars.values())}
        inputs = [index[v.value_reference] for v in self.vars.values() if v.causality == Fmi2Causality.input]
        deps = " ".join(map(str, inputs)) if self.CORE.FEEDTHROUGH else ""
        structure = root.find("ModelStructure")
        for child in list(structure):
            structure.remove(child)
        outputs = [index[v.value_reference] for v in self.vars.values() if v.causality == Fmi2Causality.output]
        if outputs:
            out_node = SubElement(structure, "Outputs")
            init_node = Element("InitialUnknowns")
            for i in outputs:
                attrs = {"index": str(i), "dependencies": deps}
                if deps:
                    attrs["dependenciesKind"] = " ".join("dependent" for _ in inputs)
                SubElement(out_node, "Unknown", attrs)
                # at initialization no output of ours depends on an input
                SubElement(init_node, "Unknown", {"index": str(i), "dependencies": ""})
            structure.append(init_node)
        return root
