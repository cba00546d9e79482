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
"""
from __future__ import annotations

import bisect
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from orchestrate.engine.checks import check, parameters_of
from orchestrate.engine.components import Binding, Interface
from orchestrate.engine.files import extract_ssp
from orchestrate.engine.types import ConfigurationError, RunConfig, Signal
from orchestrate.ssp import Connection, SystemStructure

__all__ = ["Plan", "SignalEvent", "build_plan"]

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
    events: tuple[SignalEvent, ...]
    start_time: float
    step_size: float
    n_steps: int
    jacobi: bool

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
    columns = [f"{n}.{o}" for n, c in comps.items() for o in c.outputs] + [s.target for s in config.signals]
    col = {name: i for i, name in enumerate(columns)}
    bindings, offset = {}, 0
    for name, c in comps.items():
        ins = [k for k in system.connections if k.end_element == name]
        sig = [s for s in config.signals if s.component == name]
        routes = [(i, col[f"{k.start_element}.{k.start_connector}"], k.factor, k.offset) for i, k in enumerate(ins)]
        routes += [(len(ins) + i, col[s.target], 1.0, 0.0) for i, s in enumerate(sig)]
        bindings[name] = Binding(inputs=tuple([k.end_connector for k in ins] + [s.input for s in sig]),
                                 outputs=c.outputs, offset=offset, routes=tuple(routes))
        offset += len(c.outputs)
    t0, h, n = config.start_time, config.step_size, config.n_steps
    return Plan(components=comps, parameters={c.name: parameters_of(c, overrides) for c in system.components},
                feedthrough=tuple(feedthrough), others=tuple(others), columns=tuple(columns), bindings=bindings,
                events=_signal_events(config.signals, [col[s.target] for s in config.signals], t0, h, n),
                start_time=t0, step_size=h, n_steps=n, jacobi=config.scheme == "jacobi")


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
