"""``BlockSlave``: the FMI calls of pythonfmu's ``Fmi2Slave`` mapped onto a core block (see :mod:`fmus.fmi`)."""
from __future__ import annotations

import math
import operator
from typing import ClassVar
from xml.etree.ElementTree import Element

from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from fmus import __version__
from fmus.common.contract import HELD, SAMPLED, STALE, Block, Param, ParameterError, check_params, port_writer
from fmus.fmi import fmustate, phases, variables
from fmus.fmi.phases import CallSequenceError, Phase
from fmus.fmi.ports import PortBlock

__all__ = ["BlockSlave"]

#: distinct get/set requests (value-reference lists) remembered per instance; a host cycling through
#: more still works, resolving the rest each call
_CACHED_REQUESTS = 64
#: the phases where the cached fmi2SetReal path may write the core (looked up once per phase change)
_SETTABLE = phases.RULES["fmi2SetReal"].allowed
#: how far (a fraction of the step the clock runs at) a host's time may lie from a point of the FMU's own
#: clock and still be taken as that point. A host that accumulates t += h in floating point drifts by
#: rounding only, far less than this over any run (docs/decisions.md); anything further is a skipped or
#: repeated interval and is refused
_CLOCK_TOLERANCE = 0.01
#: a step size within this many times (|t| + h) of the current one is the same step: a host that passes
#: the difference of two floating-point time points (libcosim: integer nanoseconds converted at both ends)
#: rounds it by up to one ulp of t; a larger change is a new step size
_STEP_ROUNDING = 1e-15


def _reported(err: BaseException) -> bool:
    return getattr(err, "_sarc_reported", False)


def _guarded(call: str):
    """Any unexpected exception in an FMI entry point is logged and balanced like a deliberate refusal."""
    def wrap(fn):
        def entry(self, *args):
            try:
                return fn(self, *args)
            except Exception as err:  # noqa: BLE001 - reported to the host, then raised: the launcher's fmi2Fatal
                if _reported(err):
                    raise
                if isinstance(err, MemoryError):  # its text is usually empty: say what ran out
                    self._refuse(RuntimeError(f"{call} failed: the process ran out of memory (MemoryError"
                                              f"{': ' if str(err) else ''}{err})"))
                self._refuse(RuntimeError(f"{call} failed: {type(err).__name__}: {err}"))
        entry.__name__, entry.__doc__ = fn.__name__, fn.__doc__
        return entry
    return wrap


def _shared(fn):
    """An FMI entry point of a slave that shares its ports with the launcher (see :mod:`fmus.fmi.ports`): the
    inputs the launcher set in the block reach the core first, and the ports are in the block after it.
    (do_step does the same inline.)"""
    def entry(self, *args, **kwargs):
        ports = self._ports
        if ports is None:
            return fn(self, *args, **kwargs)
        if ports.view[ports.pending]:
            self._take_inputs(ports)
        try:
            return fn(self, *args, **kwargs)
        finally:
            self._publish(ports)
    entry.__name__, entry.__doc__ = fn.__name__, fn.__doc__
    return entry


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

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        core = self.CORE
        self.description = (core.__doc__ or core.__name__).strip().splitlines()[0]
        # the FMU's own defaults: the core's, or those of a parameter defaults resource (see fmus.fmi.variables)
        try:
            self._params = check_params(core.PARAMS, variables.read_defaults(self.resources), core.__name__)
            self.core = core(**self._params)
        except variables.DefaultsError as err:
            raise variables.DefaultsError(f"{self.instance_name}: {err}") from None
        except ParameterError as err:
            raise variables.DefaultsError(f"{self.instance_name}: resources/{variables.DEFAULTS_FILE}: {err}") from None
        self._advised = False
        self._enter(Phase.INSTANTIATED)
        #: whether self.core was built from the parameters and initialized (fmi2Terminate may come first)
        self._initialized = False
        self._t0 = 0.0
        # The FMU's own clock: the next communication point is t_base + n h, n steps of the same size h
        # since t_base (t0, or the point where the host changed the step). The cores get this time, not
        # the host's, so hosts that compute their time differently (t0 + k h, integer nanoseconds, t += h)
        # give bit-identical results; the host's point only has to agree with it (_CLOCK_TOLERANCE).
        self._t_base = 0.0
        self._h = math.nan
        self._n = 0
        #: the communication point the next doStep starts at (t_base + n h)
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
            self.register_variable(variables.input_variable(port, self._attr_getter(port.name),
                                                            self._attr_setter(port.name)))
        for port in core.OUTPUTS:
            self.register_variable(variables.output_variable(port, self._attr_getter(port.name)))
        ports = set(self._in_names + self._out_names)
        self._port_names = {vr: v.name for vr, v in self.vars.items() if v.name in ports}
        self._port_names_in = {vr: n for vr, n in self._port_names.items() if n in self._in_names}
        self._output_refs = frozenset(vr for vr, n in self._port_names.items() if n in self._out_names)
        #: the ports shared with the native launcher once it asks (port_block); None: every call is Python's
        self._ports: PortBlock | None = None
        refs = {n: vr for vr, n in self._port_names.items()}
        self._input_refs = tuple(refs[n] for n in self._in_names)
        self._ordered_output_refs = tuple(refs[n] for n in self._out_names)
        self._put_inputs = self._port_request(self._input_refs, True) if self._input_refs else lambda core, v: None

    # -- call sequence ---------------------------------------------------------------------------------
    def _enter(self, phase: Phase) -> None:
        self._phase = phase
        self._settable = phase in _SETTABLE

    def _require(self, call: str) -> None:
        """Refuse ``call`` (fmi2Fatal) unless the call-sequence table allows it in the current phase."""
        why = phases.refusal(call, self._phase)
        if why is not None:
            self._refuse(CallSequenceError(why))

    # -- ports shared with the native launcher (see fmus.fmi.ports) -----------------------------------
    def port_block(self) -> bytearray:
        """The memory the launcher serves fmi2GetReal of ports and fmi2SetReal of inputs from, in C, while
        its flags allow; every FMI entry point (``_shared``) takes the inputs set there first and leaves
        the ports there at its end."""
        self._ports = PortBlock(self._input_refs, self._ordered_output_refs)
        self._publish(self._ports)
        return self._ports.block

    def _publish(self, ports: PortBlock) -> None:
        """The ports as they are now into the block, and whether they are stale and the inputs settable."""
        core = self.core
        ports.publish(self._outputs_of(core), self._inputs_of(core), core.sample == STALE, self._settable)

    def _take_inputs(self, ports: PortBlock) -> None:
        """The inputs the launcher set in the block, into the core (what set_real does with them); the
        caller has seen the pending flag set."""
        core = self.core
        self._put_inputs(core, ports.take())
        core.sample = STALE

    # -- variable plumbing ---------------------------------------------------------------------------
    def _attr_getter(self, name):
        return lambda: getattr(self.core, name)

    def _attr_setter(self, name):
        return lambda v: setattr(self.core, name, v)

    def _param_variable(self, p: Param):
        params = self._params
        get = lambda: params[p.name]  # noqa: E731

        def put(value, p=p):
            if self._phase in phases.PARAMETERS_OPEN:
                params[p.name] = value  # checked with all the others at exitInitializationMode
                self.core.sample = STALE  # the outputs shown in Initialization Mode depend on it
            elif not p.tunable:
                self._refuse(ParameterError(p.name, value, "no change after initialization (fixed parameter: set it before fmi2ExitInitializationMode)"))
            else:
                self._retune(p, value)

        return variables.parameter_variable(p, get, put)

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
        self.core.sample = STALE
        self._params[p.name] = value

    # -- messages and refusals -----------------------------------------------------------------------
    def _refuse(self, err: Exception):
        """Log ``err`` through the FMI logger, then raise it (the launcher returns fmi2Fatal)."""
        self.log(f"{self.instance_name}: {err}", Fmi2Status.error, "logStatusError")
        err._sarc_reported = True
        raise err

    def _discard(self, t: float, why: str) -> bool:
        self.log(f"{self.instance_name}: doStep at t = {t!r} s refused: {why}", Fmi2Status.error,
                 "logStatusError")
        return False

    # -- FMI calls -----------------------------------------------------------------------------------
    # The hot path of a co-simulation: the same fmi2GetReal/fmi2SetReal request (the same value
    # references, in the same order) every step. pythonfmu's own get_real/set_real look every variable
    # up, test isinstance(var, Real) (for our UnitReal subclass an ABCMeta check) and call a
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
            return port_writer(fields)
        if len(fields) == 1:
            name = fields[0]
            return lambda core: [getattr(core, name)]
        getter = operator.attrgetter(*fields)
        return lambda core: list(getter(core))

    @_shared
    def get_real(self, vrs):
        if self.core.sample == STALE:
            self._refresh(vrs)
        key = tuple(vrs)
        fast = self._get_cache.get(key, False)
        if fast is False:
            fast = self._port_request(key, False) if key else None
            if len(self._get_cache) < _CACHED_REQUESTS:
                self._get_cache[key] = fast
        if fast is not None:
            return fast(self.core)
        return self._get(Fmi2Slave.get_real, "fmi2GetReal", "Real", vrs)

    @_shared
    def set_real(self, vrs, values):
        key = tuple(vrs)
        put = self._set_cache.get(key, False)
        if put is False:
            put = self._port_request(key, True) if key else None
            if len(self._set_cache) < _CACHED_REQUESTS:
                self._set_cache[key] = put
        if put is not None and self._settable:
            core = self.core
            put(core, values)
            core.sample = STALE
            if not math.isfinite(sum(values)):
                self._steady = False
            return
        self._steady = False
        self._set(Fmi2Slave.set_real, "fmi2SetReal", "Real", vrs, values)

    def _bad_reference(self, call: str, vrs, kind: str, setting: bool):
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None:
                self._refuse(ValueError(f"{call}: no variable with value reference {vr} "
                                        f"(valid: 0..{len(self.vars) - 1})"))
            if not isinstance(var, variables.KINDS[kind]):
                self._refuse(TypeError(f"{call}: variable '{var.name}' (value reference {vr}) is not of type "
                                       f"{kind}"))
            if setting and var.setter is None:
                self._refuse(TypeError(f"{call}: variable '{var.name}' is an {var.causality.name} and cannot "
                                       "be set"))

    # -- get/set: the base versions, with named refusals instead of bare KeyError/TypeError ------------
    def _set(self, base, call, kind, vrs, values):
        self._require(call)
        try:
            base(self, vrs, values)
        except Exception as err:  # noqa: BLE001 - see _guarded
            if _reported(err):
                raise
            self._bad_reference(call, vrs, kind, True)
            self._refuse(RuntimeError(f"{call} failed: {type(err).__name__}: {err}"))
        self.core.sample = STALE

    # -- outputs at the current instant (see the module docstring of fmus.common.contract) -------------
    def _refresh(self, vrs) -> None:
        """The outputs after an input or parameter was set: in Initialization Mode the values at t0 (what
        fmi2ExitInitializationMode would give now; computed once an output is asked for, so reading back
        a parameter refuses nothing); while stepping, a feed-through core's sample from its state and the
        inputs as set (no state change); otherwise the outputs stay as they are."""
        core = self.core
        phase = self._phase
        if phase is Phase.INIT_MODE:
            if not any(vr in self._output_refs for vr in vrs):
                return
            built = self._built()
            for name in self._out_names:
                setattr(core, name, getattr(built, name))
        elif phase is Phase.STEPPING and self.CORE.FEEDTHROUGH:
            try:
                core.outputs()
            except Exception as err:  # noqa: BLE001 - reported to the host
                self._refuse(RuntimeError(f"fmi2GetReal: the outputs at t = {self._t_next!r} s could not be "
                                          f"computed: {type(err).__name__}: {err}"))
            core.sample = SAMPLED
            return
        core.sample = HELD

    def _built(self) -> Block:
        """A core built from the parameters, with the inputs set so far, initialized at t0 and (feed-through,
        finite inputs) sampled there: what fmi2ExitInitializationMode makes. A refusal raises."""
        old = self.core
        try:
            core = self.CORE(**self._params)
        except ParameterError as err:
            self._refuse(err)
        for name in self._in_names:
            setattr(core, name, getattr(old, name))
        try:
            core.initialize(self._t0)
            # a non-finite input is refused by the first fmi2DoStep, with its name (state unchanged)
            if self.CORE.FEEDTHROUGH and math.isfinite(sum(self._inputs_of(core))):
                core.outputs()
                core.sample = SAMPLED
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
        return core

    def _get(self, base, call, kind, vrs):
        try:
            return base(self, vrs)
        except Exception as err:  # noqa: BLE001 - see _guarded
            if _reported(err):
                raise
            self._bad_reference(call, vrs, kind, False)
            self._refuse(RuntimeError(f"{call} failed: {type(err).__name__}: {err}"))

    @_shared
    def set_integer(self, vrs, values):
        self._set(Fmi2Slave.set_integer, "fmi2SetInteger", "Integer", vrs, values)

    @_shared
    def set_boolean(self, vrs, values):
        self._set(Fmi2Slave.set_boolean, "fmi2SetBoolean", "Boolean", vrs, values)

    @_shared
    def set_string(self, vrs, values):
        self._set(Fmi2Slave.set_string, "fmi2SetString", "String", vrs, values)

    @_shared
    def get_integer(self, vrs):
        return self._get(Fmi2Slave.get_integer, "fmi2GetInteger", "Integer", vrs)

    @_shared
    def get_boolean(self, vrs):
        return self._get(Fmi2Slave.get_boolean, "fmi2GetBoolean", "Boolean", vrs)

    @_shared
    def get_string(self, vrs):
        return self._get(Fmi2Slave.get_string, "fmi2GetString", "String", vrs)

    @_shared
    @_guarded("fmi2SetupExperiment")
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._require("fmi2SetupExperiment")
        if not math.isfinite(start_time):
            self._refuse(ValueError(f"fmi2SetupExperiment: startTime = {start_time!r} s: allowed a finite "
                                    "number"))
        self._t0 = float(start_time)

    @_shared
    @_guarded("fmi2EnterInitializationMode")
    def enter_initialization_mode(self):
        self._require("fmi2EnterInitializationMode")
        self._enter(Phase.INIT_MODE)
        self.core.sample = STALE

    @_shared
    @_guarded("fmi2ExitInitializationMode")
    def exit_initialization_mode(self):
        self._require("fmi2ExitInitializationMode")
        core = self._built()
        self.core = core
        self._initialized = True
        self._steady = False
        self._enter(Phase.STEPPING)
        self._t_base, self._h, self._n, self._t_next = self._t0, math.nan, 0, self._t0
        self.log(f"{self.instance_name}: initialized {type(core).__name__}", Fmi2Status.ok, "logAll")

    def do_step(self, current_time: float, step_size: float) -> bool:
        # 2500 calls a simulated second: while nothing changed since the last fully checked step
        # (``_steady``: stepping, every input set since then finite, first-step advisories logged), only
        # the step size and the communication point are checked before the step, the outputs after it.
        # With ports shared (port_block) the step is the one call a master's communication step makes
        # into Python: it takes the inputs the launcher set and leaves the outputs in the block (as
        # _shared does, inline: this is the hot path).
        ports = self._ports
        if ports is not None and ports.view[ports.pending]:
            self._take_inputs(ports)
        try:
            h, t = self._h, self._t_next
            # a host that forms time as we do (t0 + k h, our master) matches exactly: no arithmetic
            if self._steady and (step_size == h or abs(step_size - h) <= _STEP_ROUNDING * (abs(t) + h)) and \
                    (current_time == t or abs(current_time - t) <= _CLOCK_TOLERANCE * h):
                core = self.core
                core.step(t, h)
                core.sample = HELD
                out = self._outputs_of(core)
                if math.isfinite(sum(out)):
                    n = self._n + 1
                    self._n = n
                    self._t_next = self._t_base + n * h
                    if ports is not None:
                        ports.write_step(self._settable, False, False, *out)
                    return True
                ok = self._bad_output(current_time)
            else:
                ok = self._checked_step(current_time, step_size)
        except Exception as err:  # noqa: BLE001 - Discard and the reason: the instance fails, the host steps on
            self._enter(Phase.FAILED)
            self._steady = False
            self._failure = f"step from t = {current_time!r} s failed: {type(err).__name__}: {err}"
            ok = self._discard(current_time, self._failure)
        if ports is not None:
            core = self.core
            ports.write_step(self._settable, False, core.sample == STALE, *self._outputs_of(core))
        return ok

    def _checked_step(self, current_time: float, step_size: float) -> bool:
        why = phases.step_refusal(self._phase, self._failure)
        if why is not None:
            return self._discard(current_time, why)
        if not 0.0 < step_size < math.inf:
            return self._discard(current_time, f"communicationStepSize = {step_size!r} s: allowed a finite "
                                               "number > 0")
        if current_time + step_size == current_time:
            # accepted, the step would leave time where it is: the same step again, for ever
            return self._discard(current_time, f"currentCommunicationPoint = {current_time!r} s plus "
                                               f"communicationStepSize = {step_size!r} s is {current_time!r} s "
                                               "again (the step is below the resolution of a double there, "
                                               f"{math.ulp(current_time)!r} s): allowed a step that advances "
                                               "time")
        t = self._t_next
        # the host's rounding grows with the steps taken at the clock's step, not with the one asked for now
        tol = _CLOCK_TOLERANCE * (step_size if math.isnan(self._h) else self._h)
        if not abs(current_time - t) <= tol:
            return self._discard(current_time, f"the expected communication point is t = {t!r} s (the "
                                               "previous one plus its step); this FMU does not skip or repeat "
                                               "time except through fmi2SetFMUstate")
        if abs(current_time + step_size - t) <= tol:
            # the step ends where this FMU already is: a host that forms t += h and cuts its last step to
            # land on its stop time makes up for its own rounding (e.g. 4.5e-14 s after 2500 steps of
            # 0.4 ms). Nothing happens in the FMU; its outputs are those of its own point t
            return True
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
        same = abs(step_size - self._h) <= _STEP_ROUNDING * (abs(t) + self._h)
        if not self.CORE.VARIABLE_STEP and not math.isnan(self._h):
            if self._n == 0:  # see _last_short_step
                return self._discard(current_time, f"the run ended at t = {t!r} s with a step shorter than this "
                                                   "FMU's fixed step (canHandleVariableCommunicationStepSize = "
                                                   "false); no step follows it")
            if not same and step_size < self._h:
                return self._last_short_step(t, step_size)
            if not same:
                return self._discard(current_time, f"communicationStepSize = {step_size!r} s: this FMU steps at "
                                                   f"a fixed step, {self._h!r} s (canHandleVariableCommunication"
                                                   "StepSize = false); it takes a shorter last step, and none "
                                                   "after it")
        h = self._h if same else step_size
        core.step(t, h)  # an exception here: FAILED, see do_step
        core.sample = HELD
        if not math.isfinite(sum(self._outputs_of(core))):
            return self._bad_output(current_time)
        if not same:  # a new step size: n counts from here
            self._t_base, self._h, self._n = t, h, 0
        self._n += 1
        self._t_next = self._t_base + self._n * h
        self._steady = True
        return True

    def _last_short_step(self, t: float, step_size: float) -> bool:
        """A core with a fixed step (no variable communication step) given a step shorter than its own: a
        host with a constant step cuts its last one to land on its stop time (which it need not tell:
        OMSimulator calls fmi2SetupExperiment with stopTimeDefined = false). The run ends before the core's
        next sample, so its outputs hold over the step (a sampled system between samples) and its state
        stays. The clock stands at the step's end with n = 0 (after a step n is never 0 otherwise), and any
        step after it is refused, so a host that goes on after a short step is told so."""
        self._t_base, self._h, self._n = t + step_size, step_size, 0
        self._t_next = t + step_size
        self._steady = False
        return True

    def _bad_output(self, current_time: float) -> bool:
        core = self.core
        out = self._outputs_of(core)
        bad = next(n for n, v in zip(self._out_names, out) if not math.isfinite(v))
        self._enter(Phase.FAILED)
        self._steady = False
        self._failure = f"the step from t = {current_time!r} s gave output '{bad}' = {getattr(core, bad)!r}"
        return self._discard(current_time, self._failure)

    @_shared
    def terminate(self):
        self._enter(Phase.TERMINATED)
        self._steady = False

    # -- FMU state (see fmus.fmi.fmustate) --------------------------------------------------------------
    # A state is its bytes from the moment it is taken, so a state kept in memory and one given to
    # fmi2DeSerializeFMUstate are checked alike, by fmi2SetFMUstate.
    @_shared
    @_guarded("fmi2GetFMUstate")
    def _get_fmu_state(self) -> bytes:
        return fmustate.capture(type(self).__name__, self.CORE, self._phase, self._initialized, self._t0,
                             (self._t_base, self._h, self._n), self._t_next, self._failure, self._params,
                             self.core)

    @_shared
    @_guarded("fmi2SetFMUstate")
    def _set_fmu_state(self, fmu_state: bytes):
        # everything is decoded, checked and built first; the instance changes only once all of it holds
        try:
            new = fmustate.restore(fmu_state, type(self).__name__, self.CORE)
        except fmustate.StateRefused as err:
            self._refuse(fmustate.StateRefused(f"fmi2SetFMUstate: {err}"))
        self.core, self._initialized = new.core, new.initialized
        self._steady = False
        self._params = new.params
        self._enter(new.phase)
        self._t0, self._t_next, self._failure = new.t0, new.t_next, new.failure
        self._t_base, self._h, self._n = new.clock

    # The launcher calls these two on the class. A state is its bytes, so they are taken as they are: the
    # launcher has refused bytes that are no state of this FMU before (state_problem), and a bad value in
    # well-formed ones is refused, with the reason, by the fmi2SetFMUstate that uses them.
    @classmethod
    def _fmu_state_to_bytes(cls, fmu_state: bytes) -> bytes:
        return fmu_state

    @classmethod
    def _fmu_state_from_bytes(cls, data: bytes) -> bytes:
        return data

    @classmethod
    def state_problem(cls, data: bytes) -> str | None:
        """Why ``data`` cannot be a serialized state of this FMU (header, size, checksum, field encoding),
        or None. The native launcher asks at fmi2DeSerializeFMUstate, so damaged or foreign bytes are
        refused there; the values are checked against a core by the fmi2SetFMUstate that uses them."""
        try:
            fmustate.decode(data, cls.__name__, cls.CORE.__name__)
        except fmustate.StateRefused as err:
            return str(err)
        return None

    # -- model description completion (see fmus.fmi.variables) ---------------------------------------
    def to_xml(self, model_options=dict()) -> Element:  # noqa: B006 - signature of the base class
        root = super().to_xml(model_options)
        variables.write_unit_definitions(root, self.vars.values())
        variables.write_model_structure(root, self.vars.values(), self.CORE.FEEDTHROUGH)
        variables.write_vendor_annotations(root)
        return root
