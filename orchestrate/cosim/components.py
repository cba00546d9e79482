"""Component backends behind one protocol: an FMU through raw ctypes, or this project's core in-process.

A backend is created from the component's :class:`Interface` (read once from its modelDescription.xml;
for the core backend taken from the core's Block class, :func:`block_interface`), then goes through the
FMI phases (instantiate, set parameters, initialize, terminate, free). ``bind`` joins it to the one
shared exchange row ``cur`` and gives it the three verbs of a step: ``set_inputs()`` (the routed values
of ``cur`` into the component), ``do_step(t, h)``, ``get_outputs()`` (the outputs into ``cur``). Both
backends build them in the same :meth:`_Backend.bind`; the FMU's FMI calls are checked in one place,
:func:`checked`.
"""
from __future__ import annotations

import ctypes
import logging
import operator
import struct
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from fmus.common.contract import port_writer
from fmus.registry import core_class
from orchestrate.cosim.files import extract_fmu

if TYPE_CHECKING:
    from fmpy.model_description import ScalarVariable

__all__ = ["Binding", "Component", "call_error", "converts", "CoreComponent", "FmiLogger", "FmuComponent", "Interface", "Route",
           "block_interface", "checked", "make_component", "read_interface", "routed"]

log = logging.getLogger("orchestrate")

#: (input index in ``Binding.inputs``, column of ``cur`` it is read from, factor, offset)
Route = tuple[int, int, float, float]


@dataclass(frozen=True, eq=False)
class Interface:
    """What the master needs of an FMU's model description."""

    #: the FMU file; None for an interface taken from the core's Block class (:func:`block_interface`)
    path: Path | None
    model_name: str
    guid: str | None
    #: the co-simulation model identifier; None for an FMU without co-simulation
    model_identifier: str | None
    variables: Mapping[str, ScalarVariable]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    #: the inputs some output depends on at the same instant (feed-through)
    input_deps: frozenset[str]

    def var(self, name: str) -> ScalarVariable | None:
        return self.variables.get(name)


def read_interface(path: Path) -> Interface:
    from fmpy import read_model_description

    md = read_model_description(str(path))
    inputs = tuple(v.name for v in md.modelVariables if v.causality == "input")
    deps: set[str] = set()
    for unknown in md.outputs:
        if unknown.dependencies is None:  # FMI 2.0: absent = depends on all inputs
            deps.update(inputs)
        else:
            deps.update(d.name for d in unknown.dependencies if d.causality == "input")
    return Interface(path=path, model_name=md.modelName, guid=md.guid,
                     model_identifier=md.coSimulation.modelIdentifier if md.coSimulation else None,
                     variables={v.name: v for v in md.modelVariables}, inputs=inputs,
                     outputs=tuple(v.name for v in md.modelVariables if v.causality == "output"),
                     input_deps=frozenset(deps))


def block_interface(model_name: str) -> Interface:
    """The interface of this project's FMU ``model_name`` (a name of :data:`fmus.registry.FMUS`) from its
    core's Block class, without the FMU: the variables its model description declares, in its order
    (parameters, inputs, outputs: the value references 0, 1, ...), in fmpy's form (attributes as the
    XML's text); every output depends on every input if the block is ``FEEDTHROUGH``. ``KeyError`` for a
    model that is not one of ours."""
    from fmpy.model_description import ModelVariable

    cls = core_class(model_name)
    variables: list[ModelVariable] = []

    def add(name: str, fmi_type: str, causality: str, variability: str, initial: str, description: str,
            start: str | None, unit: str = "", lo: str | None = None, hi: str | None = None) -> None:
        variables.append(ModelVariable(name=name, valueReference=len(variables), type=fmi_type,
                                       description=description, causality=causality, variability=variability,
                                       initial=initial, start=start, unit=unit or None, min=lo, max=hi))

    for p in cls.PARAMS:
        kind, variability = p.kind, "tunable" if p.tunable else "fixed"
        description = p.description or p.name
        if kind == "real":
            add(p.name, "Real", "parameter", variability, "exact", description, _real_text(p.default), p.unit,
                _real_text(p.min), _real_text(p.max))
        elif kind == "integer":
            add(p.name, "Integer", "parameter", variability, "exact", description, str(p.default),
                lo=None if p.min is None else str(int(p.min)), hi=None if p.max is None else str(int(p.max)))
        elif kind == "boolean":
            add(p.name, "Boolean", "parameter", variability, "exact", description, str(p.default).lower())
        else:
            if p.choices:
                description = f"{description} ({' | '.join(p.choices)})"
            add(p.name, "String", "parameter", variability, "exact", description, p.default)
    for port in cls.INPUTS:
        add(port.name, "Real", "input", "continuous", "exact", port.description, _real_text(port.start), port.unit)
    for port in cls.OUTPUTS:
        add(port.name, "Real", "output", "continuous", "calculated", port.description, None, port.unit)
    inputs = tuple(port.name for port in cls.INPUTS)
    return Interface(path=None, model_name=model_name, guid=None, model_identifier=model_name,
                     variables={v.name: v for v in variables}, inputs=inputs,
                     outputs=tuple(port.name for port in cls.OUTPUTS),
                     input_deps=frozenset(inputs if cls.FEEDTHROUGH and cls.OUTPUTS else ()))


def _real_text(x: float | None) -> str | None:
    """A Real attribute as the model description writes it: 16 significant digits (pythonfmu's form)."""
    return None if x is None else f"{x:.16g}"


@dataclass(frozen=True)
class Binding:
    """A component's place in the exchange row: its outputs are ``cur[offset:offset + len(outputs)]``;
    input ``inputs[i]`` is ``cur[j] * factor + offset`` for each route ``(i, j, factor, offset)``."""

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    offset: int
    routes: tuple[Route, ...]


@runtime_checkable
class Component(Protocol):
    """A component backend. The three verbs of a step exist once :meth:`bind` has run; the master composes
    them into Gauss–Seidel, Jacobi and multi-rate steps (:mod:`orchestrate.cosim.master`)."""

    name: str
    #: set after an fmi2Fatal status: the FMI standard allows no further call on the instance
    fatal: bool
    #: set the inputs to their routed values in the exchange row, as it is now
    set_inputs: Callable[[], None]
    #: step from t by h (the outputs are not read: ``get_outputs`` reads them)
    do_step: Callable[[float, float], None]
    #: read the outputs into the exchange row
    get_outputs: Callable[[], None]

    def instantiate(self) -> None: ...

    def set_parameters(self, values: Mapping[str, object]) -> None: ...

    def initialize(self, t0: float, t_end: float) -> None: ...

    def bind(self, binding: Binding, cur: ctypes.Array) -> None: ...

    def sample(self) -> None: ...

    def terminate(self) -> None: ...

    def free(self) -> None: ...


def _nothing() -> None:
    """The verb of a component that has no inputs (or no outputs) to exchange."""


def converts(factor: float, offset: float) -> bool:
    """Whether a route computes ``x * factor + offset``; otherwise its value is the source's, bit for bit
    (``-0.0 * 1.0 + 0.0`` would be ``+0.0``). The compiled loop follows the same rule."""
    return not (factor == 1.0 and offset == 0.0)


def routed(routes: tuple[Route, ...], cur: ctypes.Array) -> Callable[[], Sequence[float]]:
    """``values()``: the routed inputs ``cur[j] * factor + offset``, in input order, as they are in ``cur``
    now. They are gathered by one C-level ``itemgetter``; only the routes with a conversion compute one
    (an unconverted value is the source's, bit for bit: ``-0.0 * 1.0 + 0.0`` would be ``+0.0``)."""
    routes = sorted(routes)
    columns = [j for _, j, _, _ in routes]
    if len(columns) == 1:  # itemgetter of one index gives the value, not a sequence of it
        gather = partial(operator.itemgetter(slice(columns[0], columns[0] + 1)), cur)
    else:
        gather = partial(operator.itemgetter(*columns), cur) if columns else tuple
    converted = [(i, f, o) for i, (_, _, f, o) in enumerate(routes) if converts(f, o)]
    if not converted:
        return gather

    def values() -> list[float]:
        out = list(gather())
        for i, f, o in converted:
            out[i] = out[i] * f + o
        return out

    return values


class _Backend:
    """What both backends share: :meth:`bind` builds the three verbs of :class:`Component` from the
    backend's own way of writing inputs, stepping and reading outputs."""

    name: str

    def bind(self, binding: Binding, cur: ctypes.Array) -> None:
        """Join the exchange row ``cur``: afterwards ``set_inputs`` writes the routed values of
        ``binding.inputs`` into the component, ``get_outputs`` writes ``binding.outputs`` into
        ``cur[offset:offset + len(outputs)]``."""
        if sorted(i for i, _, _, _ in binding.routes) != list(range(len(binding.inputs))):
            raise ValueError(f"{self.name}: the binding's routes must give each of its {len(binding.inputs)} "
                             f"inputs once, got {binding.routes}")
        self.set_inputs = self._input_writer(binding.inputs, routed(binding.routes, cur)) \
            if binding.inputs else _nothing
        self.do_step = self._stepper()
        self.get_outputs = self._output_reader(binding.outputs, cur, binding.offset) if binding.outputs else _nothing

    def sample(self) -> None:
        """Set the inputs and read the outputs at the same instant, without a step (the initial exchange,
        the row at the stop time)."""
        self.set_inputs()
        self._outputs_now()
        self.get_outputs()

    def _input_writer(self, names: tuple[str, ...], values: Callable[[], Sequence[float]]) -> Callable[[], None]:
        raise NotImplementedError

    def _stepper(self) -> Callable[[float, float], None]:
        raise NotImplementedError

    def _output_reader(self, names: tuple[str, ...], cur: ctypes.Array, offset: int) -> Callable[[], None]:
        raise NotImplementedError

    def _outputs_now(self) -> None:
        """Make the outputs those of the inputs just set (an FMU does it when its outputs are read)."""


#: fmi2SetReal and fmi2GetReal (instance, value references, their number, values), fmi2DoStep (instance,
#: currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint)
_REAL_IO = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                             ctypes.POINTER(ctypes.c_double))
_STEP = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
#: fmi2Warning: a status above it (fmi2Discard, fmi2Error, fmi2Fatal) is a failed call
FMI2_WARNING = 1


def call_error(component: str, call: str, status: int) -> Exception:
    """The error of a failed FMI call (a status above fmi2Warning), as fmpy raises it: its
    ``FMICallException`` naming ``call`` and the status, with the ``component`` attribute set."""
    from fmpy.fmi1 import FMICallException

    error = FMICallException(call, status)
    error.component = component
    return error


def checked(component: str, call: str, function: Callable[..., int], *args: object) -> Callable[..., None]:
    """``function`` bound to ``args``, its status checked as fmpy checks every call it makes
    (:func:`call_error`). The one place the Python loop's FMI statuses are checked; the compiled loop
    (:mod:`orchestrate.cosim.compiled`) checks them in C and raises :func:`call_error` too."""
    bound = partial(function, *args)

    def checked_call(*more: object) -> None:
        status = bound(*more)
        if status > FMI2_WARNING:
            raise call_error(component, call, status)

    return checked_call


class FmiLogger:
    """FMI logger callback routing messages to Python logging and keeping the last ones per instance."""

    #: the logger fmpy's native proxy calls now (see __init__)
    _proxied: "FmiLogger | None" = None

    def __init__(self, verbose: bool):
        from fmpy.fmi1 import calloc, free
        from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                               fmi2CallbackLoggerTYPE)

        self.verbose = verbose
        self.last: dict[str, deque] = {}
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:  # formats printf-style messages, as fmpy's default callbacks do
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(self.callbacks))
            # fmpy's proxy forwards the messages of every instance in the process that uses a proxied logger
            # (fmpy's default callbacks too) to the logger registered last: that one must outlive this run,
            # or a later plain-fmpy FMU's message calls freed memory
            FmiLogger._proxied = self
        except Exception as e:  # noqa: BLE001 - proxy is optional; raw messages still arrive
            log.debug("FMI logger proxy unavailable: %s", e)

    def _log(self, env, instance, status, category, message) -> None:
        name = instance.decode("utf-8", "replace") if instance else "?"
        text = message.decode("utf-8", "replace") if message else ""
        label = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"][status] if 0 <= status < 6 else "?"
        self.last.setdefault(name, deque(maxlen=20)).append(f"[{label}] {text}")
        level = {0: logging.DEBUG if not self.verbose else logging.INFO, 1: logging.WARNING,
                 2: logging.WARNING}.get(status, logging.ERROR)
        logging.getLogger(f"orchestrate.fmu.{name}").log(level, "%s", text)

    def messages(self, name: str) -> list[str]:
        return list(self.last.get(name, ()))


class FmuComponent(_Backend):
    """The component through its FMU (fmpy loads the binary; the loop calls it through ctypes)."""

    def __init__(self, name: str, interface: Interface, logger: FmiLogger):
        self.name, self.interface, self.logger = name, interface, logger
        self.slave = None
        self.fatal = False

    def instantiate(self) -> None:
        from fmpy.fmi2 import FMU2Slave

        i = self.interface
        self.slave = FMU2Slave(guid=i.guid, unzipDirectory=extract_fmu(i.path),
                               modelIdentifier=i.model_identifier, instanceName=self.name)
        self.slave.instantiate(callbacks=self.logger.callbacks, loggingOn=True)

    def set_parameters(self, values: Mapping[str, object]) -> None:
        s = self.slave
        for name, value in values.items():
            v = self.interface.variables[name]
            vr = [v.valueReference]
            if v.type == "Real":
                s.setReal(vr, [float(value)])
            elif v.type in ("Integer", "Enumeration"):
                s.setInteger(vr, [int(value)])
            elif v.type == "Boolean":
                s.setBoolean(vr, [bool(value)])
            else:
                s.setString(vr, [str(value)])

    def initialize(self, t0: float, t_end: float) -> None:
        self.slave.setupExperiment(startTime=t0, stopTime=t_end)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()

    # The FMI functions are called through their raw ctypes pointers (fmpy's wrappers rebuild arguments
    # and look up loggers on every call), as ``PYFUNCTYPE``: the GIL stays held, since the master is
    # single-threaded and a Python FMU would take it back at once (≈ 0.1 µs a call saved). Each is bound
    # to its preallocated arguments once, here, and checked by :func:`checked`.
    def _input_writer(self, names: tuple[str, ...], values: Callable[[], Sequence[float]]) -> Callable[[], None]:
        """The routed values copied into one preallocated array, sent with one fmi2SetReal."""
        vrs, buffer = self._refs(names), (ctypes.c_double * len(names))()
        send = checked(self.name, "fmi2SetReal", _REAL_IO(("fmi2SetReal", self.slave.dll)), self._instance(),
                       vrs, len(names), buffer)

        def set_inputs() -> None:
            buffer[:] = values()
            send()

        return set_inputs

    def _stepper(self) -> Callable[[float, float], None]:
        # noSetFMUStatePriorToCurrentPoint = fmi2True as the prototype's default, so that the checked call
        # takes (t, h) as the master gives them
        step = _STEP(("fmi2DoStep", self.slave.dll), ((1, "c"), (1, "t"), (1, "h"), (1, "no_set_prior", 1)))
        return checked(self.name, "fmi2DoStep", step, self._instance())

    def _output_reader(self, names: tuple[str, ...], cur: ctypes.Array, offset: int) -> Callable[[], None]:
        """One fmi2GetReal straight into the outputs' span of the exchange row."""
        span = (ctypes.c_double * len(names)).from_buffer(cur, offset * ctypes.sizeof(ctypes.c_double))
        return checked(self.name, "fmi2GetReal", _REAL_IO(("fmi2GetReal", self.slave.dll)), self._instance(),
                       self._refs(names), len(names), span)

    def _refs(self, names: tuple[str, ...]) -> ctypes.Array:
        return (ctypes.c_uint * len(names))(*[self.interface.variables[n].valueReference for n in names])

    def _instance(self) -> ctypes.c_void_p:
        return ctypes.c_void_p(self.slave.component)

    # After fmi2Fatal the FMI standard allows no further call on the instance; pythonfmu's binary
    # crashes (intermittently) on fmi2Terminate after a fatal exitInitializationMode. Leak it instead.
    def terminate(self) -> None:
        if self.slave is not None and not self.fatal:
            self.slave.terminate()

    def free(self) -> None:
        if self.slave is not None and not self.fatal:
            self.slave.freeInstance()
        self.slave = None


class CoreComponent(_Backend):
    """The same component in-process: the core object its FMU wraps, without FMI."""

    def __init__(self, name: str, interface: Interface):
        self.name, self.interface = name, interface
        self.cls = core_class(interface.model_name)
        self.params: dict = {}
        self.core = None
        self.fatal = False

    def instantiate(self) -> None:
        pass

    def set_parameters(self, values: Mapping[str, object]) -> None:
        self.params.update(values)

    def initialize(self, t0: float, t_end: float) -> None:
        self.core = self.cls(**self.params)
        self.core.initialize(t0)
        # the outputs at t0 from the inputs as they are, as the FMU gives them after initialization
        self.core.outputs()

    # In-process a step costs the cores' arithmetic and little else: the verbs below store and read the
    # cores' port attributes, the outputs packed into the row by one C call.
    def _input_writer(self, names: tuple[str, ...], values: Callable[[], Sequence[float]]) -> Callable[[], None]:
        """``set_inputs()``: ``core.a, core.b, … = values()``, generated as straight-line stores
        (:func:`fmus.common.contract.port_writer`): the bench loop sets 20 inputs a step, and ``setattr``
        stores cost 18 % of the core backend's step (docs/decisions.md)."""
        try:
            return port_writer(names, self.core, values)
        except ValueError as e:
            raise ValueError(f"{self.name}: {e}") from None

    def _stepper(self) -> Callable[[float, float], None]:
        return self.core.step

    def _output_reader(self, names: tuple[str, ...], cur: ctypes.Array, offset: int) -> Callable[[], None]:
        # struct.pack_into converts like c_double does, at half the cost of a ctypes slice assignment
        core, pack, at = self.core, struct.Struct(f"{len(names)}d").pack_into, offset * ctypes.sizeof(ctypes.c_double)
        if len(names) == 1:
            read_one = operator.attrgetter(names[0])
            return lambda: pack(cur, at, read_one(core))
        read = operator.attrgetter(*names)
        return lambda: pack(cur, at, *read(core))

    def _outputs_now(self) -> None:
        # recomputed, not kept as the step's sample: in-process, ``step`` samples every time (fmus.common.contract)
        self.core.outputs()

    def terminate(self) -> None:
        pass

    def free(self) -> None:
        self.core = None


def make_component(name: str, interface: Interface, backend: str, logger: FmiLogger) -> Component:
    """The backend ``backend`` ('fmu' or 'core') of component ``name``."""
    if backend == "core":
        return CoreComponent(name, interface)
    if backend == "fmu":
        return FmuComponent(name, interface, logger)
    raise ValueError(f"backend = {backend!r}: allowed 'fmu' or 'core'")
