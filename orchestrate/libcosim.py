"""Run an SSP system with OSP libcosim (through ``libcosimpy``) and return sampled signals.

An alternative engine to the fmpy master: libcosim parses the .ssp/.ssd itself, loads the FMUs from
C++ (hence the native launcher of :mod:`fmubuild.launcher`, although inside this Python process the running
interpreter is found and reused) and steps them with its fixed-step algorithm.

What libcosim (libcosimpy 0.0.6) does with an SSP, checked by ``tests/tools/test_libcosim_engine.py``:

* Elements are ``ssd:Component`` with ``source`` relative to the .ssd; connectors need an explicit
  ``ssc:Real``/``ssc:Integer``/``ssc:Boolean``/``ssc:String`` type child (no Enumeration/Binary). The
  namespace prefixes ``ssd:``, ``ssc:``, ``ssv:``, ``osp:`` are matched literally (property-tree parser),
  so a file that binds the same namespaces to other prefixes is not understood.
* ``ssd:ParameterBindings`` are applied: inline ``ssd:ParameterValues/ssv:ParameterSet`` and external
  ``source="x.ssv"`` files, the first set by default; ``ssd:ParameterMapping`` is not read. A parameter
  that does not exist or is not a parameter/input, or a value of another type than its variable (an
  ``ssv:Integer`` bound to a Real), only gives a libcosim *warning*, never an error, and is not applied. An
  FMI Enumeration parameter is never applied: bound as ``ssv:Integer`` its start value runs, as
  ``ssv:Enumeration`` the parser fails (``ssp_parser.cpp:69: Internal error``).
* ``ssd:DefaultExperiment`` gives ``startTime`` (``stopTime`` is read but not used to stop); the step size
  comes only from an OSP annotation (``ssc:Annotation type="com.opensimulationplatform"`` holding
  ``osp:Algorithm/osp:FixedStepAlgorithm baseStepSize=...``) or from the caller (``step_size`` here,
  which wins). Without either, no execution is created.
* The fixed-step algorithm is Jacobi: all components step from t_k in parallel worker threads, then
  outputs are copied to the connected inputs, so each component sees the others' outputs of t_k only
  (never values computed during the same macro step). Before the first step, initial outputs are
  propagated along the connections during initialization.

* Multi-rate: a component's ``osp:StepSizeHint`` (inside its ``ssd:Annotations``, annotation type
  ``com.opensimulationplatform``) makes it step every floor(hint / base step) base steps; a connection
  transfers a value only at the base steps that are multiples of the least common multiple of its two
  components' factors, and the time-series observer samples a component only when its step ends (the
  samples are held over the base grid here).

Times are integers in nanoseconds inside libcosim; ``step_size`` must be a whole number of them.
"""
from __future__ import annotations

import ctypes
import time
from pathlib import Path

import numpy as np

__all__ = ["LibcosimError", "run_ssp", "run_ssp_inprocess", "simulate"]

NS = 1_000_000_000


class LibcosimError(RuntimeError):
    """libcosim refused the system or failed while running it; the message is libcosim's."""


def _libcosimc() -> ctypes.CDLL:
    """The libcosimc C library that libcosimpy loaded, for the two C functions this module calls itself.

    libcosimpy keeps its handle in a private module (``libcosimpy._internal``) and has no public call for
    either function; loading the same file again gives the same handle (``dlopen`` counts references),
    so the observer pointers libcosimpy hands out are valid here. Only the package's file layout is
    assumed: ``libcosimc/libcosimc.so`` beside its modules, else the default search path, as libcosimpy
    itself does.
    """
    import libcosimpy

    bundled = Path(libcosimpy.__file__).resolve().parent / "libcosimc" / "libcosimc.so"
    return ctypes.CDLL(str(bundled) if bundled.is_file() else "libcosimc.so")


def _last_error() -> str:
    func = _libcosimc().cosim_last_error_message
    func.restype, func.argtypes = ctypes.c_char_p, []
    message = func()
    return message.decode("utf-8", "replace") if message else "(no message)"


def _real_samples(observer, slave: int, vr: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(time [s], value) of up to ``n`` samples from step 0 on.

    libcosimpy's ``time_series_real_samples`` drops every sample whose step number is 0 when it trims
    its result; the C function's return value is the true count.
    """
    from libcosimpy.CosimObserver import CosimObserver

    values = (ctypes.c_double * n)()
    steps = (ctypes.c_int64 * n)()
    times = (ctypes.c_int64 * n)()
    get = _libcosimc().cosim_observer_slave_get_real_samples
    get.restype = ctypes.c_int64
    get.argtypes = [ctypes.POINTER(CosimObserver), ctypes.c_int, ctypes.c_uint32, ctypes.c_int64,
                    ctypes.c_size_t, ctypes.c_double * n, ctypes.c_int64 * n, ctypes.c_int64 * n]
    count = get(observer.ptr(), slave, vr, 0, n, values, steps, times)
    if count < 0:
        raise LibcosimError(f"reading samples of slave {slave} vr {vr}: {_last_error()}")
    return np.array(times[:count], dtype=np.int64) / NS, np.array(values[:count])


def run_ssp_inprocess(ssp_path: str | Path, stop_time: float, step_size: float,
                      signals: list[tuple[str, str]]) -> dict[str, np.ndarray]:
    """Simulate ``ssp_path`` (.ssp archive, .ssd file or a directory holding SystemStructure.ssd).

    Returns ``"t"`` (s) and ``"<component>.<variable>"`` for each requested real signal, sampled at
    t_k = k step_size, k = 0..N with N = stop_time / step_size (row 0 holds the initialized values), and
    ``"simulate_s"``: the wall time of libcosim's ``simulate_until`` (its initialization and the steps).
    Raises ``ValueError`` for a bad time argument or an unknown component/variable, and
    :class:`LibcosimError` when libcosim fails.
    """
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)  # its default prints every FMI call

    from orchestrate.export import run_arguments

    path, n = run_arguments(ssp_path, stop_time, step_size)
    h_ns = int(round(step_size * NS))
    if h_ns <= 0 or abs(h_ns - step_size * NS) > 1e-3:
        raise ValueError(f"step_size = {step_size!r} s must be a positive whole number of nanoseconds")
    try:
        execution = CosimExecution.from_ssp_file(str(path), step_size=h_ns)
    except AssertionError as exc:  # libcosimpy reports a NULL execution with assert
        raise LibcosimError(f"cannot load {path}: {_last_error()}") from exc

    slaves = {info.name.decode(): info.index for info in execution.slave_infos()}
    observer = CosimObserver.create_time_series(buffer_size=n + 1)
    execution.add_observer(observer)
    refs = []
    for comp, var in signals:
        if comp not in slaves:
            raise ValueError(f"component {comp!r} is not in {path.name}; components: {sorted(slaves)}")
        by_name = {v.name.decode(): v for v in execution.slave_variables(slaves[comp])}
        if var not in by_name or by_name[var].type != CosimVariableType.REAL.value:
            raise ValueError(f"{comp!r} has no real variable {var!r}")
        vr = by_name[var].reference
        if not observer.start_time_series(slaves[comp], vr, CosimVariableType.REAL):
            raise LibcosimError(f"cannot observe {comp}.{var}: {_last_error()}")
        refs.append((f"{comp}.{var}", slaves[comp], vr))

    started = time.perf_counter()
    if not execution.simulate_until(n * h_ns):
        raise LibcosimError(f"simulation of {path.name} failed: {_last_error()}")
    simulate_s = time.perf_counter() - started
    status = execution.status()
    if status.error_code != 0:
        raise LibcosimError(f"simulation of {path.name} ended with error: {_last_error()}")

    out: dict[str, np.ndarray] = {"t": np.arange(n + 1) * h_ns / NS, "simulate_s": np.array(simulate_s)}
    grid = np.arange(n + 1) * h_ns
    for key, slave, vr in refs:
        t, v = _real_samples(observer, slave, vr, n + 1)
        t_ns = np.rint(t * NS).astype(np.int64)
        # a component stepping every f base steps is sampled at the ends of its steps: held in between
        if len(v) == 0 or t_ns[0] != 0 or np.any(t_ns % h_ns) or np.any(np.diff(t_ns) <= 0) or t_ns[-1] != grid[-1]:
            raise LibcosimError(f"{key}: got {len(v)} samples, not on the base grid of {h_ns} ns from 0 to "
                                f"{grid[-1]} ns")
        out[key] = v[np.searchsorted(t_ns, grid, side="right") - 1]
    return out


def run_ssp(ssp_path: str | Path, stop_time: float, step_size: float,
            signals: list[tuple[str, str]], timeout: float | None = None) -> dict[str, np.ndarray]:
    """:func:`run_ssp_inprocess` in a child process, which leaves with ``os._exit`` once the data are written.

    libcosim steps the Python FMUs from its own worker threads; tearing its execution down in the same
    process as the interpreter has been seen to corrupt the heap at exit ("corrupted double-linked list")
    now and then. A child that never runs that teardown keeps the caller safe.
    """
    from orchestrate.export import run_in_child

    return run_in_child(__name__, ssp_path, stop_time, step_size, signals, timeout, LibcosimError)


def simulate(prep) -> "Result":  # noqa: F821 - orchestrate.cosim.Result, imported lazily
    """A prepared scenario (:func:`orchestrate.scenario.prepare`) exported and run by libcosim (Jacobi).

    Row k of the returned record is libcosim's sample at t_k, k = 0..N (the stop time), of every Real output
    of every component; a libcosim failure is the record's ``failure`` (component ``libcosim``).
    """
    from orchestrate.export import run_exported
    from orchestrate.extras import require

    require("libcosim", "--engine libcosim")
    return run_exported(prep, run_ssp, "libcosim", (LibcosimError, ValueError))
