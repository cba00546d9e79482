"""The FMI 2.0 co-simulation call sequence as one table: a :class:`Phase` flag per state of an instance and,
per FMI call, the phases in which it is allowed (as Reference-FMUs' ``MASK_fmi2*`` + ``allowedState``).

The slave asks :func:`refusal` (or :func:`step_refusal` for ``fmi2DoStep``, which is refused with a
Discard and a reason per phase) before every checked call; nothing else compares phases.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = ["Phase", "Rule", "RULES", "INITIALIZED", "PARAMETERS_OPEN", "CallSequenceError", "refusal",
           "step_refusal", "from_label"]


class Phase(enum.Flag):
    """Call-sequence state of an instance (as far as the slave must tell them apart)."""

    INSTANTIATED = enum.auto()
    INIT_MODE = enum.auto()
    STEPPING = enum.auto()
    TERMINATED = enum.auto()
    FAILED = enum.auto()

    @property
    def label(self) -> str:
        """The state's name in messages and in serialized FMU states."""
        return _LABELS[self]

    def __str__(self) -> str:
        return _LABELS[self]


_LABELS = {Phase.INSTANTIATED: "instantiated", Phase.INIT_MODE: "initialization mode",
           Phase.STEPPING: "stepping", Phase.TERMINATED: "terminated", Phase.FAILED: "failed"}
_BY_LABEL = {label: phase for phase, label in _LABELS.items()}

ANY = Phase.INSTANTIATED | Phase.INIT_MODE | Phase.STEPPING | Phase.TERMINATED | Phase.FAILED
#: after a successful fmi2ExitInitializationMode: the core is built from the parameter values
INITIALIZED = Phase.STEPPING | Phase.TERMINATED | Phase.FAILED
#: any parameter may be set (checked at fmi2ExitInitializationMode); later only tunable ones
PARAMETERS_OPEN = Phase.INSTANTIATED | Phase.INIT_MODE


@dataclass(frozen=True)
class Rule:
    """Where an FMI call is allowed, and what its refusal message says otherwise."""

    allowed: Phase
    otherwise: str = ""


_SET = Rule(ANY & ~Phase.TERMINATED, "after fmi2Terminate only fmi2Get*, fmi2Reset and fmi2FreeInstance are")
_ALWAYS = Rule(ANY)

#: FMI call -> where it is allowed. fmi2Get* after fmi2Terminate is allowed (FMI 2.0: final values).
RULES: dict[str, Rule] = {
    "fmi2SetupExperiment": Rule(PARAMETERS_OPEN, "it belongs before fmi2EnterInitializationMode"),
    "fmi2EnterInitializationMode": Rule(Phase.INSTANTIATED,
                                        "it is allowed once, after fmi2Instantiate or fmi2Reset"),
    "fmi2ExitInitializationMode": Rule(Phase.INIT_MODE, "it must follow fmi2EnterInitializationMode"),
    "fmi2DoStep": Rule(Phase.STEPPING),
    "fmi2Terminate": _ALWAYS,
    "fmi2SetReal": _SET, "fmi2SetInteger": _SET, "fmi2SetBoolean": _SET, "fmi2SetString": _SET,
    "fmi2GetReal": _ALWAYS, "fmi2GetInteger": _ALWAYS, "fmi2GetBoolean": _ALWAYS, "fmi2GetString": _ALWAYS,
    "fmi2GetFMUstate": _ALWAYS, "fmi2SetFMUstate": _ALWAYS,
}

#: why fmi2DoStep is refused in each phase where it is not allowed ({failure}: why the instance failed)
_STEP_REASONS = {
    Phase.INSTANTIATED: "the instance is not initialized (call fmi2EnterInitializationMode and "
                        "fmi2ExitInitializationMode first)",
    Phase.INIT_MODE: "the instance is not initialized (fmi2ExitInitializationMode did not succeed)",
    Phase.TERMINATED: "the instance is terminated",
    Phase.FAILED: "the instance failed earlier ({failure}); restore a state with fmi2SetFMUstate or call "
                  "fmi2Reset",
}


class CallSequenceError(RuntimeError):
    """An FMI function was called in a state where FMI 2.0 does not allow it."""


def refusal(call: str, phase: Phase) -> str | None:
    """The message refusing ``call`` in ``phase``, or None when the table allows it."""
    rule = RULES[call]
    if phase in rule.allowed:
        return None
    return f"{call} is not allowed in state '{phase}'; {rule.otherwise}"


def step_refusal(phase: Phase, failure: str) -> str | None:
    """Why fmi2DoStep is refused in ``phase`` (``failure``: why a failed instance failed), or None."""
    if phase in RULES["fmi2DoStep"].allowed:
        return None
    return _STEP_REASONS[phase].format(failure=failure)


def from_label(label: str) -> Phase:
    """The phase named ``label`` (a serialized state's ``phase``); KeyError for any other string."""
    return _BY_LABEL[label]
