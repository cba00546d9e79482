"""Finding the component whose outputs diverge, from the recorded rows.

A component *diverges* when one of its outputs becomes non-finite, or grows in magnitude by more than
``GROWTH`` times per step of that component for ``GROWTH_STEPS`` steps in a row, ending above ``FLOOR``
and above ``GROWTH`` times the largest magnitude that output had before the growth began. The last
condition keeps a signal that passes near zero and comes back (an acceleration at a stick-slip
transition grows tenfold per step for three steps back to values it had before) from counting. The master scans the rows
while they are recorded, every ``SCAN_ROWS`` rows (numpy on a block of rows: nothing is added to the
per-step calls), and stops the run at the first divergence; after any other failure it scans the rows so
far and the exchange row of the failing instant, so that a component refusing a non-finite input names
the component that produced it. A divergence found by the scan stops the run within ``SCAN_ROWS`` rows
of it (at the next scan); the rows until then are kept. Scheduled signals are not scanned (a non-finite value there is how a
fault is injected on purpose).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from orchestrate.engine.plan import Plan

__all__ = ["Divergence", "DivergenceError", "Watch", "GROWTH", "GROWTH_STEPS", "FLOOR", "SCAN_ROWS"]

GROWTH = 10.0
GROWTH_STEPS = 3
FLOOR = 1e-6
SCAN_ROWS = 1024


@dataclass(frozen=True)
class Divergence:
    component: str
    output: str
    #: index of the first diverging row of the record
    row: int
    time: float
    #: "non-finite" or "growth"
    kind: str
    value: float


class DivergenceError(RuntimeError):
    """A component diverged (the run is stopped); ``failure`` is what ``failure.json`` holds."""

    def __init__(self, failure: dict):
        self.failure = failure
        super().__init__(failure["message"])


class Watch:
    """The divergence scan of one plan's record (see the module's docstring)."""

    def __init__(self, plan: Plan):
        self.t0, self.dt = plan.start_time, plan.record_step
        self.base_step = plan.step_size * plan.base_every
        self.rates = {n: 1.0 / (plan.step_size * plan.factor(n)) for n in plan.order}
        by_stride: dict[int, list] = {}
        for name, b in plan.bindings.items():
            f, r = plan.factor(name), plan.record_every
            # one value per step of the component: rows of a slower one repeat its held outputs
            stride = f // r if f > r and f % r == 0 else 1
            for j, out in enumerate(b.outputs):
                by_stride.setdefault(stride, []).append((b.offset + j, name, out))
        #: (stride, columns, (component, output) of each column): the columns scanned together
        self.groups = [(stride, np.array([c for c, _, _ in cols]), [(n, o) for _, n, o in cols])
                       for stride, cols in sorted(by_stride.items())]
        #: rows of context a scan needs before the rows it looks at
        self.context = GROWTH_STEPS * max((g[0] for g in self.groups), default=1)
        #: the largest magnitude of each scanned column in the rows before the next scan's block
        self.peak = [np.zeros(len(cols)) for _, cols, _ in self.groups]

    def scan(self, rows: np.ndarray, first: int, peak: list | None = None) -> Divergence | None:
        """The earliest divergence in ``rows`` (the record's rows ``first``, ``first + 1``, ...), or None.

        ``peak``: each column's largest magnitude before ``rows`` (updated with every row but the last
        ``context``, which the next block starts with); None: none known. Every test is first made on
        the whole block at once (the common case: nothing found); the columns are looked at one by one
        only when something is."""
        best = None
        with np.errstate(invalid="ignore", over="ignore"):
            mag_all = np.abs(rows)
            finite_cols = np.isfinite(mag_all).all(axis=0)
            for g, (stride, cols, names) in enumerate(self.groups):
                before = peak[g] if peak is not None else np.zeros(len(cols))
                if not finite_cols[cols].all():
                    block = rows[:, cols]
                    i, j = np.argwhere(~np.isfinite(block))[0]
                    best = _earlier(best, Divergence(*names[j], first + i, self._t(first + i), "non-finite",
                                                     float(block[i, j])))
                if peak is not None and len(rows) > self.context:
                    done = np.fmax.reduce(mag_all[:len(rows) - self.context], axis=0)[cols]
                    peak[g] = np.fmax(before, np.where(np.isfinite(done), done, 0.0))
                phase = (-first) % stride
                mag = mag_all[phase::stride]
                if len(mag) <= GROWTH_STEPS:
                    continue
                grows = (mag[1:] > GROWTH * mag[:-1]) & (mag[1:] > FLOOR)
                m = len(grows) - GROWTH_STEPS + 1
                run = grows[:m].copy()
                for d in range(1, GROWTH_STEPS):
                    run &= grows[d:m + d]
                if not run.any(axis=0)[cols].any():
                    continue
                mag, run = mag[:, cols], run[:, cols]
                prior = np.fmax(before, np.fmax.accumulate(mag, axis=0))  # largest magnitude up to each row
                run &= mag[GROWTH_STEPS:] > GROWTH * prior[:m]  # beyond anything before the growth began
                if run.any():
                    i, j = np.argwhere(run)[0]
                    row = first + phase + (i + GROWTH_STEPS) * stride
                    best = _earlier(best, Divergence(*names[j], row, self._t(row), "growth",
                                                     float(rows[row - first, cols[j]])))
        return best

    def _t(self, row: int) -> float:
        return self.t0 + row * self.dt

    def failure(self, d: Divergence, log_messages: list[str], then: str | None = None) -> dict:
        """What ``failure.json`` holds for ``d``; ``then``: the failure it caused, when one did."""
        what = (f"output '{d.output}' became non-finite ({d.value})" if d.kind == "non-finite" else
                f"output '{d.output}' grew more than {GROWTH:g}x per step for {GROWTH_STEPS} steps (to {d.value:.6g})")
        rate = self.rates[d.component]
        base = 1.0 / self.base_step
        if abs(rate - base) <= 1e-9 * base:
            hint = (f"it steps at the base rate {base:g} Hz: a stiff component stepped once per communication step "
                    f"can diverge; step it at a finer rate, e.g. --rate {d.component}={10 * base:g}")
        else:
            hint = f"it steps at {rate:g} Hz; a finer rate may help, e.g. --rate {d.component}={10 * rate:g}"
        message = f"{d.component}: diverged at t = {d.time:.6g} s: {what}; the run is stopped; {hint}" + \
            (f" (then {then})" if then else "")
        out = {"component": d.component, "call": "fmi2DoStep", "time_s": d.time, "message": message,
               "last_log_messages": log_messages}
        out["divergence"] = {"output": d.output, "kind": d.kind, "rate_hz": rate,
                             "value": d.value if np.isfinite(d.value) else str(d.value)}
        return out

    def check(self, rows: np.ndarray, first: int) -> None:
        """Raise :class:`DivergenceError` at the first divergence in ``rows`` (record rows ``first`` on)."""
        d = self.scan(rows, first, self.peak)
        if d is not None:
            raise DivergenceError(self.failure(d, []))

    def post_mortem(self, rows: np.ndarray, first: int, cur: np.ndarray, t: float) -> Divergence | None:
        """The earliest divergence in ``rows`` and then ``cur``, the exchange row at ``t`` (the failing
        instant), or None."""
        d = self.scan(np.vstack([rows, cur[None, :]]), first)
        if d is not None and d.row == first + len(rows):
            d = Divergence(d.component, d.output, d.row, t, d.kind, d.value)
        return d


def _earlier(a: Divergence | None, b: Divergence) -> Divergence:
    return b if a is None or b.row < a.row else a
