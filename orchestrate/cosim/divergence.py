"""The divergence check: a component whose outputs show that its numbers have run away stops the run.

The verdict is taken on every step of every component, whatever rate the rows are recorded at. The
check reads the exchange row of every grid instant, taken where the record takes its rows: from the
record itself when it holds a row per grid instant (the loop gains one comparison per step), else from
a ring of its own, into which the loop copies the row. The new rows are scanned with numpy after
``FIRST_SCAN`` instants, then after twice as many as were done, up to every ``SCAN_ROWS`` instants (a
component stepped at a rate it cannot take usually diverges at once: it is stopped early), before a
window of a streamed record is handed on, and at the end. A component
stepping every ``f`` grid instants publishes one new set of outputs per step, so its columns are read
at the instants ``k`` with ``k mod f = 0``: one value per step of it.

Each output has a *range* and a *scale* (:func:`output_ranges`): the range is the closed interval its
model says it stays in — the ``min``/``max`` its modelDescription declares, and for this project's FMUs
the bounds their cores state under the run's parameters (a projected estimate inside its parameter box,
a command inside its limit, :meth:`fmus.common.contract.Block.output_bounds`); the scale is the declared
``nominal`` (FMI's default 1 when none is declared), or the largest magnitude of a finite bound if that is
larger. An output *diverges* at a step of its component when its value there is

* non-finite; or
* outside its range (by more than ``BOUND_TOL`` of the range's size): the model broke its own statement;
* or — for an output whose range is not bounded on both sides (inside such a range an output is never
  diverging, whatever it does) — the end of a run of ``GROWTH_STEPS`` consecutive steps each of which
  multiplied its magnitude by more than ``GROWTH``, the first of them from at least ``FLOOR`` times its
  scale, ending beyond ``LIMIT`` times its scale: geometric growth from a value that counts to a value far
  beyond anything the output's scale allows. A signal growing from (near) zero, as an adaptive estimate
  starting at 0 does, is not counted below the floor, and a polynomial rise (a step response, t^3 from
  rest) does not keep doubling for that many steps.

Any of the three stops the run (``DivergenceError``); the rows kept end at the grid instant of the
verdict (rows recorded past it, before the scan saw it, are dropped: they are the diverged run's). After
any other failure the master scans the rows up to the failing instant and the exchange row there, so
that a component refusing a non-finite input names the component that produced it. Scheduled signals
are not checked (a non-finite value there is how a fault is injected on purpose).
"""
from __future__ import annotations

import ctypes
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fmus.common.contract import ParameterError
from fmus.registry import FMUS, core_class
from orchestrate.cosim.plan import Plan
from orchestrate.cosim.recorder import Recorder

__all__ = ["BOUND_TOL", "Divergence", "DivergenceError", "FLOOR", "GROWTH", "GROWTH_STEPS", "LIMIT", "Range",
           "FIRST_SCAN", "SCAN_ROWS", "Watch", "output_ranges"]

GROWTH = 2.0
GROWTH_STEPS = 8
FLOOR = 1e-3
LIMIT = 1e3
BOUND_TOL = 1e-9
SCAN_ROWS = 1024
FIRST_SCAN = 64
#: the growth of a whole run
RUN_GROWTH = GROWTH ** GROWTH_STEPS

log = logging.getLogger("orchestrate")


@dataclass(frozen=True)
class Range:
    """What an output's model says of its values: the closed range ``[lo, hi]`` (infinite sides where
    nothing is stated), where that range comes from, and its scale (see the module's docstring)."""

    lo: float = -math.inf
    hi: float = math.inf
    scale: float = 1.0
    #: "declared" (modelDescription min/max), "model" (the core's bounds under the run's parameters) or ""
    source: str = ""

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.lo) and math.isfinite(self.hi)


def _attr(v, name: str) -> float | None:
    """The variable's ``name`` attribute (min, max, nominal), its own or its declared type's, as a finite
    float; None when absent or not a finite number (``fmpy validate`` reports such a model description)."""
    x = getattr(v, name, None)
    if x is None and getattr(v, "declaredType", None) is not None:
        x = getattr(v.declaredType, name, None)
    try:
        x = None if x is None else float(x)
    except (TypeError, ValueError):
        x = None
    return x if x is not None and math.isfinite(x) else None


def _model_bounds(name: str, model: str, params: Mapping[str, object]) -> dict[str, tuple[float, float]]:
    """The bounds the core of our FMU ``model`` states for its outputs under ``params``; none (logged) if
    the core does not take these parameters (an FMU built from other sources than the running code)."""
    try:
        return core_class(model)(**params).output_bounds()
    except ParameterError as e:
        log.warning("%s: the divergence check uses only the declared ranges of its outputs (its core refuses "
                    "the parameters: %s)", name, e)
        return {}


def output_ranges(plan: Plan) -> dict[str, dict[str, Range]]:
    """component -> output -> its :class:`Range`, from the modelDescription and, for this project's
    FMUs, their cores' :meth:`~fmus.common.contract.Block.output_bounds` under the run's parameters."""
    out: dict[str, dict[str, Range]] = {}
    for name, b in plan.bindings.items():
        interface = plan.components[name]
        model = _model_bounds(name, interface.model_name, plan.parameters[name]) \
            if interface.model_name in FMUS else {}
        ranges = {}
        for o in b.outputs:
            v = interface.var(o)
            lo, hi, nominal = (_attr(v, a) if v is not None else None for a in ("min", "max", "nominal"))
            lo = -math.inf if lo is None else lo
            hi = math.inf if hi is None else hi
            if lo > hi:  # not a range: ignored (fmpy validate reports it)
                lo, hi = -math.inf, math.inf
            source = "declared" if math.isfinite(lo) or math.isfinite(hi) else ""
            if o in model:
                mlo, mhi = model[o]
                if mlo >= lo and mhi <= hi:
                    source = "model"
                lo, hi = max(lo, mlo), min(hi, mhi)
            finite = [abs(x) for x in (lo, hi) if math.isfinite(x)]
            scale = max([abs(nominal) if nominal else 1.0] + finite)
            ranges[o] = Range(lo, hi, scale, source)
        out[name] = ranges
    return out


@dataclass(frozen=True)
class Divergence:
    component: str
    output: str
    #: the grid instant of the step at which the verdict is reached
    tick: int
    time: float
    #: "non-finite", "beyond its range" or "growth"
    kind: str
    value: float
    range: Range


class DivergenceError(RuntimeError):
    """A component diverged (the run is stopped); ``failure`` is what ``failure.json`` holds and
    ``divergence`` the verdict."""

    def __init__(self, failure: dict, divergence: Divergence):
        self.failure, self.divergence = failure, divergence
        super().__init__(failure["message"])


@dataclass(frozen=True, eq=False)
class _Group:
    """The outputs of the components stepping every ``factor`` grid instants, checked together."""

    factor: int
    cols: np.ndarray
    #: ``cols`` as a slice when they are contiguous (one component block of the row: no copy)
    sel: slice | np.ndarray
    names: list[tuple[str, str]]
    ranges: list[Range]
    lo: np.ndarray
    hi: np.ndarray
    #: the columns checked for growth (range not bounded on both sides), indices into ``cols``
    free: np.ndarray
    floor: np.ndarray
    limit: np.ndarray


class Watch:
    """The divergence check of one run (see the module's docstring). ``record``: the run's record, read
    in place when it holds a row per grid instant. Else the loop copies the exchange row of grid instant
    ``k`` into ``rows[k - base]``. It calls :meth:`scan` when ``k + 1 == scan_at``."""

    def __init__(self, plan: Plan, cur: ctypes.Array, ranges: Mapping[str, Mapping[str, Range]] | None = None,
                 record: Recorder | None = None):
        self.t0, self.h, self.record_every = plan.start_time, plan.step_size, plan.record_every
        self.base_step = plan.step_size * plan.base_every
        self.rates = {n: 1.0 / (plan.step_size * plan.factor(n)) for n in plan.order}
        ranges = output_ranges(plan) if ranges is None else ranges
        by_factor: dict[int, list] = {}
        for name, b in plan.bindings.items():
            for j, o in enumerate(b.outputs):
                by_factor.setdefault(plan.factor(name), []).append((b.offset + j, name, o, ranges[name][o]))
        self.groups = []
        for f, cols in sorted(by_factor.items()):
            rs = [r for _, _, _, r in cols]
            tol = np.array([BOUND_TOL * (r.hi - r.lo if r.bounded else r.scale) if r.source else 0.0 for r in rs])
            free = np.array([i for i, r in enumerate(rs) if not r.bounded], dtype=int)
            scale = np.array([r.scale for r in rs])[free]
            idx = np.array([c for c, _, _, _ in cols])
            contiguous = len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx)))
            sel = slice(int(idx[0]), int(idx[0]) + len(idx)) if contiguous else idx
            self.groups.append(_Group(f, idx, sel, [(n, o) for _, n, o, _ in cols], rs,
                                      np.array([r.lo for r in rs]) - tol, np.array([r.hi for r in rs]) + tol,
                                      free, FLOOR * scale, LIMIT * scale))
        #: per group: the magnitude of each free output at its component's last step checked, and the
        #: number of consecutive growing steps that ended there
        self.prev = [np.zeros(len(g.free)) for g in self.groups]
        self.run = [np.zeros(len(g.free), dtype=int) for g in self.groups]
        #: the record read in place, or None
        self.record = record if record is not None and plan.record_every == 1 else None
        self.data = np.zeros((SCAN_ROWS if self.record is None else 0, len(cur)))
        #: the ring as ctypes rows of the type of ``cur`` (copying a row in is one memory copy); None when
        #: the record is read in place
        self.rows = (type(cur) * SCAN_ROWS).from_buffer(self.data) if len(cur) and self.record is None else None
        #: whether there is anything to check (no outputs, no signals: nothing)
        self.active = len(cur) > 0
        #: the grid instant held in ``data[0]``
        self.base = 0
        #: the number of grid instants done at which the loop calls :meth:`scan`
        self.scan_at = FIRST_SCAN

    def scan(self, done: int) -> tuple[int, int]:
        """Check the grid instants ``base`` .. ``done - 1`` of the ring and start it again at ``done``;
        the new ``(base, scan_at)``. Raises :class:`DivergenceError` at the first divergence."""
        d = self._scan(self._held(done), self.base)
        if d is not None:
            raise DivergenceError(self.failure(d, [], reached=self.t0 + done * self.h), d)
        self.base, self.scan_at = done, done + min(SCAN_ROWS, max(FIRST_SCAN, done))
        return self.base, self.scan_at

    def _held(self, done: int) -> np.ndarray:
        """The rows of the grid instants ``base`` .. ``done - 1``."""
        if self.record is None:
            return self.data[:max(done - self.base, 0)]
        r = self.record
        return r.data[self.base - r.base:max(done - r.base, self.base - r.base)]

    def _scan(self, block: np.ndarray, first: int, carry: bool = True) -> Divergence | None:
        """The earliest divergence in ``block`` (grid instants ``first``, ``first + 1``, ...), or None;
        ``carry``: keep the growth runs at the block's end (False for a look not followed by more steps).

        Per group, two reductions over the block (each output's largest and smallest value) rule out
        all three kinds at once in the common case; the rows are looked at one by one only where they
        do not, and for the growth runs of the last ``GROWTH_STEPS`` steps, which the next block continues."""
        best = None
        if not len(block):
            return None
        with np.errstate(invalid="ignore", over="ignore"):
            for gi, g in enumerate(self.groups):
                phase = (-first) % g.factor
                x = block[phase::g.factor, g.sel]
                if not len(x):
                    continue
                top, bottom = x.max(axis=0), x.min(axis=0)  # NaN propagates through both
                if not (np.isfinite(top).all() and np.isfinite(bottom).all()):
                    i, j = np.argwhere(~np.isfinite(x))[0]
                    best = self._earlier(best, g, i, j, phase, first, "non-finite", x[i, j])
                if (bottom < g.lo).any() or (top > g.hi).any():
                    i, j = np.argwhere((x < g.lo) | (x > g.hi))[0]
                    best = self._earlier(best, g, i, j, phase, first, "beyond its range", x[i, j])
                if not len(g.free):
                    continue
                hi_f, lo_f = top[g.free], bottom[g.free]
                peak = np.fmax(np.abs(hi_f), np.abs(lo_f))
                # a run of the block's own ends beyond the limit, GROWTH ** GROWTH_STEPS times the smallest
                # magnitude in the block (0 when the output changes sign); or continues a run of the last one
                least = np.where(hi_f * lo_f > 0.0, np.fmin(np.abs(hi_f), np.abs(lo_f)), 0.0)
                over = np.flatnonzero((peak > g.limit) & ((peak > RUN_GROWTH * least) | (self.run[gi] > 0)))
                if len(over):  # a growth verdict is possible in these columns: every step of the block
                    mag = np.abs(x[:, g.free[over]])
                    run = _runs(mag, self.prev[gi][over], self.run[gi][over], g.floor[over])
                    hit = (run >= GROWTH_STEPS) & (mag > g.limit[over])
                    if hit.any():
                        i, jo = np.argwhere(hit)[0]
                        j = g.free[over[jo]]
                        best = self._earlier(best, g, i, j, phase, first, "growth", x[i, j])
                if carry:  # the runs at the block's end (capped), from its last steps only
                    tail = len(x) > GROWTH_STEPS
                    mag = np.abs(x[-GROWTH_STEPS - 1:, g.free])
                    before = mag[0] if tail else self.prev[gi]
                    mag = mag[1:] if tail else mag
                    run = _runs(mag, before, np.zeros_like(self.run[gi]) if tail else self.run[gi], g.floor)
                    self.run[gi] = np.minimum(run[-1], GROWTH_STEPS)
                    self.prev[gi] = mag[-1]
        return best

    def _earlier(self, best: Divergence | None, g: _Group, i: int, j: int, phase: int, first: int, kind: str,
                 value: float) -> Divergence:
        tick = first + phase + int(i) * g.factor
        if best is not None and best.tick <= tick:
            return best
        return Divergence(*g.names[j], tick, self.t0 + tick * self.h, kind, float(value), g.ranges[j])

    def rows_through(self, d: Divergence) -> int:
        """The recorded rows at or before the instant of ``d``."""
        return d.tick // self.record_every + 1

    def failure(self, d: Divergence, log_messages: list[str], then: str | None = None,
                reached: float | None = None, rows_done: int | None = None) -> dict:
        """What ``failure.json`` holds for ``d``; ``then``: the failure it caused, when one did;
        ``reached``: the time the run had reached when the verdict was taken; ``rows_done``: the rows
        recorded by then, when fewer than those up to the verdict (a step failing at its instant)."""
        r = d.range
        if d.kind == "non-finite":
            what = f"output '{d.output}' became non-finite ({d.value})"
        elif d.kind == "beyond its range":
            whose = "its modelDescription declares" if r.source == "declared" else "its model keeps it in"
            what = f"output '{d.output}' = {d.value:.6g} is outside [{r.lo:g}, {r.hi:g}], the range {whose}"
        else:
            what = (f"output '{d.output}' grew more than {GROWTH:g}x per step for {GROWTH_STEPS} steps, to "
                    f"{d.value:.6g} (beyond {LIMIT:g} x its scale {r.scale:g})")
        rate = self.rates[d.component]
        base = 1.0 / self.base_step
        if abs(rate - base) <= 1e-9 * base:
            hint = (f"it steps at the base rate {base:g} Hz: a stiff component stepped once per communication step "
                    f"can diverge; step it at a finer rate, e.g. --rate {d.component}={10 * base:g}")
        else:
            hint = f"it steps at {rate:g} Hz; a finer rate may help, e.g. --rate {d.component}={10 * rate:g}"
        rows = self.rows_through(d) if rows_done is None else min(self.rows_through(d), rows_done)
        last_row = self.t0 + (rows - 1) * self.record_every * self.h
        message = (f"{d.component}: diverged at t = {d.time:.6g} s: {what}; the run is stopped, the rows kept end "
                   f"at t = {last_row:.6g} s; {hint}" + (f" (then {then})" if then else ""))
        out = {"component": d.component, "call": "fmi2DoStep", "time_s": d.time, "message": message,
               "last_log_messages": log_messages}
        out["divergence"] = {"output": d.output, "kind": d.kind, "rate_hz": rate,
                             "value": d.value if np.isfinite(d.value) else str(d.value),
                             "range": [_json(r.lo), _json(r.hi)], "scale": r.scale,
                             "rows_kept": rows, "last_row_s": last_row,
                             "reached_s": d.time if reached is None else reached}
        return out

    def post_mortem(self, done: int, cur: np.ndarray, t: float) -> Divergence | None:
        """The earliest divergence in the ring up to grid instant ``done`` (excluded) and then in ``cur``,
        the exchange row at ``t``, the failing instant; None if there is none."""
        d = self._scan(self._held(done), self.base)
        if d is not None:
            return d
        for g in self.groups:
            x = cur[g.cols]
            bad = ~np.isfinite(x) | (x < g.lo) | (x > g.hi)
            if bad.any():
                j = int(np.argmax(bad))
                return Divergence(*g.names[j], done, t, "non-finite" if not np.isfinite(x[j]) else
                                  "beyond its range", float(x[j]), g.ranges[j])
        return None


def _runs(mag: np.ndarray, prev: np.ndarray, run: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """The number of consecutive growing steps ending at each row of ``mag`` (magnitudes, one row per
    step); ``prev``: the magnitudes at the step before the first row, ``run``: the count ending there."""
    before = np.vstack([prev[None, :], mag[:-1]])
    grows = (mag > GROWTH * before) & (before >= floor)
    n = np.arange(len(mag))[:, None]
    last_stop = np.maximum.accumulate(np.where(grows, -1, n), axis=0)
    return np.where(last_stop >= 0, n - last_stop, n + 1 + run[None, :])


def _json(x: float) -> float | str:
    return x if math.isfinite(x) else str(x)
