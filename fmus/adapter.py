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

Call sequence. The adapter keeps the FMI 2.0 co-simulation state (instantiated → initialization mode →
stepping → terminated, plus *failed* after a step raised) and refuses what the standard forbids, with a
message through the FMI logger. pythonfmu 0.7.0 offers only two non-OK statuses: a Python exception in
any call becomes ``fmi2Fatal`` (its own log line ``Fatal py exception encountered: [<call>] ...``
follows ours), and ``do_step`` returning False becomes ``fmi2Discard``. So:

* refused parameter (out of range, NaN/inf, wrong kind, inconsistent with another one) →
  ``fmi2ExitInitializationMode`` returns fmi2Fatal after logging ``<instance>: parameter '<name>' =
  <value> is invalid: allowed <range>`` (status fmi2Error, category ``logStatusError``); a tunable
  parameter set during the run is checked the same way by the ``fmi2Set*`` call, which returns
  fmi2Fatal and keeps the old value; a fixed one set after initialization is refused likewise;
* a step that cannot be taken (doStep before initialization or after terminate, a communication point
  other than the previous one plus its step, a step size that is not finite and > 0, a non-finite input,
  an instance that failed earlier) → ``fmi2DoStep`` returns fmi2Discard after an fmi2Error message, and
  the internal state is left exactly as it was (the step is not taken);
* an exception inside the core's ``step`` → fmi2Discard with the exception's text; the instance is then
  *failed* and refuses further steps until ``fmi2SetFMUstate`` or ``fmi2Reset``;
* any other call out of sequence (``fmi2Set*`` after terminate, a second exitInitializationMode) →
  fmi2Fatal after a message naming the call and the state; the instance stays usable by fmi2Reset.
  ``fmi2Get*`` after terminate is allowed, as FMI 2.0 allows it (final values).

pythonfmu 0.7.0 forwards messages only while logging is on (``loggingOn = fmi2True`` at fmi2Instantiate,
or ``fmi2SetDebugLogging(fmi2True)`` later): otherwise the host sees the status alone. After a refusal
that returned fmi2Fatal the instance still answers (fmi2Reset, or a corrected value and a second
exitInitializationMode), although FMI 2.0 only allows fmi2FreeInstance then. See ``docs/errors.md``.

State. ``fmi2GetFMUstate``/``fmi2SetFMUstate`` save and restore the complete internal state (the core's
``get_state``: every attribute, random generators and nested law/filter objects included; the
parameter values; the call-sequence state and the expected next communication point), so a rerun from a
restored state is bit-identical. Serialized states are a versioned header naming the model plus a
pickle, read back by an unpickler that only accepts classes from this package and a few standard ones.
``fmi2Reset`` is pythonfmu's: it creates a fresh Python instance (parameters back to their defaults).
"""
from __future__ import annotations

import copy
import ctypes
import io
import math
import operator
import pickle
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


#: distinct get/set requests (value-reference lists) remembered per instance; a host cycling through
#: more still works, resolving the rest each call
_CACHED_REQUESTS = 64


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


#: call-sequence states of an instance (FMI 2.0 co-simulation, as far as the adapter must tell them apart)
INSTANTIATED = "instantiated"
INIT_MODE = "initialization mode"
STEPPING = "stepping"
TERMINATED = "terminated"
FAILED = "failed"
_INITIALIZED = (STEPPING, TERMINATED, FAILED)

#: header of a serialized FMU state; the model name and a newline follow, then the pickle
STATE_MAGIC = b"SARC-FMU-STATE/1\n"
#: what a serialized state may refer to besides this package's own classes
_STATE_GLOBALS = frozenset({
    ("random", "Random"), ("types", "SimpleNamespace"), ("collections", "OrderedDict"),
    ("collections", "deque"), ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "complex"),
    ("builtins", "range"), ("builtins", "slice"), ("builtins", "bytearray"), ("builtins", "object"),
    ("copyreg", "_reconstructor"),
})


_KINDS = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}


class CallSequenceError(RuntimeError):
    """An FMI function was called in a state where FMI 2.0 does not allow it."""


#: Py_IncRef of the C API: a reference that only pythonfmu's own later Py_DECREF gives back.
_incref = ctypes.pythonapi.Py_IncRef
_incref.argtypes, _incref.restype = [ctypes.py_object], None


def _restore_references(slave: "BlockSlave") -> None:
    """Give back the references pythonfmu 0.7.0 takes from a slave that raised.

    After a Python exception in any call, its ``handle_py_exception`` runs ``cleanPyObject()``, which
    Py_DECREFs the Python instance, its class and its log queue once each and keeps using the pointers.
    One Py_IncRef of each, at the C level, makes the count right again: the instance is freed by its
    fmi2FreeInstance as it should be. The compensation must not be a Python container of the objects: a
    list "owning" references that pythonfmu has already released releases them a second time when it is
    freed -- at interpreter exit, when the adapter's module namespace is cleared -- which freed the class
    and the instance while still in use (heap corruption at exit, ``corrupted double-linked list``).
    """
    for obj in (slave, type(slave), slave.log_queue):
        _incref(obj)


#: Py_DecRef of the C API: returns a reference that pythonfmu took and never gives back.
_decref = ctypes.pythonapi.Py_DecRef
_decref.argtypes, _decref.restype = [ctypes.py_object], None


def _release_drained(handed: list, queue: list) -> None:
    """Return the references pythonfmu 0.7.0 keeps from every log message it forwarded.

    Its ``clearLogBuffer`` (after every call) takes the ``msg``, ``category`` and ``status`` attributes of
    each queued message with PyObject_GetAttr, a new reference each, never released: every message text
    stayed in memory for good (about 190 B per refused call). It then removes the messages it read from
    the front of the queue, and nothing else removes any, so the messages ``handed`` to the queue that are
    no longer in it are exactly those it read, once each.
    """
    drained = len(handed) - len(queue)
    if drained > 0:
        for msg in handed[:drained]:
            for value in (msg.msg, msg.category, msg.status):
                _decref(value)
        del handed[:drained]


def _reported(err: BaseException) -> bool:
    return getattr(err, "_sarc_reported", False)


def _guarded(call: str):
    """Any unexpected exception in an FMI entry point is logged and balanced like a deliberate refusal."""
    def wrap(fn):
        def entry(self, *args):
            try:
                return fn(self, *args)
            except Exception as err:  # noqa: BLE001 - reported to the host, then raised as pythonfmu wants
                if _reported(err):
                    raise
                self._refuse(RuntimeError(f"{call} failed: {type(err).__name__}: {err}"))
        entry.__name__, entry.__doc__ = fn.__name__, fn.__doc__
        return entry
    return wrap


class _StateUnpickler(pickle.Unpickler):
    # a state comes from a host; it must not be able to name arbitrary callables
    def find_class(self, module, name):
        if module == "fmus" or module.startswith("fmus.") or (module, name) in _STATE_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"serialized FMU state refers to {module}.{name}, which no state of "
                                     "this FMU contains")


def _tuple_getter(names: tuple[str, ...]):
    """obj -> tuple of the named attributes, in one C call (outputs are checked after every step)."""
    if not names:
        return lambda obj: ()
    if len(names) == 1:
        name = names[0]
        return lambda obj: (getattr(obj, name),)
    return operator.attrgetter(*names)


class BlockSlave(Fmi2Slave):
    """Generic FMI adapter for one core block; subclasses set ``CORE`` (and may add a description)."""

    CORE: ClassVar[type[Block]]
    author = "SARC-FMI project"
    license = "MIT"
    version = __version__
    default_experiment = DefaultExperiment(start_time=0.0, step_size=0.0004)
    log_categories = {
        "logStatusWarning": "Messages with fmi2Warning status (e.g. advisory design checks).",
        "logStatusError": "Messages with fmi2Error status (refused parameters, inputs or calls).",
        "logStatusFatal": "Messages with fmi2Fatal status.",
        "logAll": "All messages, including informational ones.",
    }

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        # pythonfmu 0.7.0's fmi2Instantiate (findClass) re-executes the FMU script in its module's
        # __dict__, with a fresh dict as locals, and then Py_DECREFs that module dict, a borrowed
        # reference: the dict is freed while the module still uses it and the next instantiation in the
        # process crashes (upstream issue #228). Each such execution of the script's class statement
        # lands here first; one Py_IncRef balances that Py_DECREF (the plain import of the script, whose
        # locals are its globals, is not followed by one).
        module = sys.modules.get(cls.__module__)
        frame = sys._getframe(1)  # through the metaclass (ABCMeta.__new__) up to the script's own code
        while frame is not None and frame.f_code.co_name != "<module>":
            frame = frame.f_back
        if (module is not None and frame is not None and frame.f_globals is module.__dict__
                and frame.f_locals is not frame.f_globals):
            _incref(module.__dict__)

    def __init__(self, **kwargs):
        #: messages put on pythonfmu's log queue and not yet settled (see _release_drained)
        self._handed: list = []
        super().__init__(**kwargs)
        core = self.CORE
        self.description = (core.__doc__ or core.__name__).strip().splitlines()[0]
        self._params = {p.name: p.default for p in core.PARAMS}
        self.core = core()
        self._advised = False
        self._phase = INSTANTIATED
        self._t0 = 0.0
        #: the communication point the next doStep must start at
        self._t_next = 0.0
        #: why the instance is FAILED (repeated on every refused doStep)
        self._failure = ""
        self._in_names = tuple(p.name for p in core.INPUTS)
        self._out_names = tuple(p.name for p in core.OUTPUTS)
        self._inputs_of = _tuple_getter(self._in_names)
        self._get_cache: dict = {}
        #: see do_step: False whenever the next step must run every check
        self._steady = False
        self._set_cache: dict = {}
        self._outputs_of = _tuple_getter(self._out_names)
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
        ports = set(self._in_names + self._out_names)
        self._port_names = {vr: v.name for vr, v in self.vars.items() if v.name in ports}
        self._port_names_in = {vr: n for vr, n in self._port_names.items() if n in self._in_names}

    # -- variable plumbing ---------------------------------------------------------------------------
    def _attr_getter(self, name):
        return lambda: getattr(self.core, name)

    def _attr_setter(self, name):
        return lambda v: setattr(self.core, name, v)

    def _param_variable(self, p: Param):
        params = self._params
        get = lambda: params[p.name]  # noqa: E731

        def put(value, p=p):
            phase = self._phase
            if phase is INSTANTIATED or phase is INIT_MODE:
                params[p.name] = value  # checked with all the others at exitInitializationMode
            elif not p.tunable:
                self._refuse(ParameterError(p.name, value, "no change after initialization (fixed parameter: set it before fmi2ExitInitializationMode)"))
            else:
                self._retune(p, value)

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

    def _retune(self, p: Param, value) -> None:
        """A tunable parameter set during the run: the same checks as at initialization, then applied."""
        new = dict(self._params)
        new[p.name] = value
        try:
            checked = self.CORE(**new)
        except ParameterError as err:
            self._refuse(err)
        value = getattr(checked.cfg, p.name.replace(".", "__"))
        self.core.retune(p.name, value)
        self._params[p.name] = value

    def _refuse(self, err: Exception):
        """Log ``err`` through the FMI logger, then raise it (pythonfmu returns fmi2Fatal)."""
        self.log(f"{self.instance_name}: {err}", Fmi2Status.error, "logStatusError")
        _restore_references(self)
        err._sarc_reported = True
        raise err

    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None, debug=None):
        queue = self.log_queue
        _release_drained(self._handed, queue)
        super().log(msg, status, category, debug)
        self._handed.append(queue[-1])

    def __del__(self):
        # the messages of the last call before fmi2FreeInstance were drained by its cleanPyObject
        _release_drained(self._handed, self.log_queue)

    def _discard(self, t: float, why: str) -> bool:
        self.log(f"{self.instance_name}: doStep at t = {t!r} s refused: {why}", Fmi2Status.error,
                 "logStatusError")
        return False

    # -- FMI calls -----------------------------------------------------------------------------------
    # The hot path of a co-simulation: the same fmi2GetReal/fmi2SetReal request (the same value
    # references, in the same order) every step. pythonfmu's own get_real/set_real look every variable
    # up, test isinstance(var, Real) (for our _UnitReal subclass an ABCMeta check, ~0.2 µs) and call a
    # getter lambda per variable. Here a request made only of ports is resolved once to a C-level
    # attrgetter (get) or one dict update (set) on the core and cached by its value references; anything
    # else (parameters, unknown references) goes through the checked generic path below.
    def _port_request(self, key: tuple, setting: bool):
        names = self._port_names_in if setting else self._port_names
        try:
            fields = tuple(names[vr] for vr in key)
        except (KeyError, TypeError):
            return None
        if setting:
            cls = type(self.core)
            if any(hasattr(getattr(cls, n, None), "__set__") for n in fields):  # a property: go through it
                def put(core, values):
                    for name, value in zip(fields, values):
                        setattr(core, name, value)
                return put
            return lambda core, values: core.__dict__.update(zip(fields, values))
        if len(fields) == 1:
            name = fields[0]
            return lambda core: [getattr(core, name)]
        getter = operator.attrgetter(*fields)
        return lambda core: list(getter(core))

    def get_real(self, vrs):
        key = tuple(vrs)
        fast = self._get_cache.get(key, False)
        if fast is False:
            fast = self._port_request(key, False) if key else None
            if len(self._get_cache) < _CACHED_REQUESTS:
                self._get_cache[key] = fast
        if fast is not None:
            return fast(self.core)
        return self._get(Fmi2Slave.get_real, "fmi2GetReal", "Real", vrs)

    def set_real(self, vrs, values):
        key = tuple(vrs)
        put = self._set_cache.get(key, False)
        if put is False:
            put = self._port_request(key, True) if key else None
            if len(self._set_cache) < _CACHED_REQUESTS:
                self._set_cache[key] = put
        if put is not None and self._phase is not TERMINATED:
            put(self.core, values)
            if not math.isfinite(sum(values)):
                self._steady = False
            return
        self._steady = False
        self._set(Fmi2Slave.set_real, "fmi2SetReal", "Real", vrs, values)

    def _sequence_error(self, call: str, allowed: str):
        self._refuse(CallSequenceError(f"{call} is not allowed in state '{self._phase}'; {allowed}"))

    def _bad_reference(self, call: str, vrs, kind: str, setting: bool):
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None:
                self._refuse(ValueError(f"{call}: no variable with value reference {vr} "
                                      f"(valid: 0..{len(self.vars) - 1})"))
            if not isinstance(var, _KINDS[kind]):
                self._refuse(TypeError(f"{call}: variable '{var.name}' (value reference {vr}) is not of type "
                                       f"{kind}"))
            if setting and var.setter is None:
                self._refuse(TypeError(f"{call}: variable '{var.name}' is an {var.causality.name} and cannot "
                                       "be set"))

    # -- get/set: the base versions, with named refusals instead of bare KeyError/TypeError ------------
    def _set(self, base, call, kind, vrs, values):
        if self._phase is TERMINATED:
            self._sequence_error(call, "after fmi2Terminate only fmi2Get*, fmi2Reset and fmi2FreeInstance are")
        try:
            base(self, vrs, values)
        except Exception as err:  # noqa: BLE001 - see _guarded
            if _reported(err):
                raise
            self._bad_reference(call, vrs, kind, True)
            self._refuse(RuntimeError(f"{call} failed: {type(err).__name__}: {err}"))

    def _get(self, base, call, kind, vrs):
        try:
            return base(self, vrs)
        except Exception as err:  # noqa: BLE001 - see _guarded
            if _reported(err):
                raise
            self._bad_reference(call, vrs, kind, False)
            self._refuse(RuntimeError(f"{call} failed: {type(err).__name__}: {err}"))

    def set_integer(self, vrs, values):
        self._set(Fmi2Slave.set_integer, "fmi2SetInteger", "Integer", vrs, values)

    def set_boolean(self, vrs, values):
        self._set(Fmi2Slave.set_boolean, "fmi2SetBoolean", "Boolean", vrs, values)

    def set_string(self, vrs, values):
        self._set(Fmi2Slave.set_string, "fmi2SetString", "String", vrs, values)

    def get_integer(self, vrs):
        return self._get(Fmi2Slave.get_integer, "fmi2GetInteger", "Integer", vrs)

    def get_boolean(self, vrs):
        return self._get(Fmi2Slave.get_boolean, "fmi2GetBoolean", "Boolean", vrs)

    def get_string(self, vrs):
        return self._get(Fmi2Slave.get_string, "fmi2GetString", "String", vrs)

    # -- FMI calls -----------------------------------------------------------------------------------
    @_guarded("fmi2SetupExperiment")
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._phase is not INSTANTIATED and self._phase is not INIT_MODE:
            self._sequence_error("fmi2SetupExperiment", "it belongs before fmi2EnterInitializationMode")
        if not math.isfinite(start_time):
            self._refuse(ValueError(f"fmi2SetupExperiment: startTime = {start_time!r} s: allowed a finite "
                                    "number"))
        self._t0 = float(start_time)

    @_guarded("fmi2EnterInitializationMode")
    def enter_initialization_mode(self):
        if self._phase is not INSTANTIATED:
            self._sequence_error("fmi2EnterInitializationMode",
                                 "it is allowed once, after fmi2Instantiate or fmi2Reset")
        self._phase = INIT_MODE

    @_guarded("fmi2ExitInitializationMode")
    def exit_initialization_mode(self):
        if self._phase is not INIT_MODE:
            self._sequence_error("fmi2ExitInitializationMode", "it must follow fmi2EnterInitializationMode")
        old = self.core
        try:
            core = self.CORE(**self._params)
        except ParameterError as err:
            self._refuse(err)
        for name in self._in_names:
            setattr(core, name, getattr(old, name))
        try:
            core.initialize(self._t0)
        except ParameterError as err:
            self._refuse(err)
        except Exception as err:  # noqa: BLE001 - reported to the host, never a silent bad instance
            self._refuse(RuntimeError(f"initialization of {type(core).__name__} failed: "
                                      f"{type(err).__name__}: {err}"))
        out = self._outputs_of(core)
        if not math.isfinite(sum(out)):
            bad = next(n for n, v in zip(self._out_names, out) if not math.isfinite(v))
            self._refuse(RuntimeError(f"initialization gave output '{bad}' = {getattr(core, bad)!r}; the "
                                      "parameter values are inconsistent"))
        self.core = core
        self._steady = False
        self._phase = STEPPING
        self._t_next = self._t0
        self.log(f"{self.instance_name}: initialized {type(core).__name__}", Fmi2Status.ok, "logAll")

    def do_step(self, current_time: float, step_size: float) -> bool:
        # 2500 calls a simulated second: while nothing changed since the last fully checked step
        # (``_steady``: stepping, every input set since then finite, first-step advisories logged), only
        # the step size and the communication point are checked before the step, the outputs after it.
        try:
            if self._steady and 0.0 < step_size < math.inf:
                t_next = self._t_next
                # the host's own t0 + k h differs from our t_prev + h by rounding only
                if abs(current_time - t_next) <= 1e-6 * step_size + 1e-12 * abs(t_next):
                    core = self.core
                    core.step(current_time, step_size)
                    if math.isfinite(sum(self._outputs_of(core))):
                        self._t_next = current_time + step_size
                        return True
                    return self._bad_output(current_time)
            return self._checked_step(current_time, step_size)
        except Exception as err:  # noqa: BLE001 - Discard and the reason, never an exception (see _restore_references)
            self._phase = FAILED
            self._steady = False
            self._failure = f"step from t = {current_time!r} s failed: {type(err).__name__}: {err}"
            return self._discard(current_time, self._failure)

    def _checked_step(self, current_time: float, step_size: float) -> bool:
        if self._phase is not STEPPING:
            return self._discard(current_time, {
                INSTANTIATED: "the instance is not initialized (call fmi2EnterInitializationMode and "
                              "fmi2ExitInitializationMode first)",
                INIT_MODE: "the instance is not initialized (fmi2ExitInitializationMode did not succeed)",
                TERMINATED: "the instance is terminated",
                FAILED: f"the instance failed earlier ({self._failure}); restore a state with "
                        "fmi2SetFMUstate or call fmi2Reset",
            }[self._phase])
        if not 0.0 < step_size < math.inf:
            return self._discard(current_time, f"communicationStepSize = {step_size!r} s: allowed a finite "
                                               "number > 0")
        t_next = self._t_next
        if not abs(current_time - t_next) <= 1e-6 * step_size + 1e-12 * abs(t_next):
            return self._discard(current_time, f"the expected communication point is t = {t_next!r} s (the "
                                               "previous one plus its step); this FMU does not skip or repeat "
                                               "time except through fmi2SetFMUstate")
        core = self.core
        ins = self._inputs_of(core)
        if not math.isfinite(sum(ins)):
            bad = next(n for n, v in zip(self._in_names, ins) if not math.isfinite(v))
            return self._discard(current_time, f"input '{bad}' = {getattr(core, bad)!r} is not finite "
                                               "(state unchanged)")
        if not self._advised:
            # design checks that depend on the step (e.g. k_s T/m of the LuGre law) are known only now
            self._advised = True
            for text in getattr(core, "init_warnings", lambda h: [])(step_size):
                self.log(f"{self.instance_name}: {text}", Fmi2Status.warning, "logStatusWarning")
        core.step(current_time, step_size)  # an exception here: FAILED, see do_step
        if not math.isfinite(sum(self._outputs_of(core))):
            return self._bad_output(current_time)
        self._t_next = current_time + step_size
        self._steady = True
        return True

    def _bad_output(self, current_time: float) -> bool:
        core = self.core
        out = self._outputs_of(core)
        bad = next(n for n, v in zip(self._out_names, out) if not math.isfinite(v))
        self._phase = FAILED
        self._steady = False
        self._failure = f"the step from t = {current_time!r} s gave output '{bad}' = {getattr(core, bad)!r}"
        return self._discard(current_time, self._failure)

    def terminate(self):
        self._phase = TERMINATED
        self._steady = False

    # -- FMU state -----------------------------------------------------------------------------------
    @_guarded("fmi2GetFMUstate")
    def _get_fmu_state(self) -> dict:
        return {"model": type(self).__name__, "phase": self._phase, "t0": self._t0, "t_next": self._t_next,
                "failure": self._failure, "params": copy.deepcopy(self._params), "core": self.core.get_state()}

    @_guarded("fmi2SetFMUstate")
    def _set_fmu_state(self, state: dict):
        if isinstance(state, dict) and "invalid" in state:
            self._refuse(ValueError(f"fmi2SetFMUstate: {state['invalid']}"))
        if not isinstance(state, dict) or state.get("model") != type(self).__name__ or "core" not in state:
            found = state.get("model") if isinstance(state, dict) else type(state).__name__
            self._refuse(ValueError(f"fmi2SetFMUstate: not a state of FMU '{type(self).__name__}' "
                                    f"(got {found!r})"))
        phase = state["phase"]
        try:
            core = self.CORE(**state["params"]) if phase in _INITIALIZED else self.CORE()
        except ParameterError as err:
            self._refuse(err)
        core.set_state(state["core"])
        self.core = core
        self._steady = False
        self._params = copy.deepcopy(state["params"])
        self._phase = {p: p for p in (INSTANTIATED, INIT_MODE, STEPPING, TERMINATED, FAILED)}[phase]
        self._t0, self._t_next, self._failure = state["t0"], state["t_next"], state["failure"]

    # pythonfmu calls these two on the class, where an exception cannot be balanced (see _restore_references): they
    # never raise. A state that cannot be written or read becomes a marker that fmi2SetFMUstate refuses,
    # with the reason.
    @classmethod
    def _fmu_state_to_bytes(cls, state: dict) -> bytes:
        head = STATE_MAGIC + cls.__name__.encode() + b"\n"
        try:
            return head + pickle.dumps(state, pickle.HIGHEST_PROTOCOL)
        except Exception as err:  # noqa: BLE001
            return head + b"!" + f"the state could not be serialized: {type(err).__name__}: {err}".encode()

    @classmethod
    def _fmu_state_from_bytes(cls, data: bytes) -> dict:
        if not data.startswith(STATE_MAGIC):
            return {"invalid": f"the {len(data)} bytes given to fmi2DeSerializeFMUstate are not a serialized "
                               f"state of FMU '{cls.__name__}' (bad header)"}
        name, _, body = data[len(STATE_MAGIC):].partition(b"\n")
        if name != cls.__name__.encode():
            return {"invalid": f"the serialized state is one of FMU {name.decode(errors='replace')!r}, not "
                               f"{cls.__name__!r}"}
        if body.startswith(b"!"):
            return {"invalid": body[1:].decode(errors="replace")}
        try:
            return _StateUnpickler(io.BytesIO(body)).load()
        except Exception as err:  # noqa: BLE001
            return {"invalid": f"the serialized state is damaged: {type(err).__name__}: {err}"}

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
