"""The plan of a run, built once from the system and the configuration: what the stepping loop executes.

It holds the components' interfaces, the parameters each one is given, the stepping order, the exchange
layout (one row ``cur`` of every output, component by component, then the signals' values; each
component's outputs and input routes in that row), the recorded columns (the row itself) and the steps at
which a signal changes value. The master's loop, ``orchestrate.bench.fmpy_plain`` and the soak read it.

Stepping order (``scheme="gauss-seidel"``). At each communication point t_k = t0 + k h:

1. feed-through components (outputs at t_k depend on inputs at t_k, from the FMUs' declared
   ModelStructure dependencies: controllers, estimators) are stepped in topological order; each reads its
   inputs just before its own doStep, so the controller's command at t_k is computed from the
   measurement at t_k and held over [t_k, t_k+1) (zero-order hold, no extra delay);
2. all other components (plant, trajectory) read their inputs, the row for t_k is recorded, then they
   are stepped to t_k+1.

A cycle among feed-through dependencies is an algebraic loop and is refused, naming the components and
connections. ``scheme="jacobi"`` reads every input from the outputs of the previous exchange, then steps
all components: what OSP libcosim does.

Multi-rate (``RunConfig.rates``, :func:`rate_grid`). A component may step at its own rate, an integer
multiple or divisor of the base rate 1/step_size. The loop then runs on the finest grid needed,
h = step_size / L (L: the least common multiple of the fast components' multiples), and component i steps
every f_i grid instants (its *factor*; f_i = L for a component at the base rate), over f_i h, at the grid
instants k with k mod f_i = 0 ("due"). The factors of connected components must nest (one divides the
other), and the horizon must be a whole number of every component's steps. What each component reads:

* a due component reads its inputs at its step instant t_k and holds them over its whole step
  (zero-order hold): its inputs do not change between its steps, whatever its sources do;
* a component's outputs enter the exchange when its step ends, at t_k + f_i h (before any component
  reads at that instant), and stay there until its next step ends: a slower component's outputs are
  held between its steps. So a reader at t_j sees the outputs of its sources' last step that ended at
  or before t_j. Exception, as in the single-rate loop: under Gauss–Seidel a feed-through component's
  outputs enter the exchange right after its own step at t_k (the command computed from the inputs at
  t_k, held over its step), so that components stepped after it at t_k read them;
* at an instant where several components are due, the single-rate order holds among them:
  Gauss–Seidel steps the due feed-through components in topological order, then the due others;
  Jacobi loads every due component's inputs before any of them steps.

With nested factors this is exactly OSP libcosim's fixed-step algorithm with per-component step size
hints, whose connections transfer a value at the instants k with k mod lcm(f_src, f_dst) = 0 (there: the
last step of the slower of the two has just ended). A component at the grid rate (f_i = 1) is stepped by
the very calls of the single-rate loop.

Recording: row j of the record is the exchange row at grid instant j r (r = ``record_every``, by default
the base step: r = L), taken where the single-rate loop takes it (after the due feed-through components'
steps, before the others'), plus the stop row.
"""
from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from orchestrate.cosim.checks import check, parameters_of
from orchestrate.cosim.components import Binding, Interface
from orchestrate.cosim.files import extract_ssp
from orchestrate.cosim.inputs import EventStream
from orchestrate.cosim.types import ConfigurationError, RunConfig, Signal
from orchestrate.ssp import Connection, SystemStructure

__all__ = ["MAX_RATE_RATIO", "MAX_STEPS", "Plan", "RateGrid", "SignalEvent", "build_plan", "rate_grid"]

#: a component's rate is at most this many times the base rate, and at least the base rate divided by it;
#: the grid's refinement (the least common multiple of the fast components' multiples) is bounded alike.
#: At the base rate of 2500 Hz that spans 2.5 Hz to 2.5 MHz (a 0.4 µs step): the stiffest component here,
#: a third-party amplifier, needs 10 times the base rate; a thousand leaves two decades of room
MAX_RATE_RATIO = 1000
#: a run longer than this many (grid) steps is refused as a mistake (a step of 1e-300 s, a rate of
#: 1e300 Hz): 10^4 s at 2.5 kHz is 2.5e7 steps, 10^9 steps take hours at the fastest loop
MAX_STEPS = 10**9

#: (step k, ((column, value), ...)): from step k on, these columns of the exchange row hold these values
SignalEvent = tuple[int, tuple[tuple[int, float], ...]]


@dataclass(frozen=True, eq=False)
class Plan:
    """One system, checked and laid out; see the module's docstring for the order and the layout."""

    #: every component's interface, in the system's order
    components: Mapping[str, Interface]
    #: component -> the parameters it is given (the .ssd's bindings, then the overrides)
    parameters: Mapping[str, Mapping[str, object]]
    #: feed-through components in topological order (stepped one after the other, Gauss–Seidel)
    feedthrough: tuple[str, ...]
    #: the other components, in the system's order
    others: tuple[str, ...]
    #: labels of the exchange row's entries: ``component.output``, then the signals' targets
    columns: tuple[str, ...]
    #: component -> its outputs' place and its inputs' routes in the exchange row
    bindings: Mapping[str, Binding]
    #: a tuple; an :class:`~orchestrate.cosim.inputs.EventStream` (computed as the loop iterates) when input
    #: tables drive inputs
    events: Sequence[SignalEvent]
    start_time: float
    step_size: float
    n_steps: int
    jacobi: bool
    #: component -> the grid steps in one of its steps (all 1 on a single-rate run; see the module's docstring)
    factors: Mapping[str, int] | None = None
    #: grid steps between two recorded rows
    record_every: int = 1
    #: grid steps in one base step (1 / the scenario's step_size)
    base_every: int = 1

    def factor(self, name: str) -> int:
        return (self.factors or {}).get(name, 1)

    @property
    def record_step(self) -> float:
        """The time between two recorded rows [s]."""
        return self.step_size * self.record_every

    @property
    def n_records(self) -> int:
        """Recorded rows of the steps (the stop row excluded)."""
        return self.n_steps // self.record_every

    @property
    def order(self) -> tuple[str, ...]:
        """The order the components are initialized (and, Gauss–Seidel, stepped) in."""
        return self.feedthrough + self.others

    @property
    def stop_time(self) -> float:
        return self.start_time + self.n_steps * self.step_size

    def column(self, label: str) -> int:
        """Index of ``label`` (``component.output`` or a signal's target) in the exchange row."""
        try:
            return self.columns.index(label)
        except ValueError:
            raise KeyError(f"no column {label!r}; columns: {', '.join(self.columns)}") from None


def build_plan(system: SystemStructure, config: RunConfig,
               overrides: Mapping[str, Mapping[str, object]] | None = None,
               ssp_archive: Path | None = None) -> Plan:
    """Check everything (one ConfigurationError listing every problem), order and lay out the exchange.

    ``overrides``: component -> {parameter: value} on top of the .ssd's bindings; ``ssp_archive``: the
    .ssp the system was read from, when its FMUs are inside it.
    """
    overrides = overrides or {}
    ssp_root = extract_ssp(ssp_archive, (c.source for c in system.components)) if ssp_archive is not None else None
    comps = check(system, config, overrides, ssp_root)
    feedthrough, others = _order(comps, system.connections)
    driven = [target for tab in config.inputs for target in tab.columns]
    columns = [f"{n}.{o}" for n, c in comps.items() for o in c.outputs] + [s.target for s in config.signals] + driven
    col = {name: i for i, name in enumerate(columns)}
    bindings, offset = {}, 0
    for name, c in comps.items():
        ins = [k for k in system.connections if k.end_element == name]
        sig = [s for s in config.signals if s.component == name]
        routes = [(i, col[f"{k.start_element}.{k.start_connector}"], k.factor, k.offset) for i, k in enumerate(ins)]
        routes += [(len(ins) + i, col[s.target], 1.0, 0.0) for i, s in enumerate(sig)]
        tab = [d for d in driven if d.partition(".")[0] == name]
        routes += [(len(ins) + len(sig) + i, col[d], 1.0, 0.0) for i, d in enumerate(tab)]
        bindings[name] = Binding(inputs=tuple([k.end_connector for k in ins] + [s.input for s in sig] +
                                              [d.partition(".")[2] for d in tab]),
                                 outputs=c.outputs, offset=offset, routes=tuple(routes))
        offset += len(c.outputs)
    grid = rate_grid(config.step_size, dict(config.rates), system, config.n_steps, config.record_rate,
                     dict(config.rate_labels), config.record_rate_label)
    t0, h, n = config.start_time, grid.step_size, grid.n_steps
    events = _signal_events(config.signals, [col[s.target] for s in config.signals], t0, h, n)
    if config.inputs:
        events = EventStream(events, [(tab, tuple(col[c] for c in tab.columns)) for tab in config.inputs], t0, h, n)
    return Plan(components=comps, parameters={c.name: parameters_of(c, overrides) for c in system.components},
                feedthrough=tuple(feedthrough), others=tuple(others), columns=tuple(columns), bindings=bindings,
                events=events,
                start_time=t0, step_size=h, n_steps=n, jacobi=config.scheme == "jacobi",
                factors=grid.factors, record_every=grid.record_every, base_every=grid.refine)


@dataclass(frozen=True)
class RateGrid:
    """The grid of a (multi-rate) run: see the module's docstring."""

    #: the grid step [s]: the base step / ``refine``
    step_size: float
    n_steps: int
    #: grid steps per base step (L)
    refine: int
    #: component -> grid steps per step of it
    factors: Mapping[str, int]
    record_every: int

    def rate(self, name: str) -> float:
        """Component ``name``'s rate [Hz]."""
        return 1.0 / (self.step_size * self.factors[name])


def _ratio(a: float, b: float) -> int | None:
    """a / b when it is a whole number >= 1 (to 1e-9 relative), else None."""
    q = a / b
    k = round(q)
    return k if k >= 1 and abs(q - k) <= 1e-9 * q else None


def _allowed_rates(base: float) -> str:
    return ", ".join(f"{base * m:g}" for m in (10, 4, 2)) + f", {base:g} (the base rate), " + \
        ", ".join(f"{base / d:g}" for d in (2, 4, 10))


def _label(labels: Mapping[str, str], name: str, hz: object) -> str:
    """How the user gave component ``name``'s rate: ``labels[name]`` (e.g. ``--rate`` or ``s.toml: [rates]``)."""
    origin = labels.get(name, "rate")
    if origin.endswith("[rates]"):
        return f"{origin} {name} = {hz!r}"
    return f"{origin} {name}={hz!r}"


def rate_grid(step_size: float, rates: Mapping[str, float], system: SystemStructure, n_base: int,
              record_rate: float | None = None, labels: Mapping[str, str] | None = None,
              record_label: str = "record_rate") -> RateGrid:
    """The grid for per-component ``rates`` [Hz] over ``n_base`` base steps of ``step_size``; raises one
    :class:`ConfigurationError` listing every rate that is unknown, not finite and > 0, farther than
    MAX_RATE_RATIO from the base rate, not an integer multiple or divisor of it, not nested with a connected
    component's, or not fitting the horizon, and a grid of more than MAX_STEPS steps; likewise
    ``record_rate``, which must be on the grid. ``labels``: component -> where its rate was given
    (``--rate``, ``s.toml: [rates]``, ``Scenario.with_rate``), ``record_label`` for ``record_rate``: the
    messages name them so. Nothing here allocates with the ratio."""
    labels = labels or {}
    base = 1.0 / step_size
    lo_hz, hi_hz = base / MAX_RATE_RATIO, base * MAX_RATE_RATIO
    span = (f"allowed {lo_hz:g} to {hi_hz:g} Hz (the base rate {base:g} Hz divided or multiplied by at most "
            f"{MAX_RATE_RATIO}, MAX_RATE_RATIO)")
    names = [c.name for c in system.components]
    problems, mult, div = [], {}, {}
    for name, hz in rates.items():
        what = _label(labels, name, hz)
        if name not in names:
            problems.append(f"{what}: no component '{name}' (components: {', '.join(names)})")
        elif isinstance(hz, bool) or not isinstance(hz, (int, float)) or not (math.isfinite(hz) and hz > 0):
            problems.append(f"{what}: allowed a finite rate > 0 Hz, an integer multiple or divisor of the "
                            f"base rate {base:g} Hz (e.g. {_allowed_rates(base)})")
        elif not lo_hz * (1 - 1e-9) <= hz <= hi_hz * (1 + 1e-9):
            problems.append(f"{what}: too {'fast' if hz > hi_hz else 'slow'}: {span}")
        elif (m := _ratio(hz, base)) is not None:
            mult[name] = m
        elif (d := _ratio(base, hz)) is not None:
            div[name] = d
        else:
            problems.append(f"{what}: {hz:g} Hz is not an integer multiple or divisor of the base rate {base:g} Hz "
                            f"(1 / step_size); allowed e.g. {_allowed_rates(base)}")
    if problems:
        raise ConfigurationError(problems)
    refine = math.lcm(*mult.values()) if mult else 1
    if refine > MAX_RATE_RATIO:
        raise ConfigurationError([
            f"{', '.join(_label(labels, k, rates[k]) for k in mult)}: the grid these rates need steps "
            f"{refine} times per base step (the least common multiple of {', '.join(map(str, mult.values()))}): "
            f"allowed at most {MAX_RATE_RATIO} (MAX_RATE_RATIO); choose multiples of one another"])
    if n_base * refine > MAX_STEPS:
        raise ConfigurationError([
            f"{', '.join(_label(labels, k, rates[k]) for k in mult)}: the run would take {n_base * refine:.3g} "
            f"grid steps ({n_base} base steps, {refine} grid steps each): allowed at most {MAX_STEPS:.0e} "
            "(MAX_STEPS); a shorter stop time or a slower rate"])
    factors = {n: refine // mult[n] if n in mult else refine * div.get(n, 1) for n in names}
    h, n = step_size / refine, n_base * refine
    for k in system.connections:
        a, b = factors.get(k.start_element), factors.get(k.end_element)
        if a is not None and b is not None and max(a, b) % min(a, b):
            problems.append(f"rates: connection {k} joins components stepping every {a * h:.6g} s and "
                            f"{b * h:.6g} s, which do not nest; allowed: rates of which one is a multiple of "
                            "the other along every connection")
    for name in names:
        if n % factors[name]:
            what = _label(labels, name, rates[name]) if name in rates else f"component '{name}'"
            problems.append(f"{what}: the horizon of {n_base} base steps "
                            f"is not a whole number of its steps of {h * factors[name]:.6g} s; allowed: a stop "
                            "time that is a multiple of every component's step")
    record_every = refine
    if record_rate is not None:
        grid_rate = 1.0 / h
        what = f"{record_label} {record_rate!r}"
        if isinstance(record_rate, bool) or not isinstance(record_rate, (int, float)) or \
                not (math.isfinite(record_rate) and record_rate > 0):
            problems.append(f"{what}: allowed a finite rate > 0 Hz on the grid of {grid_rate:g} Hz")
        elif not grid_rate / n * (1 - 1e-9) <= record_rate <= grid_rate * (1 + 1e-9):
            problems.append(f"{what}: allowed {grid_rate / n:g} Hz (one row for the whole run of {n} grid steps) to "
                            f"{grid_rate:g} Hz (the grid rate)")
        elif (r := _ratio(grid_rate, record_rate)) is None:
            problems.append(f"{what}: not on the grid of {grid_rate:g} Hz; allowed the grid rate divided by a "
                            f"whole number, e.g. {grid_rate:g}, {grid_rate / 2:g}, {grid_rate / 10:g}")
        elif n % r:
            problems.append(f"{what}: the horizon of {n} grid steps is not a whole number of record steps "
                            f"({r} grid steps)")
        else:
            record_every = r
    if problems:
        raise ConfigurationError(problems)
    return RateGrid(step_size=h, n_steps=n, refine=refine, factors=factors, record_every=record_every)


def _order(comps: Mapping[str, Interface], conns: list[Connection]) -> tuple[list[str], list[str]]:
    """Feed-through components in topological order, then the others. Raises on algebraic loops."""
    ft = [n for n, c in comps.items() if c.input_deps]
    edges: dict[str, set[str]] = {n: set() for n in ft}
    via = {}
    for k in conns:
        if k.start_element in edges and k.end_element in edges and \
                k.end_connector in comps[k.end_element].input_deps:
            edges[k.start_element].add(k.end_element)
            via.setdefault((k.start_element, k.end_element), str(k))
    order, state = [], {n: 0 for n in ft}

    def visit(n, stack):
        if state[n] == 2:
            return
        if state[n] == 1:
            cyc = stack[stack.index(n):] + [n]
            links = ", ".join(via[(a, b)] for a, b in zip(cyc, cyc[1:]))
            raise ConfigurationError([f"algebraic loop: {' -> '.join(cyc)} (via {links}); break it with a "
                                      "component whose outputs do not depend on its inputs at the same instant"])
        state[n] = 1
        for m in sorted(edges[n]):
            visit(m, stack + [n])
        state[n] = 2
        order.append(n)

    for n in ft:
        visit(n, [])
    order.reverse()
    return order, [n for n in comps if n not in edges]


def _signal_events(signals: tuple[Signal, ...], cols: list[int], t0: float, h: float,
                   n: int) -> tuple[SignalEvent, ...]:
    """Steps at which some signal changes value, k ascending.

    ``Signal.at(t0 + k h)`` is piecewise constant and its piece index non-decreasing in k, so the change
    points are found by bisection on k with ``Signal.at``'s own rule: exactly the values a per-step
    call would give, without a per-step call.
    """
    by_k: dict[int, list] = {}
    for s, c in zip(signals, cols):
        def piece(k, s=s):
            return bisect.bisect_right(s.times, t0 + k * h + 1e-12)

        k = 0
        while k < n:
            by_k.setdefault(k, []).append((c, s.at(t0 + k * h)))
            p, lo, hi = piece(k), k, n  # piece(lo) == p; find the first k with a later piece
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if piece(mid) > p:
                    hi = mid
                else:
                    lo = mid
            k = hi
    return tuple((k, tuple(v)) for k, v in sorted(by_k.items()))
