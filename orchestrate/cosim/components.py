"""Component backends behind one protocol: an FMU through raw ctypes, or this project's core in-process.

A backend is created from the component's :class:`Interface` (read once from its modelDescription.xml),
then goes through the FMI phases (instantiate, set parameters, initialize, terminate, free). ``bind``
joins it to the exchange: afterwards it exposes the hot-loop calls of :class:`Component`, one Python
call per component and phase of a step, each reading its inputs from and writing its outputs to the one
shared exchange row ``cur``.
"""
from __future__ import annotations

import ctypes
import keyword
import logging
import operator
import struct
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from fmus.registry import core_class
from orchestrate.cosim.files import extract_fmu

if TYPE_CHECKING:
    from fmpy.model_description import ScalarVariable

__all__ = ["Binding", "Component", "CoreComponent", "FmiLogger", "FmuComponent", "Interface", "Route",
           "make_component", "read_interface"]

log = logging.getLogger("orchestrate")

#: (input index in ``Binding.inputs``, column of ``cur`` it is read from, factor, offset)
Route = tuple[int, int, float, float]


@dataclass(frozen=True, eq=False)
class Interface:
    """What the master needs of an FMU's model description."""

    path: Path
    model_name: str
    guid: str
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
    """A component backend. The nine callables exist once :meth:`bind` has run."""

    name: str
    #: set after an fmi2Fatal status: the FMI standard allows no further call on the instance
    fatal: bool
    #: gather the routed inputs (Jacobi: every input from the last exchange, before anything steps)
    load: Callable[[], None]
    #: read the outputs into the exchange row
    pull: Callable[[], None]
    #: gather and set the inputs
    load_push: Callable[[], None]
    #: gather and set the inputs, then read the outputs at the same instant (no step)
    sample: Callable[[], None]
    #: step from t by h, then read the outputs
    step_pull: Callable[[float], None]
    #: set the gathered inputs, step from t by h, read the outputs
    push_step_pull: Callable[[float], None]
    #: gather and set the inputs, step from t by h, read the outputs
    exchange: Callable[[float], None]
    #: step from t by h (multi-rate: the outputs are read when the step ends, by ``pull``)
    step: Callable[[float], None]
    #: set the gathered inputs, step from t by h
    push_step: Callable[[float], None]

    def instantiate(self) -> None: ...

    def set_parameters(self, values: Mapping[str, object]) -> None: ...

    def initialize(self, t0: float, t_end: float) -> None: ...

    def bind(self, binding: Binding, cur: ctypes.Array, h: float) -> None: ...

    def terminate(self) -> None: ...

    def free(self) -> None: ...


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


class FmuComponent:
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

    def bind(self, binding: Binding, cur: ctypes.Array, h: float) -> None:
        """Preallocate the exchange and build the hot-loop calls.

        Outputs are read by one fmi2GetReal straight into ``cur[offset:offset + len(outputs)]``; inputs
        are gathered from ``cur`` along the routes into one preallocated array and sent with one
        fmi2SetReal. The FMI functions are called through their raw ctypes pointers (fmpy's wrappers
        rebuild arguments and look up loggers on every call), as ``PYFUNCTYPE``: the GIL stays held,
        since the master is single-threaded and a Python FMU would take it back at once (≈ 0.1 µs a call
        saved). The status is checked here and a failure raises fmpy's FMICallException naming the
        function, as fmpy's wrappers would.
        """
        from fmpy.fmi1 import FMICallException
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference

        variables = self.interface.variables
        n_in, n_out = len(binding.inputs), len(binding.outputs)
        in_vr = (fmi2ValueReference * n_in)(*[variables[n].valueReference for n in binding.inputs])
        ib = (fmi2Real * n_in)()
        out_vr = (fmi2ValueReference * n_out)(*[variables[n].valueReference for n in binding.outputs])
        ob = (fmi2Real * n_out).from_buffer(cur, binding.offset * ctypes.sizeof(fmi2Real))
        real_io = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(fmi2ValueReference),
                                   ctypes.c_size_t, ctypes.POINTER(fmi2Real))
        step_t = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
        dll = self.slave.dll
        set_real, get_real = real_io(("fmi2SetReal", dll)), real_io(("fmi2GetReal", dll))
        do_step = step_t(("fmi2DoStep", dll))
        comp = ctypes.c_void_p(self.slave.component)
        load = _fmu_loader(ib, binding.routes, cur)

        def pull():
            if n_out:
                st = get_real(comp, out_vr, n_out, ob)
                if st > 1:
                    raise FMICallException("fmi2GetReal", st)

        def load_push():
            load()
            if n_in:
                st = set_real(comp, in_vr, n_in, ib)
                if st > 1:
                    raise FMICallException("fmi2SetReal", st)

        def step_pull(t):
            st = do_step(comp, t, h, 1)
            if st > 1:
                raise FMICallException("fmi2DoStep", st)
            if n_out:
                st = get_real(comp, out_vr, n_out, ob)
                if st > 1:
                    raise FMICallException("fmi2GetReal", st)

        def push_step_pull(t):
            if n_in:
                st = set_real(comp, in_vr, n_in, ib)
                if st > 1:
                    raise FMICallException("fmi2SetReal", st)
            st = do_step(comp, t, h, 1)
            if st > 1:
                raise FMICallException("fmi2DoStep", st)
            if n_out:
                st = get_real(comp, out_vr, n_out, ob)
                if st > 1:
                    raise FMICallException("fmi2GetReal", st)

        def exchange(t):
            load()
            push_step_pull(t)

        def step(t):
            st = do_step(comp, t, h, 1)
            if st > 1:
                raise FMICallException("fmi2DoStep", st)

        def push_step(t):
            if n_in:
                st = set_real(comp, in_vr, n_in, ib)
                if st > 1:
                    raise FMICallException("fmi2SetReal", st)
            step(t)

        def sample():
            load_push()
            pull()

        self.load, self.pull, self.load_push, self.sample = load, pull, load_push, sample
        self.step_pull, self.push_step_pull, self.exchange = step_pull, push_step_pull, exchange
        self.step, self.push_step = step, push_step

    # After fmi2Fatal the FMI standard allows no further call on the instance; pythonfmu's binary
    # crashes (intermittently) on fmi2Terminate after a fatal exitInitializationMode. Leak it instead.
    def terminate(self) -> None:
        if self.slave is not None and not self.fatal:
            self.slave.terminate()

    def free(self) -> None:
        if self.slave is not None and not self.fatal:
            self.slave.freeInstance()
        self.slave = None


def _fmu_loader(ib: ctypes.Array, routes: tuple[Route, ...], cur: ctypes.Array) -> Callable[[], None]:
    """``load()`` copying the routed values ``cur[j] * factor + offset`` into the input array ``ib``."""
    plain = [(i, j) for i, j, f, o in routes if f == 1.0 and o == 0.0]
    lin = [(i, j, f, o) for i, j, f, o in routes if not (f == 1.0 and o == 0.0)]
    if not routes:
        def load():
            pass
    elif not lin and len(plain) >= 2 and [i for i, _ in plain] == list(range(len(ib))):
        gather = operator.itemgetter(*[j for _, j in plain])

        def load():
            ib[:] = gather(cur)
    else:
        def load():
            for i, j in plain:
                ib[i] = cur[j]
            for i, j, f, o in lin:
                ib[i] = cur[j] * f + o
    return load


class CoreComponent:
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

    def bind(self, binding: Binding, cur: ctypes.Array, h: float) -> None:
        """The same calls as :meth:`FmuComponent.bind`; inputs are set on the core's attributes directly.

        The calls are generated as straight-line code (one attribute store per routed input, one C-level
        gather and pack of all outputs): in-process, the exchange itself is most of what a step costs
        besides the cores' arithmetic.
        """
        core = self.core
        out_names = binding.outputs
        n_out = len(out_names)
        env = {"core": core, "cur": cur, "core_step": core.step, "core_outputs": core.outputs, "h": h,
               "setattr": setattr}
        load = []
        for n, (i, j, f, o) in enumerate(binding.routes):
            value = f"cur[{int(j)}]" if (f == 1.0 and o == 0.0) else f"cur[{int(j)}] * f{n} + o{n}"
            name = binding.inputs[i]
            env[f"f{n}"], env[f"o{n}"], env[f"name{n}"] = f, o, name
            load.append(f"core.{name} = {value}" if name.isidentifier() and not keyword.iskeyword(name)
                        else f"setattr(core, name{n}, {value})")
        # struct.pack_into converts like c_double does, at half the cost of a ctypes slice assignment
        env["pack"] = struct.Struct(f"{n_out}d").pack_into
        env["at"] = binding.offset * ctypes.sizeof(ctypes.c_double)
        if n_out > 1:
            env["outputs"] = operator.attrgetter(*out_names)
            pull = ["pack(cur, at, *outputs(core))"]
        elif n_out == 1:
            env["out0"] = out_names[0]
            pull = ["pack(cur, at, getattr(core, out0))"]
        else:
            pull = []
        # sample: the outputs are recomputed but not kept as the step's sample (in-process, ``step``
        # samples every time; see fmus.common.contract)
        src = {"load": ([], load), "pull": ([], pull), "step_pull": (["t"], ["core_step(t, h)"] + pull),
               "exchange": (["t"], load + ["core_step(t, h)"] + pull), "step": (["t"], ["core_step(t, h)"]),
               "sample": ([], load + ["core_outputs()"] + pull)}
        fns = {}
        for fname, (args, body) in src.items():
            code = f"def {fname}({', '.join(args)}):\n" + "".join(f"    {line}\n" for line in body or ["pass"])
            exec(compile(code, f"<core exchange {self.name}.{fname}>", "exec"), env)  # noqa: S102 - own code
            fns[fname] = env[fname]
        # in-process, setting an input is the load itself
        self.load, self.pull, self.load_push, self.sample = fns["load"], fns["pull"], fns["load"], fns["sample"]
        self.step_pull, self.push_step_pull, self.exchange = fns["step_pull"], fns["step_pull"], fns["exchange"]
        self.step, self.push_step = fns["step"], fns["step"]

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
