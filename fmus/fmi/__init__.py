"""FMI 2.0 co-simulation slaves of the cores, on pythonfmu: a core :class:`~fmus.common.contract.Block` becomes an FMU.

An FMU script only says which core it wraps (see ``fmus/plant/plant_fmu.py``)::

    class Plant(BlockSlave):
        CORE = model.LinearMotor

Modules: :mod:`~fmus.fmi.slave` (``BlockSlave``: FMI calls -> core), :mod:`~fmus.fmi.phases` (the call
sequence as one table), :mod:`~fmus.fmi.variables` (parameters and ports -> FMI variables, units, model
description), :mod:`~fmus.fmi.fmustate` (FMU state get/set/serialize), :mod:`~fmus.fmi.launch` (what the
native launcher, ``fmubuild/native/launcher.c``, asks of Python to make the slave), :mod:`~fmus.fmi.ports`
(the Real ports a slave shares with the launcher, so that fmi2GetReal/fmi2SetReal of ports stay in C).

The slave declares one FMI variable per parameter and port of the core (with unit, range and
description), maps inputs and outputs straight onto the core's attributes, and at
``exitInitializationMode`` builds the core from the parameter values. Everything FMI-specific that
pythonfmu leaves out is completed when the model description is written: ``UnitDefinitions``,
``unit``/``min``/``max`` on every variable, ``ModelStructure`` output dependencies (so a master can
order the components) and ``InitialUnknowns``.

Outputs at one instant. In Initialization Mode a get after any set returns the outputs at t0 from the
current parameters and inputs (a core is built and initialized for it, as exitInitializationMode will).
While stepping, a set marks a feed-through core's outputs stale and the next get recomputes them from
the state and the inputs (``Block.outputs``, no state change); doStep advances from that sample and
leaves it visible until the next set (see :mod:`fmus.common.contract` and the README's call-by-call table).

Call sequence. The slave keeps the FMI 2.0 co-simulation state (instantiated → initialization mode →
stepping → terminated, plus *failed* after a step raised) and refuses what the standard forbids, with a
message through the FMI logger. The launcher, as pythonfmu 0.7.0's bridge, offers two non-OK statuses: a Python exception in
any call becomes ``fmi2Fatal`` (its own log line ``Fatal py exception encountered: [<call>] ...``
follows ours), and ``do_step`` returning False becomes ``fmi2Discard``. So:

* refused parameter (out of range, NaN/inf, wrong kind, inconsistent with another one) →
  ``fmi2ExitInitializationMode`` returns fmi2Fatal after logging ``<instance>: parameter '<name>' =
  <value> is invalid: allowed <range>`` (status fmi2Error, category ``logStatusError``); a tunable
  parameter set during the run is checked the same way by the ``fmi2Set*`` call, which returns
  fmi2Fatal and keeps the old value; a fixed one set after initialization is refused likewise;
* a step that cannot be taken (doStep before initialization or after terminate, a communication point
  other than the previous one plus its step, a step size that is not finite and > 0 or that does not
  advance time, t + h == t, a non-finite input, an instance that failed earlier) → ``fmi2DoStep``
  returns fmi2Discard after an fmi2Error message, and the internal state is left exactly as it was
  (the step is not taken);
* an exception inside the core's ``step`` → fmi2Discard with the exception's text; the instance is then
  *failed* and refuses further steps until ``fmi2SetFMUstate`` or ``fmi2Reset``;
* any other call out of sequence (``fmi2Set*`` after terminate, a second exitInitializationMode) →
  fmi2Fatal after a message naming the call and the state; the instance stays usable by fmi2Reset.
  ``fmi2Get*`` after terminate is allowed, as FMI 2.0 allows it (final values).

The launcher forwards the slave's messages only while logging is on (``loggingOn = fmi2True`` at fmi2Instantiate,
or ``fmi2SetDebugLogging(fmi2True)`` later): otherwise the host sees the status alone. After a refusal
that returned fmi2Fatal the instance still answers (fmi2Reset, or a corrected value and a second
exitInitializationMode), although FMI 2.0 only allows fmi2FreeInstance then. See ``docs/errors.md``.

State. ``fmi2GetFMUstate``/``fmi2SetFMUstate`` save and restore the complete internal state, so a
rerun from a restored state is bit-identical: the cores' declared state (:mod:`fmus.common.state`) in an
explicit, checked format (:mod:`~fmus.fmi.fmustate`); a refused ``fmi2SetFMUstate`` changes nothing. ``fmi2Reset`` is
the launcher's: it creates a fresh Python instance (parameters back to their defaults).

This package imports nothing itself, so that :mod:`~fmus.fmi.variables` can be used without the slave
(the bench's no-op FMUs write their model structure with it).
"""
