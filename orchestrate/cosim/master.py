"""The fixed-step co-simulation master: a flat SSP system of FMI 2.0 co-simulation FMUs, along its phases.

check and plan (every problem at once, :mod:`orchestrate.cosim.plan`) → instantiate → set parameters →
initialize → loop → terminate and free (always, in ``finally``). Time comes from the step count,
t_k = t0 + k h. A failure after the plan becomes ``Result.failure`` (what ``failure.json`` holds), with
the rows recorded so far.

Row k (k < N) is the exchange row at t_k as the step from t_k used it. After the last step, row N is the
exchange row at the stop time T = t_N: every component that is not feed-through (plant, trajectory,
estimator) has been stepped to T, so its outputs are its state at T; each feed-through component
(controller) is then given its inputs at T and read, without a step, in dependency order, so its outputs
are the ones it would apply from T (what a set→get host such as ecos records there). The scheduled
signals keep their last values.
Indices (spec §7) are computed on the steps' sampling instants, rows 0 .. N-1.

Multi-rate runs (components at their own rates, or rows recorded at another rate than the grid's) step on
the grid of the plan; what each component reads at which instant is stated in
:mod:`orchestrate.cosim.plan`. One loop serves both: a single-rate plan is one phase, every component due
at every instant.

SIGINT (and SIGTERM under the command line) stops a run between two steps, never inside a component's
call (:mod:`orchestrate.cosim.interrupt`): the result keeps the rows before that step and its failure,
of component ``master``, says "interrupted at t = …" and carries the signal's number.

Components are backed by FMUs (``backend="fmu"``), or — for this project's own FMUs — by the very same
core objects in-process (``backend="core"``), with identical wiring and ordering.
"""
from __future__ import annotations

import ctypes
import gc
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from orchestrate.cosim import compiled
from orchestrate.cosim.components import Component, FmiLogger, make_component
from orchestrate.cosim.divergence import Divergence, DivergenceError, Watch
from orchestrate.cosim.interrupt import Interrupted, run_scope
from orchestrate.cosim.plan import Plan, build_plan
from orchestrate.cosim.recorder import Recorder
from orchestrate.cosim.types import ConfigurationError, OutputError, Result, RunConfig, SimulationError
from orchestrate.ssp import SSPError, SystemStructure

__all__ = ["Master"]

log = logging.getLogger("orchestrate")


@dataclass
class _Progress:
    """Where the run is (what a failure report names) and when its loop ran."""

    t: float
    phase: str = "load"
    component: str | None = None
    rows: int = 0
    steps: int = 0
    #: grid steps done (= ``steps`` unless rows are recorded at a coarser rate than the grid's)
    ticks: int = 0
    loop0: float | None = None
    loop1: float | None = None
    cpu0: float | None = None
    cpu1: float | None = None


class Master:
    """Runs one system. ``parameters``: component -> {name: value} applied on top of the .ssd bindings;
    ``ssp_archive``: the .ssp the system was read from, when its FMUs are inside it."""

    def __init__(self, system: SystemStructure, config: RunConfig,
                 parameters: Mapping[str, Mapping[str, object]] | None = None, ssp_archive: Path | None = None):
        self.system, self.config = system, config
        self.overrides = parameters or {}
        self.ssp_archive = ssp_archive

    def plan(self) -> Plan:
        """The checked plan of this run (raises ConfigurationError listing every problem)."""
        return build_plan(self.system, self.config, self.overrides, self.ssp_archive)

    def run(self, plan: Plan | None = None) -> Result:
        """Run along the phases; ``plan``: this master's :meth:`plan`, when the caller needed it first."""
        cfg = self.config
        logger = FmiLogger(cfg.verbose_fmu_log)
        at = _Progress(cfg.start_time)
        comps: dict[str, Component] = {}
        live: list[Component] = []
        recorder: Recorder | None = None
        columns: list[str] = []
        stamps = None
        failure = None
        wall0 = time.perf_counter()
        with run_scope() as stop:
            try:
                if plan is None:
                    plan = self.plan()
                if not cfg.streaming:
                    _check_memory(plan, cfg)
                _check(stop)
                comps = {name: make_component(name, i, cfg.backend, logger) for name, i in plan.components.items()}
                _start(plan, comps, live, at, stop)
                columns = list(plan.columns)
                cur = _join(plan, comps, at)
                recorder = Recorder(cur, plan.n_records + cfg.stop_row, cfg.window_steps, cfg.on_window,
                                    cfg.on_progress, cfg.progress_rows)
                watch = Watch(plan, cur, record=recorder)
                stamps = np.empty(plan.n_steps) if cfg.record_step_times else None
                at.phase = "fmi2DoStep"
                _loop(plan, comps, cur, recorder, watch, stamps, at, cfg, stop)
            except (ConfigurationError, SSPError):
                raise
            except Exception as e:  # noqa: BLE001 - every runtime failure becomes a recorded failure
                failure = _failure(e, at, comps, logger)
                if isinstance(e, DivergenceError):
                    _end_rows_at(watch, e.divergence, at)
                elif recorder is not None and not isinstance(e, (Interrupted, OutputError)):
                    failure = _diverged_first(watch, at, cur, failure, logger)
            finally:
                _teardown(live)
            if stop and failure is None:  # a signal during the teardown: the run is whole, but was stopped
                failure = _failure(Interrupted(stop[0]), at, comps, logger)
        data = recorder.finish(at.rows) if recorder is not None else np.empty((0, len(columns)))
        wall = time.perf_counter() - wall0
        record_step = plan.record_step if plan is not None else cfg.step_size
        times = cfg.start_time + np.arange(0 if cfg.streaming else at.rows) * record_step
        step_wall = np.diff(np.concatenate(([at.loop0], stamps[:at.ticks]))) if stamps is not None else None
        return Result(times, columns, data, at.steps, wall, failure, {n: logger.messages(n) for n in comps},
                      loop_s=(at.loop1 - at.loop0) if at.loop0 is not None else None,
                      loop_cpu_s=(at.cpu1 - at.cpu0) if at.cpu1 is not None else None, step_wall=step_wall)



def _check_memory(plan: Plan, cfg: RunConfig) -> None:
    """Refuse, before anything runs, a record in memory larger than ``cfg.memory_limit``."""
    rows = plan.n_records + cfg.stop_row
    size = rows * len(plan.columns) * 8
    if size > cfg.memory_limit:
        raise ConfigurationError([
            f"the record of this run would take {size / 1e9:.3g} GB in memory ({rows} rows of {len(plan.columns)} "
            f"signals), above the limit of {cfg.memory_limit / 1e9:.3g} GB: give an output folder (out=, on the "
            "command line --out) to stream the results to disk, or stream them (RunConfig.window_steps and "
            "on_window)"])


def _check(stop: list[int]) -> None:
    """Raise :class:`Interrupted` if a signal asked the run to stop."""
    if stop:
        raise Interrupted(stop[0])


def _start(plan: Plan, comps: Mapping[str, Component], live: list[Component], at: _Progress,
           stop: list[int]) -> None:
    """Instantiate every component (``live`` lists those to free), set its parameters, initialize; a stop
    request is honoured between two components' calls."""
    at.phase = "fmi2Instantiate"
    for name, c in comps.items():
        at.component = name
        c.instantiate()
        live.append(c)
        at.component = None
        _check(stop)
    at.phase = "fmi2SetReal/String (parameters)"
    for name, params in plan.parameters.items():
        at.component = name
        comps[name].set_parameters(params)
        at.component = None
        _check(stop)
    at.phase = "fmi2ExitInitializationMode"
    for name in plan.order:
        at.component = name
        comps[name].initialize(plan.start_time, plan.stop_time)
        at.component = None
        _check(stop)


def _join(plan: Plan, comps: Mapping[str, Component], at: _Progress) -> ctypes.Array:
    """The exchange row, every component bound to it and its outputs at t0 read into it.

    The feed-through components' outputs at t0 depend on their inputs at t0: after every component's
    initial outputs (and the signals' values at t0) are in the row, each of them, in dependency order, is
    given its inputs and read again, without a step. The first step computes the same values again
    (Gauss–Seidel); under Jacobi they are what the others read in the first step, as under libcosim,
    which propagates the initial values the same way during initialization.
    """
    cur = (ctypes.c_double * len(plan.columns))()
    for name, c in comps.items():
        c.bind(plan.bindings[name], cur)
    for name, c in comps.items():
        at.component = name
        c.get_outputs()
    if plan.events and plan.events[0][0] == 0:
        for j, v in plan.events[0][1]:
            cur[j] = v
    for name in plan.feedthrough:
        at.component = name
        comps[name].sample()
    at.component = None
    return cur


def _failure(e: Exception, at: _Progress, comps: Mapping[str, Component], logger: FmiLogger) -> dict:
    """What ``failure.json`` holds for the exception ``e`` raised where ``at`` says."""
    if at.loop0 is not None and at.loop1 is None:
        at.loop1 = time.perf_counter()
    if isinstance(e, DivergenceError):  # the master stopped the run: a component's outputs diverged
        failure = dict(e.failure, last_log_messages=logger.messages(e.failure["component"]))
        log.error("%s", failure["message"])
        return failure
    if isinstance(e, Interrupted):  # the master stopped, between two components' calls: no component failed
        message = f"interrupted at t = {at.t:.6g} s ({e.name}); the rows before it are kept"
        log.error("master: %s", message)
        return {"component": "master", "call": e.name, "time_s": at.t, "message": message,
                "last_log_messages": [], "signal": e.signum}
    if isinstance(e, OutputError):  # the results could not be written: the disk, not a component, failed
        message = f"writing the results failed at t = {at.t:.6g} s: {e}; the rows before it are kept"
        log.error("master: %s", message)
        return {"component": "master", "call": "write results", "time_s": at.t, "message": message,
                "last_log_messages": []}
    name = getattr(e, "component", None) or at.component or "?"
    if getattr(e, "status", None) == 4 and name in comps:  # fmi2Fatal
        comps[name].fatal = True
    message = str(e)
    if isinstance(e, MemoryError):  # its text is usually empty: say what ran out, and where
        message = f"the process ran out of memory in this call (MemoryError{': ' if message else ''}{message})"
    err = SimulationError(name, getattr(e, "function", None) or at.phase, at.t, message, logger.messages(name))
    log.error("%s", err)
    return err.as_dict()


def _end_rows_at(watch: Watch, d: Divergence, at: _Progress) -> None:
    """Keep the rows up to the instant of the divergence ``d`` (those after it were recorded before the
    check saw them: they are the diverged run's)."""
    at.rows = min(at.rows, watch.rows_through(d))
    at.steps = min(at.steps, at.rows)


def _diverged_first(watch: Watch, at: _Progress, cur: ctypes.Array, failure: dict, logger: FmiLogger) -> dict:
    """``failure``, or — when a component's outputs had diverged by then (a component refusing a non-finite
    input, say) — the divergence of that component, naming the failure it caused; the rows then end at
    the instant of the divergence."""
    d = watch.post_mortem(at.ticks, np.frombuffer(cur, dtype=np.float64), at.t)
    if d is None:
        return failure
    then = f"{failure['component']}: {failure['call']} failed at t = {failure['time_s']:.6g} s"
    out = watch.failure(d, logger.messages(d.component), then, reached=failure["time_s"], rows_done=at.rows)
    _end_rows_at(watch, d, at)
    log.error("%s", out["message"])
    return out


def _divisors(n: int) -> list[int]:
    small = [d for d in range(1, math.isqrt(n) + 1) if n % d == 0]
    return sorted(set(small + [n // d for d in small]))


def _phases(plan: Plan, comps: Mapping[str, Component]) -> tuple[int, dict[int, tuple[list, ...]]]:
    """P (the largest factor, a multiple of every other: the factors nest) and the calls of each grid
    instant k, by gcd(k, P): a component of factor f (a divisor of P) is due at k when f divides k, that is
    when f divides gcd(k, P); one entry per divisor of P, not per instant, so the plan's memory does not
    grow with the rates' ratio. For each entry: (publish, load, first, second, post); see :func:`_loop`.

    Each is composed of the components' three verbs: ``publish`` lists ``(name, get_outputs)``, ``load`` and
    ``second`` ``(name, set_inputs)``, ``first`` and ``post`` the steps ``(name, set_inputs or None,
    do_step, h, get_outputs or None)``. A verb with nothing to exchange (no inputs, no outputs) is left out.
    """
    period = max(plan.factor(n) for n in plan.order)

    def setter(n: str):
        return comps[n].set_inputs if plan.bindings[n].inputs else None

    def getter(n: str):
        return comps[n].get_outputs if plan.bindings[n].outputs else None

    # A component of factor > 1 publishes its outputs when its step ends, not when it is taken; except,
    # under Gauss–Seidel, a feed-through one: the components after it read them at once.
    def deferred(n: str) -> bool:
        return plan.factor(n) > 1 and (plan.jacobi or n in plan.others)

    def step(n: str, set_first: bool):
        return (n, setter(n) if set_first else None, comps[n].do_step, plan.step_size * plan.factor(n),
                None if deferred(n) else getter(n))

    phases = {}
    for p in _divisors(period):
        due = [n for n in plan.order if p % plan.factor(n) == 0]
        ft = [n for n in plan.feedthrough if n in due]
        st = [n for n in plan.others if n in due]
        # components whose step ended at this instant, and whose outputs were not read when it was taken
        publish = [(n, getter(n)) for n in due if deferred(n) and getter(n) is not None]
        if plan.jacobi:  # every input from the last exchange, set before anything steps
            load = [(n, setter(n)) for n in ft + st if setter(n) is not None]
            first = [step(n, set_first=False) for n in ft]
            second = []
        else:
            load = []
            first = [step(n, set_first=True) for n in ft]
            second = [(n, setter(n)) for n in st if setter(n) is not None]
        post = [step(n, set_first=False) for n in st]
        phases[p] = (publish, load, first, second, post)
    return period, phases


def _loop(plan: Plan, comps: Mapping[str, Component], cur: ctypes.Array, recorder: Recorder, watch: Watch,
          stamps: np.ndarray | None, at: _Progress, cfg: RunConfig, stop: list[int]) -> None:
    """Grid instants 0 .. n-1 of the plan, then (``cfg.stop_row``) the row at the stop time; ``at`` is left at
    the failing instant and component on an exception. A signal recorded in ``stop`` ends the loop before
    the next instant. A single-rate plan has one phase, every component due at every instant.

    At grid instant k, with the calls of its phase gcd(k, P) (:func:`_phases`): the outputs of the steps that
    end at t_k are read into the exchange (``publish``); Jacobi: every due component sets its inputs
    (``load``), the due feed-through components step (``first``), row k / r is recorded when r divides k, the
    other due components step (``post``); Gauss–Seidel: the due feed-through components set their inputs,
    step and get their outputs in topological order (``first``), the other due components set their inputs
    (``second``), the row is recorded, they step (``post``). A component stepping at every grid instant
    gets its outputs right after its step (all of them, single-rate).

    The instants run in stretches between the instants this function handles itself: a signal event (its
    values enter the row before the instant's calls), a divergence scan and a hand-on of the record (after
    the instant's calls). A stretch runs in the stepper :func:`_stepper` chooses: the compiled loop when
    every component is an FMU (:mod:`orchestrate.cosim.compiled`), else :class:`_PythonSteps`, the
    reference, which makes the same calls in Python.

    The divergence check (``watch``) reads every grid instant's exchange row, taken where the record takes
    one: in the record itself, or (rows at another rate than the grid's) in its own ring, copied there;
    it scans them every ``SCAN_ROWS`` instants, before a window of the record is handed on, and at the
    end (:mod:`orchestrate.cosim.divergence`).
    """
    t0, h, n, every = plan.start_time, plan.step_size, plan.n_steps, plan.record_every
    period, phases = _phases(plan, comps)
    steps = _stepper(plan, comps, cfg, period, phases, cur, recorder, watch, stamps, stop)
    rec = recorder.rows
    base, flush_at = recorder.base, recorder.flush_at
    ring, ring_base, scan_at = watch.rows, watch.base, watch.scan_at
    if not watch.active:  # no outputs, no signals: nothing to check
        scan_at = -1
    clock = time.perf_counter
    ev_iter = iter(plan.events)
    next_ev, ev_values = next(ev_iter, (n, ()))
    k, current, t, rows_done, k_done = 0, None, t0, 0, 0
    # Everything allocated so far (modules, FMU instances, buffers) lives for the whole run: moved out of
    # the collector's view, the cyclic GC's periodic full passes during the loop only scan what the loop
    # itself allocates, not every object of the run.
    gc.freeze()
    try:
        at.cpu0 = time.process_time()
        at.loop0 = clock()
        while k < n:
            t = t0 + k * h
            if stop:
                raise Interrupted(stop[0])
            if k == next_ev:
                for j, v in ev_values:
                    cur[j] = v
                next_ev, ev_values = next(ev_iter, (n, ()))
            # the stretch ends before the next event, or after the instant a scan or a hand-on follows
            end = max(k + 1, min(next_ev, (flush_at - 1) * every + 1, scan_at if scan_at > k else n))
            steps.run(k, end, base, ring_base)
            k = k_done = end
            t = t0 + (k - 1) * h
            rows_done = (k - 1) // every + 1  # a row counts once every step of its instant is done
            if k_done == scan_at:
                ring_base, scan_at = watch.scan(k_done)
            if rows_done == flush_at:
                if scan_at >= 0:  # the rows handed on are checked ones
                    ring_base, scan_at = watch.scan(k_done)
                base, flush_at = recorder.flush(rows_done)
            if stamps is not None:
                stamps[k - 1] = clock()
        at.loop1 = clock()
        at.cpu1 = time.process_time()
        at.t = t0 + n * h
        for current, fn in phases[math.gcd(n, period)][0]:  # every step has ended at the stop time
            fn()
        at.steps = rows_done
        if cfg.stop_row:
            # the feed-through components' outputs at T from their inputs at T, without a step (FMI lets
            # inputs be set and outputs read after the last step)
            for current in plan.feedthrough:
                comps[current].sample()
            current = None
            if rec is not None:
                rec[rows_done - base] = cur
            if ring is not None:
                ring[n - ring_base] = cur
            rows_done += 1
        current = None
        if scan_at >= 0:
            watch.scan(n + 1 if cfg.stop_row else n)
    except BaseException:
        if steps.failed_at is not None:  # within a stretch: at its failing instant and component
            k_done, current = steps.failed_at
            t, rows_done = t0 + k_done * h, -(-k_done // every)
        at.component, at.t = current, t
        at.steps = rows_done
        raise
    finally:
        at.rows, at.ticks = rows_done, k_done
        gc.unfreeze()


class _PythonSteps:
    """The reference stepper: the instants [k_begin, k_end) through the components' verbs, in Python."""

    def __init__(self, plan: Plan, period: int, phases: dict, cur: ctypes.Array, recorder: Recorder,
                 watch: Watch, stamps: np.ndarray | None, stop: list[int]):
        # what every stretch reads, gathered once: a run driven by an input table has a stretch per instant
        self.fixed = (plan.start_time, plan.step_size, plan.record_every, period, phases, phases[1], period > 1,
                      cur, recorder.rows, recorder.rows is not None, watch.rows, watch.rows is not None, stamps, stop)
        #: (grid instant, component) of the call that raised, or of the signal (component None)
        self.failed_at: tuple[int, str | None] | None = None

    def run(self, k_begin: int, k_end: int, base: int, ring_base: int) -> None:
        t0, h, every, period, phases, single, multirate, cur, rec, record, ring, copy, stamps, stop = self.fixed
        gcd, clock = math.gcd, time.perf_counter
        k, current = k_begin, None
        try:
            for k in range(k_begin, k_end):
                if stop:
                    current = None
                    raise Interrupted(stop[0])
                t = t0 + k * h
                publish, load, first, second, post = phases[gcd(k, period)] if multirate else single
                for current, get in publish:
                    get()
                for current, put in load:
                    put()
                for current, put, step, hc, get in first:
                    if put is not None:
                        put()
                    step(t, hc)
                    if get is not None:
                        get()
                for current, put in second:
                    put()
                if record and k % every == 0:
                    rec[k // every - base] = cur
                if copy:
                    ring[k - ring_base] = cur
                for current, _, step, hc, get in post:
                    step(t, hc)
                    if get is not None:
                        get()
                if stamps is not None:
                    stamps[k] = clock()
        except BaseException:
            self.failed_at = (k, current)
            raise


def _stepper(plan: Plan, comps: Mapping[str, Component], cfg: RunConfig, period: int, phases: dict,
             cur: ctypes.Array, recorder: Recorder, watch: Watch, stamps: np.ndarray | None, stop: list[int]):
    """The stepper of this run: the compiled loop for FMUs (backend 'fmu') unless ``cfg.loop`` is 'python',
    else the reference. 'compiled' where it cannot run was refused with the plan's problems
    (:func:`orchestrate.cosim.compiled.problems`); 'auto' there steps in Python."""
    if cfg.loop != "python" and cfg.backend == "fmu":
        try:
            return compiled.Steps(plan, comps, period, phases, cur, recorder, watch, stamps)
        except compiled.LoopUnavailable as e:  # said once in the log, by compiled.library
            log.debug("the reference loop runs: %s", e)
    return _PythonSteps(plan, period, phases, cur, recorder, watch, stamps, stop)


def _teardown(live: list[Component]) -> None:
    """Terminate, then free, every instantiated component; a failing one does not keep the others."""
    for c in live:
        try:
            c.terminate()
        except Exception as e:  # noqa: BLE001 - keep freeing the others
            log.warning("%s: fmi2Terminate failed: %s", c.name, e)
    for c in live:
        try:
            c.free()
        except Exception as e:  # noqa: BLE001
            log.warning("%s: fmi2FreeInstance failed: %s", c.name, e)
