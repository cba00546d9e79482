"""Fixed-step co-simulation master for a flat SSP system of FMI 2.0 co-simulation FMUs.

Phases: check the whole configuration (every problem at once) → instantiate → set parameters →
initialize → loop → terminate and free (always, in ``finally``).

Stepping order (``scheme="gauss-seidel"``, the default). At each communication point t_k = t0 + k h:

1. feed-through components (outputs at t_k depend on inputs at t_k, from the FMUs' declared
   ModelStructure dependencies: controllers, estimators) are stepped in topological order; each reads its
   inputs just before its own doStep, so the controller's command at t_k is computed from the
   measurement at t_k and held over [t_k, t_k+1) (zero-order hold, no extra delay);
2. all other components (plant, trajectory) read their inputs, the row for t_k is recorded, then they
   are stepped to t_k+1.

A cycle among feed-through dependencies is an algebraic loop and is refused, naming the components and
connections. ``scheme="jacobi"`` reads every input from the outputs of the previous exchange, then steps
all components: what OSP libcosim does.

Components are backed by FMUs through fmpy (``backend="fmu"``), or — for this project's own FMUs — by
the very same core objects in-process (``backend="core"``), with identical wiring and ordering.
"""
from __future__ import annotations

import bisect
import ctypes
import gc
import logging
import math
import shutil
import struct
import tempfile
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fmus.registry import FMUS as CORES  # our FMUs' model names -> their cores (in-process backend)
from orchestrate.ssp import Connection, SSPError, SystemStructure

log = logging.getLogger("orchestrate")


class ConfigurationError(ValueError):
    """The system cannot be run as configured; ``problems`` lists every problem found."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__(problems[0] if len(problems) == 1 else
                         f"{len(problems)} problems:\n  - " + "\n  - ".join(problems))


class SimulationError(RuntimeError):
    """A component failed during the run. Carries what is needed for ``failure.json``."""

    def __init__(self, component: str, call: str, time: float, message: str, log_messages: list[str]):
        self.component, self.call, self.time, self.log_messages = component, call, time, log_messages
        super().__init__(f"{component}: {call} failed at t = {time:.6g} s: {message}")

    #: the partial result of the run that failed, where the caller keeps one (the public API does)
    result = None

    def as_dict(self) -> dict:
        return {"component": self.component, "call": self.call, "time_s": self.time,
                "message": str(self), "last_log_messages": self.log_messages}

    @classmethod
    def from_failure(cls, failure: dict, result=None) -> "SimulationError":
        """The error a failure record (``as_dict``, ``failure.json``) describes, carrying ``result``."""
        err = cls.__new__(cls)
        RuntimeError.__init__(err, failure["message"])
        err.component, err.call, err.time = failure["component"], failure["call"], failure["time_s"]
        err.log_messages, err.result = list(failure["last_log_messages"]), result
        return err


@dataclass(frozen=True)
class Signal:
    """A piecewise-constant signal applied to an unconnected input: value[i] from times[i] on."""

    target: str
    times: tuple[float, ...]
    values: tuple[float, ...]

    def __post_init__(self):
        if len(self.times) != len(self.values) or not self.times:
            raise ValueError(f"signal {self.target}: times and values must be non-empty and of equal length")
        if any(b < a for a, b in zip(self.times, self.times[1:])):
            raise ValueError(f"signal {self.target}: times must be non-decreasing")

    def at(self, t: float) -> float:
        # same rule as fmus.signal.source.SignalSource, which carries the schedule in exported SSPs
        i = bisect.bisect_right(self.times, t + 1e-12) - 1
        return 0.0 if i < 0 else self.values[i]


@dataclass(frozen=True)
class RunConfig:
    stop_time: float
    step_size: float = 1.0 / 2500.0
    start_time: float = 0.0
    scheme: str = "gauss-seidel"
    backend: str = "fmu"
    signals: tuple[Signal, ...] = ()
    fmu_dir: Path | None = None
    #: forward FMU log messages of status OK too (debug)
    verbose_fmu_log: bool = False
    #: keep every step's wall time in ``Result.step_wall`` (benchmarks)
    record_step_times: bool = False
    #: streaming (long runs, soak): keep only ``window_steps`` rows in memory and hand every full window,
    #: and the last partial one, to ``on_window(first_row_index, rows)``; ``Result.data`` is then empty
    window_steps: int = 0
    on_window: object = None

    def __post_init__(self):
        problems = []
        if not (math.isfinite(self.step_size) and self.step_size > 0):
            problems.append(f"step_size = {self.step_size!r}: must be a finite number > 0 s")
        if not (math.isfinite(self.stop_time) and self.stop_time > self.start_time):
            problems.append(f"stop_time = {self.stop_time!r}: must be finite and > start_time = {self.start_time}")
        if self.scheme not in ("gauss-seidel", "jacobi"):
            problems.append(f"scheme = {self.scheme!r}: allowed 'gauss-seidel' or 'jacobi'")
        if self.backend not in ("fmu", "core"):
            problems.append(f"backend = {self.backend!r}: allowed 'fmu' or 'core'")
        if self.window_steps < 0 or (self.window_steps > 0) != (self.on_window is not None):
            problems.append("window_steps > 0 and on_window go together (streaming); window_steps = "
                            f"{self.window_steps!r}")
        if problems:
            raise ConfigurationError(problems)

    @property
    def n_steps(self) -> int:
        return int(round((self.stop_time - self.start_time) / self.step_size))


@dataclass
class Result:
    """Recorded signals: row k is the communication point t_k = t0 + k h."""

    time: np.ndarray
    columns: list[str]
    data: np.ndarray
    steps: int
    wall_s: float
    failure: dict | None = None
    log_messages: dict[str, list[str]] = field(default_factory=dict)
    #: wall time of the stepping loop alone (no instantiation, initialization or teardown) [s]
    loop_s: float | None = None
    #: CPU time of this process over the stepping loop [s] (insensitive to other processes' load)
    loop_cpu_s: float | None = None
    #: wall time of each step [s], when ``RunConfig.record_step_times``
    step_wall: np.ndarray | None = None

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self.columns.index(name)]
        except ValueError:
            raise KeyError(f"no signal {name!r}; recorded: {', '.join(self.columns)}") from None

    def write_csv(self, path: Path, columns: list[str] | None = None) -> None:
        """``time`` then the given columns (default all), 15 significant digits (1e-15 m at 1 m)."""
        cols = self.columns if columns is None else [c for c in self.columns if c in set(columns)]
        idx = [self.columns.index(c) for c in cols]
        header = ",".join(["time"] + cols)
        np.savetxt(path, np.column_stack([self.time, self.data[:, idx]]), delimiter=",", header=header,
                   comments="", fmt="%.15g")


# ---------------------------------------------------------------------------------------------------
# Component backends. Both expose: inputs, outputs, input_deps (inputs the outputs depend on at the
# same instant), set_parameters, initialize, push (inputs), step, pull (outputs into .out).

class _FmuLog:
    """FMI logger callback routing messages to Python logging and keeping the last ones per instance."""

    def __init__(self, verbose: bool):
        from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
        from fmpy.fmi1 import calloc, free

        self.verbose = verbose
        self.last: dict[str, deque] = {}
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(self._log)
        from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE

        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:  # formats printf-style messages, as fmpy's default callbacks do
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(self.callbacks))
        except Exception as e:  # noqa: BLE001 - proxy is optional; raw messages still arrive
            log.debug("FMI logger proxy unavailable: %s", e)

    def _log(self, env, instance, status, category, message):
        name = instance.decode("utf-8", "replace") if instance else "?"
        text = message.decode("utf-8", "replace") if message else ""
        label = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"][status] if 0 <= status < 6 else "?"
        self.last.setdefault(name, deque(maxlen=20)).append(f"[{label}] {text}")
        level = {0: logging.DEBUG if not self.verbose else logging.INFO, 1: logging.WARNING,
                 2: logging.WARNING}.get(status, logging.ERROR)
        logging.getLogger(f"orchestrate.fmu.{name}").log(level, "%s", text)

    def messages(self, name: str) -> list[str]:
        return list(self.last.get(name, ()))


_EXTRACTED: dict[tuple, str] = {}
_EXTRACT_ROOT: Path | None = None


def _extract_once(path: Path) -> str:
    """One extraction per FMU file (path, mtime, size) and process, reused by later runs (sweeps)."""
    global _EXTRACT_ROOT
    from fmpy import extract

    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _EXTRACTED:
        if _EXTRACT_ROOT is None:
            import atexit

            _EXTRACT_ROOT = Path(tempfile.mkdtemp(prefix="sarc_fmus_"))
            atexit.register(shutil.rmtree, _EXTRACT_ROOT, True)
        _EXTRACTED[key] = extract(str(path), unzipdir=str(_EXTRACT_ROOT / f"{len(_EXTRACTED)}_{path.stem}"))
    return _EXTRACTED[key]


class FmuComponent:
    def __init__(self, name: str, path: Path, logger: _FmuLog, workdir: Path):
        from fmpy import read_model_description

        self.name, self.path, self.logger = name, path, logger
        self.md = read_model_description(str(path))
        if self.md.coSimulation is None:
            raise ConfigurationError([f"component '{name}': {path.name} is not a co-simulation FMU"])
        self.model_name = self.md.modelName
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
        deps: set[str] = set()
        for unknown in self.md.outputs:
            if unknown.dependencies is None:  # FMI 2.0: absent = depends on all inputs
                deps.update(self.inputs)
            else:
                deps.update(d.name for d in unknown.dependencies if d.causality == "input")
        self.input_deps = deps
        self._unzip = _extract_once(path)
        self.slave = None
        self.fatal = False

    def var(self, name: str):
        return self.vars.get(name)

    def instantiate(self):
        from fmpy.fmi2 import FMU2Slave

        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=self._unzip,
                               modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.name)
        self.slave.instantiate(callbacks=self.logger.callbacks, loggingOn=True)

    def set_parameters(self, values: dict):
        s = self.slave
        for name, value in values.items():
            v = self.vars[name]
            vr = [v.valueReference]
            if v.type == "Real":
                s.setReal(vr, [float(value)])
            elif v.type in ("Integer", "Enumeration"):
                s.setInteger(vr, [int(value)])
            elif v.type == "Boolean":
                s.setBoolean(vr, [bool(value)])
            else:
                s.setString(vr, [str(value)])

    def initialize(self, t0: float, t_end: float):
        self.slave.setupExperiment(startTime=t0, stopTime=t_end)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()

    def bind(self, in_names: list[str], out_names: list[str], cur, offset: int, routes: list, h: float):
        """Preallocate the exchange and build the per-step closures (see :func:`_route_plan`).

        Outputs are read by fmi2GetReal straight into ``cur[offset:offset + len(out_names)]``; inputs are
        gathered from ``cur`` along ``routes`` into one preallocated array and sent with one fmi2SetReal.
        The FMI functions are called through their raw ctypes pointers (fmpy's wrappers rebuild
        arguments and look up loggers on every call), as ``PYFUNCTYPE``: the GIL stays held, since the
        master is single-threaded and a Python FMU would take it back at once (≈ 0.1 µs a call saved).
        The status is checked here and a failure raises fmpy's FMICallException naming the function,
        as fmpy's wrappers would.
        """
        from fmpy.fmi1 import FMICallException
        from fmpy.fmi2 import fmi2Real, fmi2ValueReference

        n_in, n_out = len(in_names), len(out_names)
        in_vr = (fmi2ValueReference * n_in)(*[self.vars[n].valueReference for n in in_names])
        ib = (fmi2Real * n_in)()
        out_vr = (fmi2ValueReference * n_out)(*[self.vars[n].valueReference for n in out_names])
        ob = (fmi2Real * n_out).from_buffer(cur, offset * ctypes.sizeof(fmi2Real))
        self.inbuf, self.out = ib, ob
        real_io = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(fmi2ValueReference),
                                   ctypes.c_size_t, ctypes.POINTER(fmi2Real))
        step_t = ctypes.PYFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
        dll = self.slave.dll
        set_real, get_real = real_io(("fmi2SetReal", dll)), real_io(("fmi2GetReal", dll))
        do_step = step_t(("fmi2DoStep", dll))
        comp = ctypes.c_void_p(self.slave.component)
        load = _fmu_loader(ib, routes, cur)

        def push():
            if n_in:
                st = set_real(comp, in_vr, n_in, ib)
                if st > 1:
                    raise FMICallException("fmi2SetReal", st)

        def pull():
            if n_out:
                st = get_real(comp, out_vr, n_out, ob)
                if st > 1:
                    raise FMICallException("fmi2GetReal", st)

        def step(t, h=h):
            st = do_step(comp, t, h, 1)
            if st > 1:
                raise FMICallException("fmi2DoStep", st)

        # the hot-loop closures: one Python call per component and phase
        def load_push():
            load()
            if n_in:
                st = set_real(comp, in_vr, n_in, ib)
                if st > 1:
                    raise FMICallException("fmi2SetReal", st)

        def step_pull(t):
            st = do_step(comp, t, h, 1)
            if st > 1:
                raise FMICallException("fmi2DoStep", st)
            if n_out:
                st = get_real(comp, out_vr, n_out, ob)
                if st > 1:
                    raise FMICallException("fmi2GetReal", st)

        def push_step_pull(t):
            if n_in:
                st = set_real(comp, in_vr, n_in, ib)
                if st > 1:
                    raise FMICallException("fmi2SetReal", st)
            st = do_step(comp, t, h, 1)
            if st > 1:
                raise FMICallException("fmi2DoStep", st)
            if n_out:
                st = get_real(comp, out_vr, n_out, ob)
                if st > 1:
                    raise FMICallException("fmi2GetReal", st)

        def exchange(t):
            load()
            push_step_pull(t)

        self.load, self.push, self.step, self.pull = load, push, step, pull
        self.load_push, self.step_pull, self.push_step_pull, self.exchange = load_push, step_pull, push_step_pull, exchange

    # After fmi2Fatal the FMI standard allows no further call on the instance; pythonfmu's binary
    # crashes (intermittently) on fmi2Terminate after a fatal exitInitializationMode. Leak it instead.
    def terminate(self):
        if self.slave is not None and not self.fatal:
            self.slave.terminate()

    def free(self):
        if self.slave is not None and not self.fatal:
            self.slave.freeInstance()
        self.slave = None


class CoreComponent:
    """The same component, in-process: the core object the FMU wraps, without FMI."""

    def __init__(self, name: str, fmu: FmuComponent):
        from fmus.registry import core_class

        self.cls = core_class(fmu.model_name)
        self.name, self.model_name, self.vars = name, fmu.model_name, fmu.vars
        self.inputs, self.outputs, self.input_deps = fmu.inputs, fmu.outputs, fmu.input_deps
        self.params: dict = {}
        self.core = None

    def var(self, name: str):
        return self.vars.get(name)

    def instantiate(self):
        pass

    def set_parameters(self, values: dict):
        self.params.update(values)

    def initialize(self, t0: float, t_end: float):
        self.core = self.cls(**self.params)
        self.core.initialize(t0)

    def bind(self, in_names: list[str], out_names: list[str], cur, offset: int, routes: list, h: float):
        """Same closures as :meth:`FmuComponent.bind`; inputs are set on the core's attributes directly.

        The closures are generated as straight-line code (one attribute store per routed input, one
        C-level gather and pack of all outputs): in-process, the exchange itself is most of what a step
        costs besides the cores' arithmetic.
        """
        import keyword
        import operator

        core = self.core
        n_out = len(out_names)
        ob = (ctypes.c_double * n_out).from_buffer(cur, offset * ctypes.sizeof(ctypes.c_double))
        self.inbuf, self.out = None, ob
        env = {"core": core, "cur": cur, "ob": ob, "core_step": core.step, "h": h, "setattr": setattr}
        load = []
        for n, (i, j, f, o) in enumerate(routes):
            value = f"cur[{int(j)}]" if (f == 1.0 and o == 0.0) else f"cur[{int(j)}] * f{n} + o{n}"
            env[f"f{n}"], env[f"o{n}"], env[f"name{n}"] = f, o, in_names[i]
            name = in_names[i]
            load.append(f"core.{name} = {value}" if name.isidentifier() and not keyword.iskeyword(name)
                        else f"setattr(core, name{n}, {value})")
        # struct.pack_into converts like c_double does, at half the cost of a ctypes slice assignment
        env["pack"] = struct.Struct(f"{n_out}d").pack_into
        env["at"] = offset * ctypes.sizeof(ctypes.c_double)
        if n_out > 1:
            env["outputs"] = operator.attrgetter(*out_names)
            pull = ["pack(cur, at, *outputs(core))"]
        elif n_out == 1:
            env["out0"] = out_names[0]
            pull = ["pack(cur, at, getattr(core, out0))"]
        else:
            pull = []
        src = {"load": ([], load), "pull": ([], pull), "push": ([], []), "step": (["t"], ["core_step(t, h)"]),
               "step_pull": (["t"], ["core_step(t, h)"] + pull),
               "exchange": (["t"], load + ["core_step(t, h)"] + pull)}
        fns = {}
        for fname, (args, body) in src.items():
            code = f"def {fname}({', '.join(args)}):\n" + "".join(f"    {line}\n" for line in body or ["pass"])
            exec(compile(code, f"<core exchange {self.name}.{fname}>", "exec"), env)  # noqa: S102 - own code
            fns[fname] = env[fname]
        self.load, self.push, self.step, self.pull = fns["load"], fns["push"], fns["step"], fns["pull"]
        self.load_push, self.step_pull = fns["load"], fns["step_pull"]
        self.push_step_pull, self.exchange = fns["step_pull"], fns["exchange"]

    def terminate(self):
        pass

    def free(self):
        self.core = None


# ---------------------------------------------------------------------------------------------------

def _resolve_source(system: SystemStructure, comp, fmu_dir: Path | None, workdir: Path) -> Path | None:
    src = comp.source or ""
    p = Path(src)
    if p.is_absolute():
        return p if p.exists() else None
    if system.base is None:  # inside an .ssp archive: extracted next to the workdir
        q = workdir / "_ssp" / src
        return q if q.exists() else None
    for cand in (system.base / src, (fmu_dir / p.name) if fmu_dir else None):
        if cand is not None and cand.exists():
            return cand
    return None


def _value_problem(v, value) -> str | None:
    """Why ``value`` cannot be given to FMI variable ``v`` (its type), or None. Range checks are the FMU's."""
    kind = v.type
    if kind == "Real":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif kind in ("Integer", "Enumeration"):
        ok = (isinstance(value, int) and not isinstance(value, bool)) or \
            (isinstance(value, float) and math.isfinite(value) and value == int(value))
    elif kind == "Boolean":
        ok = isinstance(value, bool) or value in (0, 1)
    else:
        ok = isinstance(value, str)
    return None if ok else f"{value!r} is not a{'n' if kind[0] in 'IE' else ''} {kind} value"


def _connector_problems(comp, c) -> list[str]:
    """The .ssd's declared connectors against the FMU's variables: name, kind and type must agree."""
    problems = []
    kinds = {"input": ("input",), "output": ("output",), "parameter": ("parameter",),
             "calculatedParameter": ("calculatedParameter",), "inout": ("input", "output")}
    for name, (kind, typ) in comp.connectors.items():
        v = c.var(name)
        if v is None:  # only a problem if connected (reported with the connection): --replace may drop it
            continue
        if kind in kinds and v.causality not in kinds[kind]:
            problems.append(f"component '{comp.name}': connector '{name}' is declared {kind} in the .ssd but "
                            f"is an {v.causality} of {c.model_name}")
        if typ is not None and typ != v.type and not (typ == "Enumeration" and v.type == "Integer"):
            problems.append(f"component '{comp.name}': connector '{name}' is declared {typ} in the .ssd but "
                            f"is of type {v.type} in {c.model_name}")
    return problems


def _unit_problems(k: Connection, comps: dict) -> list[str]:
    """A connection without a conversion between variables of different declared units."""
    a, b = comps.get(k.start_element), comps.get(k.end_element)
    va = a.var(k.start_connector) if a is not None else None
    vb = b.var(k.end_connector) if b is not None else None
    ua, ub = getattr(va, "unit", None), getattr(vb, "unit", None)
    if ua and ub and ua != ub and k.factor == 1.0 and k.offset == 0.0:
        return [f"connection {k}: unit mismatch, {ua} into {ub} (give a LinearTransformation if intended)"]
    return []


def _order(comps: dict, conns: list[Connection]) -> tuple[list[str], list[str]]:
    """Feed-through components in topological order, then the others. Raises on algebraic loops."""
    ft = [n for n, c in comps.items() if c.input_deps]
    edges = {n: set() for n in ft}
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


def _fmu_loader(ib, routes: list, cur):
    """``load()`` copying the routed values ``cur[j] * factor + offset`` into the input array ``ib``."""
    import operator

    plain = [(i, j) for i, j, f, o in routes if f == 1.0 and o == 0.0]
    lin = [(i, j, f, o) for i, j, f, o in routes if not (f == 1.0 and o == 0.0)]
    if not routes:
        def load():
            pass
    elif not lin and len(plain) >= 2 and [i for i, _ in plain] == list(range(len(ib))):
        gather = operator.itemgetter(*[j for _, j in plain])

        def load():
            ib[:] = gather(cur)
    else:
        def load():
            for i, j in plain:
                ib[i] = cur[j]
            for i, j, f, o in lin:
                ib[i] = cur[j] * f + o
    return load


def _signal_events(signals, cols: list[int], t0: float, h: float, n: int) -> list[tuple[int, list]]:
    """Steps at which some signal changes value: [(k, [(column, value), ...]), ...], k ascending.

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
    return sorted(by_k.items())


class Master:
    """Runs one system. ``parameters``: component -> {name: value} applied on top of the .ssd bindings."""

    def __init__(self, system: SystemStructure, config: RunConfig, parameters: dict | None = None,
                 ssp_archive: Path | None = None):
        self.system, self.config = system, config
        self.overrides = parameters or {}
        self.ssp_archive = ssp_archive

    # -- phase 0: check everything before anything runs -----------------------------------------------
    def _load(self, workdir: Path, logger: _FmuLog) -> dict:
        cfg, system = self.config, self.system
        if self.ssp_archive is not None:
            shutil.unpack_archive(str(self.ssp_archive), str(workdir / "_ssp"), "zip")
        problems, comps = [], {}
        for comp in system.components:
            path = _resolve_source(system, comp, cfg.fmu_dir, workdir)
            if path is None:
                problems.append(f"component '{comp.name}': FMU '{comp.source}' not found"
                                + (f" (looked in {system.base} and {cfg.fmu_dir})" if system.base else ""))
                continue
            try:
                fmu = FmuComponent(comp.name, path, logger, workdir)
            except ConfigurationError as e:
                problems.extend(e.problems)
                continue
            except Exception as e:  # noqa: BLE001 - any unreadable FMU is reported with the others
                problems.append(f"component '{comp.name}': cannot read {path}: {e}")
                continue
            if cfg.backend == "core":
                if fmu.model_name not in CORES:
                    problems.append(f"component '{comp.name}': backend 'core' needs one of this project's "
                                    f"FMUs ({', '.join(CORES)}), not '{fmu.model_name}'")
                    continue
                comps[comp.name] = CoreComponent(comp.name, fmu)
            else:
                comps[comp.name] = fmu
        for comp in system.components:
            c = comps.get(comp.name)
            if c is None:
                continue
            params = dict(comp.parameters)
            params.update(self.overrides.get(comp.name, {}))
            for pname in params:
                v = c.var(pname)
                if v is None or v.causality != "parameter":
                    known = sorted(n for n, x in c.vars.items() if x.causality == "parameter")
                    problems.append(f"component '{comp.name}': no parameter '{pname}' (parameters: "
                                    f"{', '.join(known)})")
                elif (why := _value_problem(v, params[pname])) is not None:
                    problems.append(f"component '{comp.name}': parameter '{pname}' = {why}")
            problems.extend(_connector_problems(comp, c))
        for name in self.overrides:
            if name not in {c.name for c in system.components}:
                problems.append(f"--set names unknown component '{name}'")
        seen_inputs = {}
        for k in system.connections:
            for elem, conn, kind in ((k.start_element, k.start_connector, "output"),
                                     (k.end_element, k.end_connector, "input")):
                if elem not in {c.name for c in system.components}:
                    problems.append(f"connection {k}: no component '{elem}'")
                    continue
                c = comps.get(elem)
                if c is None:
                    continue
                v = c.var(conn)
                if v is None:
                    problems.append(f"connection {k}: component '{elem}' has no variable '{conn}' "
                                    f"({kind}s: {', '.join(c.outputs if kind == 'output' else c.inputs)})")
                elif v.causality != kind:
                    problems.append(f"connection {k}: '{elem}.{conn}' is an {v.causality}, not an {kind}")
                elif v.type != "Real":
                    problems.append(f"connection {k}: '{elem}.{conn}' is of type {v.type}; only Real "
                                    "signals can be connected")
            problems.extend(_unit_problems(k, comps))
            key = (k.end_element, k.end_connector)
            if key in seen_inputs:
                problems.append(f"input '{k.end_element}.{k.end_connector}' is connected twice "
                                f"({seen_inputs[key]} and {k})")
            seen_inputs[key] = str(k)
        for s in cfg.signals:
            elem, _, conn = s.target.partition(".")
            c = comps.get(elem)
            if elem not in {c.name for c in system.components}:
                problems.append(f"signal {s.target}: no component '{elem}'")
            elif c is not None and (c.var(conn) is None or c.var(conn).causality != "input"):
                problems.append(f"signal {s.target}: '{conn}' is not an input of '{elem}'")
            elif (elem, conn) in seen_inputs:
                problems.append(f"signal {s.target}: the input is already connected ({seen_inputs[(elem, conn)]})")
        if problems:
            raise ConfigurationError(problems)
        return comps

    # -- the run ------------------------------------------------------------------------------------------
    def run(self) -> Result:
        cfg = self.config
        logger = _FmuLog(cfg.verbose_fmu_log)
        workdir = Path(tempfile.mkdtemp(prefix="sarc_run_"))
        comps: dict = {}
        live: list = []
        rows_done = base = 0
        data = None
        columns: list[str] = []
        failure = None
        stamps = loop0 = loop1 = cpu0 = cpu1 = None
        frozen = False
        wall0 = time.perf_counter()
        phase, current, t = "load", None, cfg.start_time
        try:
            comps = self._load(workdir, logger)
            ft_order, others = _order(comps, self.system.connections)
            phase = "fmi2Instantiate"
            for name, c in comps.items():
                current = name
                c.instantiate()
                live.append(c)
            phase = "fmi2SetReal/String (parameters)"
            for comp in self.system.components:
                current = comp.name
                params = dict(comp.parameters)
                params.update(self.overrides.get(comp.name, {}))
                comps[comp.name].set_parameters(params)
            phase = "fmi2ExitInitializationMode"
            t_end = cfg.start_time + cfg.n_steps * cfg.step_size
            for name in ft_order + others:
                current = name
                comps[name].initialize(cfg.start_time, t_end)

            # Exchange layout, resolved once: ``cur`` holds every output (component by component, in
            # column order) and then the signal values; the FMUs read their outputs straight into it,
            # the inputs are gathered from it, and row k of the record is one copy of it.
            columns = [f"{n}.{o}" for n, c in comps.items() for o in c.outputs]
            columns += [s.target for s in cfg.signals]
            col = {name: i for i, name in enumerate(columns)}
            cur = (ctypes.c_double * len(columns))()
            t0, h, jacobi, n = cfg.start_time, cfg.step_size, cfg.scheme == "jacobi", cfg.n_steps
            offset = 0
            for name, c in comps.items():
                ins = [k for k in self.system.connections if k.end_element == name]
                sig = [s for s in cfg.signals if s.target.split(".", 1)[0] == name]
                in_names = [k.end_connector for k in ins] + [s.target.split(".", 1)[1] for s in sig]
                routes = [(i, col[f"{k.start_element}.{k.start_connector}"], k.factor, k.offset)
                          for i, k in enumerate(ins)]
                routes += [(len(ins) + i, col[s.target], 1.0, 0.0) for i, s in enumerate(sig)]
                c.bind(in_names, c.outputs, cur, offset, routes, h)
                offset += len(c.outputs)
            for name, c in comps.items():
                current = name
                c.pull()
            current = None
            events = _signal_events(cfg.signals, [col[s.target] for s in cfg.signals], t0, h, n)
            streaming = cfg.window_steps > 0
            data = np.full((cfg.window_steps if streaming else max(n, 1), len(columns)), np.nan)
            # row k of ``data`` seen as a ctypes array, so recording is one memory copy
            rec = (type(cur) * data.shape[0]).from_buffer(data) if columns else None
            ft = [(name, comps[name]) for name in ft_order]
            st = [(name, comps[name]) for name in others]
            if jacobi:
                seq_a = [(name, c.load) for name, c in ft + st]  # every input from the last exchange
                seq_b = [(name, c.push_step_pull) for name, c in ft]
                seq_c = [(name, c.push_step_pull) for name, c in st]
            else:
                seq_a = []
                seq_b = [(name, c.exchange) for name, c in ft]  # each reads its inputs just before it steps
                seq_c = [(name, c.load_push) for name, c in st]
            seq_d = [] if jacobi else [(name, c.step_pull) for name, c in st]
            record = rec is not None
            stamps = np.empty(n) if cfg.record_step_times else None
            clock = time.perf_counter
            ev_iter = iter(events)
            next_ev, ev_values = next(ev_iter, (n, ()))
            base, flush_at = 0, (cfg.window_steps if streaming else n + 1)

            phase = "fmi2DoStep"
            # Everything allocated so far (modules, FMU instances, buffers) lives for the whole run: moved
            # out of the collector's view, the cyclic GC's periodic full passes during the loop only scan
            # what the loop itself allocates (they took ~5 % of a closed-loop step's time otherwise).
            gc.freeze()
            frozen = True
            cpu0 = time.process_time()
            loop0 = clock()
            for k in range(n):
                t = t0 + k * h
                if k == next_ev:
                    for j, v in ev_values:
                        cur[j] = v
                    next_ev, ev_values = next(ev_iter, (n, ()))
                for current, load in seq_a:
                    load()
                for current, fn in seq_b:
                    fn(t)
                if jacobi:
                    if record:
                        rec[k - base] = cur
                    for current, fn in seq_c:
                        fn(t)
                else:
                    for current, fn in seq_c:
                        fn()
                    if record:
                        rec[k - base] = cur
                    for current, fn in seq_d:
                        fn(t)
                rows_done = k + 1
                if rows_done == flush_at:
                    cfg.on_window(base, data)
                    base, flush_at = rows_done, rows_done + cfg.window_steps
                if stamps is not None:
                    stamps[k] = clock()
            loop1 = clock()
            cpu1 = time.process_time()
        except (ConfigurationError, SSPError):
            raise
        except Exception as e:  # noqa: BLE001 - every runtime failure becomes a recorded failure
            if loop0 is not None and loop1 is None:
                loop1 = time.perf_counter()
            name = current or "?"
            if getattr(e, "status", None) == 4 and name in comps:  # fmi2Fatal
                comps[name].fatal = True
            call = getattr(e, "function", None) or phase
            err = SimulationError(name, call, t, str(e), logger.messages(name))
            failure = err.as_dict()
            log.error("%s", err)
        finally:
            if frozen:
                gc.unfreeze()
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
            shutil.rmtree(workdir, ignore_errors=True)
        if data is not None and cfg.window_steps > 0:
            if rows_done > base:
                cfg.on_window(base, data[:rows_done - base])
            data = data[:0]
        wall = time.perf_counter() - wall0
        if data is None:
            data = np.empty((0, len(columns)))
        times = cfg.start_time + np.arange(rows_done) * cfg.step_size
        step_wall = None
        if stamps is not None:
            step_wall = np.diff(np.concatenate(([loop0], stamps[:rows_done])))
        if cfg.window_steps > 0:
            times = times[:0]
        return Result(times, columns, data[:rows_done], rows_done, wall, failure,
                      {n: logger.messages(n) for n in comps},
                      loop_s=(loop1 - loop0) if loop0 is not None else None,
                      loop_cpu_s=(cpu1 - cpu0) if cpu1 is not None else None, step_wall=step_wall)
