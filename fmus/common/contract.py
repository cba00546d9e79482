"""The contract every core component follows, and the parameter specs it declares.

A core is a plain Python object with explicit state. It declares

* ``PARAMS``: :class:`Param` specs (name, default, unit, range, description) — the single source for
  validation, for the FMU's parameter variables and for the documentation; a bounded family (lower
  bound, upper bound, initial value) is declared with :func:`bounded`, which also brings its check;
* ``INPUTS`` / ``OUTPUTS``: :class:`Port` specs; the values live as attributes of the same name;
* ``output_bounds()``: the range each bounded output stays in under the parameters (for a master's
  divergence check);
* ``FEEDTHROUGH``: whether the outputs at ``t_k`` depend on the inputs at ``t_k`` (sampled controllers
  and estimators) or only on the state (plant, trajectory);
* ``STATE``: the attributes that evolve during a run besides the ports, with their kinds
  (:mod:`fmus.common.state`), for ``get_state``/``set_state`` (FMU states, reruns).

and implements ``initialize(t0)`` and, per kind, the step. Timing convention (spec §0.4):

* feed-through block: ``outputs()`` computes the outputs at the current sample ``t_k`` from the state
  and the inputs as they are now, and changes no state (a host may set inputs and read outputs at one
  instant as often as it likes); ``advance(t_k, h)`` moves the state to ``k+1`` from the sample the last
  ``outputs()`` computed. ``step(t_k, h)`` is both: it samples unless the outputs were computed from the
  current inputs already (``sample``, below), then advances; afterwards the outputs are still the ones
  of ``t_k``, the values held over ``[t_k, t_k+h)``, until an input is set;
* state block: the outputs already describe ``t_k``; ``step(t_k, h)`` advances to ``t_k+h`` using the
  inputs held constant (zero-order hold) and writes the outputs at ``t_k+h``.

``sample`` is a public, ordinary attribute (the FMU adapter writes it; a saved FMU state carries it):
``STALE`` after an input was set and before the outputs were computed from it, ``SAMPLED`` when they
were (``advance`` may use that sample), ``HELD`` after a step (the outputs are that step's; the next step
samples again). Only the FMU adapter sets ``STALE``; in-process, inputs are plain attribute stores and
``step`` samples every time.

The FMU adapter (:mod:`fmus.fmi.slave`) and the in-process master path drive the very same methods, so
both give the same numbers.
"""
from __future__ import annotations

import math
from collections import namedtuple
import keyword
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

from fmus.common import state

__all__ = ["Block", "Family", "HELD", "Param", "ParameterError", "Port", "SAMPLED", "STALE", "bounded", "box",
           "check_families", "check_params", "port_writer"]

#: values of ``Block.sample`` (see the module docstring)
STALE, SAMPLED, HELD = 0, 1, 2


def port_writer(names: Sequence[str], block: object = None, values: Any = None):
    """``write(block, values)``: ``block.a, block.b, … = values`` for the attribute names ``names``, as one
    straight-line function; given ``block`` and ``values`` (a function of no argument), ``write()`` doing
    ``block.a, block.b, … = values()``.

    Generated code, for speed: hosts set every input every step, and an attribute named at run time is
    stored by ``setattr`` (about 90 ns) or a ``__dict__`` update (about 0.2 µs for two), a compiled store
    in about 25 ns. The names are checked to be identifiers, so the code is the stores and nothing else."""
    names = tuple(names)
    bad = [n for n in names if not (isinstance(n, str) and n.isidentifier() and not keyword.iskeyword(n))]
    if bad:
        raise ValueError(f"port names {bad} are not Python identifiers")
    bound = block is not None
    if not names:
        return (lambda: None) if bound else (lambda block, values: None)
    stores = ", ".join(f"block.{n}" for n in names) + ","
    source = f"def write():\n    {stores} = values()\n" if bound else \
        f"def write(block, values):\n    {stores} = values\n"
    namespace: dict[str, Any] = {"block": block, "values": values} if bound else {}
    exec(source, namespace)  # noqa: S102 - the names are checked identifiers (above)
    return namespace["write"]


#: the range of fmi2Integer (32 bits): the bound of every integer parameter without a tighter one
INT32_MIN, INT32_MAX = -2**31, 2**31 - 1


class ParameterError(ValueError):
    """A parameter value is out of its allowed range, of the wrong kind, or inconsistent.

    ``name`` is the parameter (``component.param`` where known), ``value`` the rejected value and
    ``allowed`` a human-readable statement of what is accepted.
    """

    def __init__(self, name: str, value: Any, allowed: str):
        self.name = name
        self.value = value
        self.allowed = allowed
        super().__init__(f"parameter '{name}' = {value!r} is invalid: allowed {allowed}")


@dataclass(frozen=True)
class Param:
    """Specification of one parameter."""

    name: str
    default: Any
    unit: str = ""
    description: str = ""
    min: float | None = None
    max: float | None = None
    #: ``min``/``max`` exclusive (e.g. a mass must be > 0)
    open_min: bool = False
    open_max: bool = False
    #: for string parameters: the accepted values
    choices: tuple[str, ...] | None = None
    #: fixed = set before initialization only; tunable = may change during a run
    tunable: bool = False
    #: the bounded family this parameter belongs to (declared by :func:`bounded`), None for most
    family: Family | None = field(default=None, repr=False, compare=False)

    @property
    def kind(self) -> str:
        if isinstance(self.default, bool):
            return "boolean"
        if isinstance(self.default, int):
            return "integer"
        if isinstance(self.default, str):
            return "string"
        return "real"

    def allowed(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind == "boolean":
            return "true or false"
        lo = "(" if self.open_min else "["
        hi = ")" if self.open_max else "]"
        lo_bound, hi_bound = self._bounds()
        # integers in full: the 32-bit bounds in %g would read 2.14748e+09
        fmt = "d" if self.kind == "integer" else "g"
        a = "-inf" if lo_bound is None else format(int(lo_bound) if fmt == "d" else lo_bound, fmt)
        b = "inf" if hi_bound is None else format(int(hi_bound) if fmt == "d" else hi_bound, fmt)
        unit = f" {self.unit}" if self.unit else ""
        return f"a finite {'integer' if self.kind == 'integer' else 'number'} in {lo}{a}, {b}{hi}{unit}"

    def _bounds(self) -> tuple[float | None, float | None]:
        """``(min, max)``; an integer is also bounded by fmi2Integer's 32 bits (it would wrap beyond)."""
        if self.kind != "integer":
            return self.min, self.max
        return (INT32_MIN if self.min is None else max(self.min, INT32_MIN),
                INT32_MAX if self.max is None else min(self.max, INT32_MAX))

    def check(self, value: Any, prefix: str = "") -> Any:
        """Return ``value`` converted to this parameter's kind, or raise :class:`ParameterError`."""
        name = prefix + self.name
        kind = self.kind
        if kind == "string":
            if not isinstance(value, str) or (self.choices is not None and value not in self.choices):
                raise ParameterError(name, value, self.allowed())
            return value
        if kind == "boolean":
            if isinstance(value, bool):
                return value
            if isinstance(value, (int, float)) and value in (0, 1):
                return bool(value)
            raise ParameterError(name, value, self.allowed())
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise ParameterError(name, value, self.allowed()) from None
        if isinstance(value, bool) or not math.isfinite(x):
            raise ParameterError(name, value, self.allowed())
        if kind == "integer":
            if x != int(x):
                raise ParameterError(name, value, self.allowed())
            x = int(x)
        lo, hi = self._bounds()
        if lo is not None and (x < lo or (self.open_min and x == self.min)):
            raise ParameterError(name, value, self.allowed())
        if hi is not None and (x > hi or (self.open_max and x == self.max)):
            raise ParameterError(name, value, self.allowed())
        return x


@dataclass(frozen=True)
class Port:
    """An input or output signal."""

    name: str
    unit: str = ""
    description: str = ""
    start: float = 0.0


@dataclass(frozen=True)
class Family:
    """A bounded parameter family: a lower bound, an upper bound and, optionally, an initial value.

    Each of its :class:`Param` carries it, so a block checks it without writing the rule again
    (:func:`check_families`): lower < upper, lower <= initial <= upper.
    """

    lower: str
    upper: str
    initial: str | None = None
    unit: str = ""
    #: why the initial value must lie within the bounds, added to its error message
    note: str = ""

    def check(self, values: Mapping[str, Any], prefix: str = "") -> None:
        """Raise :class:`ParameterError` naming ``prefix + name`` of the first inconsistent member."""
        lo, hi = values[self.lower], values[self.upper]
        lo_name, hi_name = prefix + self.lower, prefix + self.upper
        unit = f" {self.unit}" if self.unit else ""
        if not lo < hi:
            raise ParameterError(hi_name, hi, f"> {lo_name} = {lo:g}{unit} (its lower bound)")
        if self.initial is not None:
            x0 = values[self.initial]
            if not lo <= x0 <= hi:
                note = f" ({self.note})" if self.note else ""
                raise ParameterError(prefix + self.initial, x0,
                                     f"within [{lo_name}, {hi_name}] = [{lo:g}, {hi:g}]{unit}{note}")


def bounded(names: Sequence[str], defaults: Sequence[float], unit: str, descriptions: Sequence[str], *,
            min: float | None = None, max: float | None = None, open_min: bool = False,
            note: str = "") -> tuple[Param, ...]:
    """Declare a bounded family: its lower bound, its upper bound and (optionally) its initial value.

    ``names``, ``defaults`` and ``descriptions`` list them in that order (two entries for a family without
    an initial value). They share ``unit`` and the range ``[min, max]`` each value must lie in on its
    own. The returned Params carry the :class:`Family`, whose check every block runs before its own
    ``validate``; the defaults are checked here, at declaration.
    """
    n = len(names)
    if n not in (2, 3) or len(defaults) != n or len(descriptions) != n:
        raise TypeError(f"bounded{tuple(names)!r}: names, defaults and descriptions must all list (lower, "
                        f"upper) or (lower, upper, initial); got {len(names)}, {len(defaults)} and "
                        f"{len(descriptions)} entries")
    fam = Family(names[0], names[1], names[2] if n == 3 else None, unit, note)
    fam.check(dict(zip(names, defaults)))
    return tuple(Param(name, default, unit, text, min=min, max=max, open_min=open_min, family=fam)
                 for name, default, text in zip(names, defaults, descriptions))


def box(*families: tuple[Param, ...]) -> tuple[Param, ...]:
    """Several families from :func:`bounded` in the order a parameter box is read: all bounds (lower,
    upper per family), then all initial values."""
    return tuple(p for fam in families for p in fam[:2]) + tuple(p for fam in families for p in fam[2:])


def check_families(specs: Sequence[Param], values: Mapping[str, Any], prefix: str = "") -> None:
    """Run the check of every family among ``specs`` once, on ``values`` (unprefixed names); error names
    get ``prefix``."""
    seen: set[Family] = set()
    for p in specs:
        if p.family is not None and p.family not in seen:
            seen.add(p.family)
            p.family.check(values, prefix)


def check_params(specs: tuple[Param, ...], values: dict[str, Any], owner: str) -> dict[str, Any]:
    """Validate ``values`` against ``specs``; unknown names are errors. Returns the full set."""
    by_name = {p.name: p for p in specs}
    unknown = sorted(set(values) - set(by_name))
    if unknown:
        raise ParameterError(unknown[0], values[unknown[0]],
                             f"a parameter of {owner}: " + ", ".join(sorted(by_name)))
    out = {}
    for p in specs:
        out[p.name] = p.check(values[p.name]) if p.name in values else p.default
    return out


#: the kind of every port's value in the state
_PORT = state.Real(finite=False)


class Block:
    """Base class of every core component (see the module docstring)."""

    PARAMS: ClassVar[tuple[Param, ...]] = ()
    INPUTS: ClassVar[tuple[Port, ...]] = ()
    OUTPUTS: ClassVar[tuple[Port, ...]] = ()
    FEEDTHROUGH: ClassVar[bool] = False
    #: whether the block accepts a communication step that changes during a run (FMI
    #: canHandleVariableCommunicationStepSize); the estimator's discretized filters do not
    VARIABLE_STEP: ClassVar[bool] = True
    #: the attributes that evolve during a run besides the ports, and their kinds (fmus.common.state)
    STATE: ClassVar[Mapping[str, state.Kind]] = {}
    _config_types: ClassVar[dict] = {}
    sample: int = HELD

    def __init__(self, **params: Any):
        cls = type(self)
        values = check_params(cls.PARAMS, params, cls.__name__)
        check_families(cls.PARAMS, values)
        self.validate(values)
        cfg_type = cls._config_types.get(cls)
        if cfg_type is None:
            cfg_type = namedtuple(f"{cls.__name__}Config", [p.name.replace(".", "__") for p in cls.PARAMS])
            cls._config_types[cls] = cfg_type
        #: the frozen, validated parameter set (dots in names become double underscores)
        self.cfg = cfg_type(**{k.replace(".", "__"): v for k, v in values.items()})
        for port in cls.INPUTS + cls.OUTPUTS:
            setattr(self, port.name, port.start)

    def validate(self, values: dict[str, Any]) -> None:
        """Cross-parameter consistency checks; raise :class:`ParameterError`. Override as needed."""

    def output_bounds(self) -> dict[str, tuple[float, float]]:
        """``{output: (lo, hi)}``: the closed range each bounded output stays in under this core's
        parameters (a projected estimate inside its box, a command inside its limit). A master may take a
        value beyond it as a failure, and a value inside it as proof that the output is not diverging.
        Outputs not listed have no such bound. Override as needed."""
        return {}

    def initialize(self, t0: float) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def outputs(self) -> None:
        """Feed-through blocks: the outputs at the current sample from the state and the inputs, without
        changing the state. State blocks have nothing to do: their outputs are their state."""

    def advance(self, t: float, h: float) -> None:  # pragma: no cover - interface
        """Feed-through blocks: the state from ``t`` to ``t + h``, from the sample ``outputs()`` computed."""
        raise NotImplementedError

    def step(self, t: float, h: float) -> None:
        """Feed-through blocks: sample (unless already done for the current inputs), then advance. State
        blocks override this with their own step."""
        if self.sample != SAMPLED:
            self.outputs()
        self.advance(t, h)
        self.sample = HELD

    def retune(self, name: str, value: Any) -> None:
        """Apply a new, already validated value of a tunable parameter during a run. Cores that derive
        other quantities from it at ``initialize`` override this."""
        self.cfg = self.cfg._replace(**{name.replace(".", "__"): value})

    # -- internal state (fmus.common.state), for FMU get/set state and deterministic reruns ------------
    def state_fields(self, initialized: bool = True) -> dict[str, state.Kind]:
        """The declared state: the ports (any float64: a host may set NaN, which the step refuses), then,
        once initialized, the class's ``STATE``. Everything else is derived from the parameters."""
        cls = type(self)
        ports = {p.name: _PORT for p in cls.INPUTS + cls.OUTPUTS}
        return {**ports, **cls.STATE} if initialized else ports

    def get_state(self, initialized: bool = True) -> dict[str, Any]:
        """The state as plain values ``{path: value}`` (see :func:`fmus.common.state.read`)."""
        return state.read(self, declared=self.state_fields(initialized))

    def prepare_state(self, values: Mapping[str, Any]) -> None:
        """Build, before :meth:`set_state` writes ``values``, what the state has and a fresh initialize
        does not (e.g. objects first made at the first step). Override as needed; raise StateError."""

    def set_state(self, values: Mapping[str, Any], initialized: bool = True, finite: bool = True) -> None:
        """Write a state given by :meth:`get_state` onto this core, built and (if ``initialized``)
        initialized with the same parameters; every value checked (``StateError``). May stop half-way:
        write to a fresh core and keep it only when this returns."""
        self.prepare_state(values)
        state.write(self, values, finite=finite, declared=self.state_fields(initialized))

    @classmethod
    def param(cls, name: str) -> Param:
        for p in cls.PARAMS:
            if p.name == name:
                return p
        raise KeyError(name)
