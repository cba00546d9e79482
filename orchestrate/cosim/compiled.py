"""The compiled stepping loop: a stretch of grid instants of a plan whose components are all FMUs, with
the FMI calls made from C (``loop.c`` beside this file) through the function pointers fmpy loaded.

The Python loop of :mod:`orchestrate.cosim.master` pays ctypes and its own bytecode for each call (about
a microsecond per call, a dozen calls a step). Here the master lays the plan's phases out once as a
program of operations (get outputs, set routed inputs, step, record the row) and the C loop runs them for
every instant of a stretch, returning to Python at the instants Python handles (signal events, divergence
scans, record windows, progress, a failed call, a signal). The calls, their arguments and the routed
values' arithmetic are the Python loop's, so both give the same numbers bit for bit
(``tests/master/test_compiled_loop.py``).

The library is compiled on first use with the project's C compiler (:mod:`fmubuild.toolchain`) into
the build folder (:func:`fmubuild.work_dir`), named by the hash of its source, and loaded with
``ctypes.PyDLL``: the GIL stays held, as in the Python loop, so a Python FMU's call takes it back at once.
"""
from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from orchestrate.cosim.components import FmuComponent, call_error, converts
from orchestrate.cosim.interrupt import Interrupted, pending, pending_flag

__all__ = ["LoopUnavailable", "SOURCE", "Steps", "library", "problems"]

log = logging.getLogger("orchestrate")

SOURCE = Path(__file__).with_name("loop.c")

_DOUBLE_P, _I64_P = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int64)
_OP_GET, _OP_SET, _OP_STEP, _OP_RECORD = 0, 1, 2, 3
_RAN, _STOPPED, _FAILED = 0, 1, 2
_CALLS = {_OP_GET: "fmi2GetReal", _OP_SET: "fmi2SetReal", _OP_STEP: "fmi2DoStep"}


class LoopUnavailable(RuntimeError):
    """The compiled loop cannot run here (no compiler, a compile error, another platform); the message
    says why."""


class _Unit(ctypes.Structure):
    _fields_ = [("instance", ctypes.c_void_p), ("set_real", ctypes.c_void_p), ("get_real", ctypes.c_void_p),
                ("step", ctypes.c_void_p), ("in_vr", ctypes.POINTER(ctypes.c_uint)), ("in_col", _I64_P),
                ("in_factor", _DOUBLE_P), ("in_offset", _DOUBLE_P), ("in_converted", ctypes.POINTER(ctypes.c_uint8)),
                ("in_values", _DOUBLE_P), ("n_in", ctypes.c_int64), ("out_vr", ctypes.POINTER(ctypes.c_uint)),
                ("n_out", ctypes.c_int64), ("out_offset", ctypes.c_int64)]


class _Op(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int32), ("unit", ctypes.c_int32), ("h", ctypes.c_double)]


class _Loop(ctypes.Structure):
    _fields_ = [("units", ctypes.POINTER(_Unit)), ("ops", ctypes.POINTER(_Op)), ("phase_start", _I64_P),
                ("divisors", _I64_P), ("n_phases", ctypes.c_int64), ("period", ctypes.c_int64),
                ("cur", _DOUBLE_P), ("width", ctypes.c_int64), ("t0", ctypes.c_double), ("h", ctypes.c_double),
                ("every", ctypes.c_int64), ("rec", _DOUBLE_P), ("rec_base", ctypes.c_int64), ("ring", _DOUBLE_P),
                ("ring_base", ctypes.c_int64), ("stamps", _DOUBLE_P), ("stop", ctypes.POINTER(ctypes.c_int32)),
                ("k_done", ctypes.c_int64), ("failed_op", ctypes.c_int32), ("status", ctypes.c_int32)]


def _compile(out: Path) -> None:
    from fmubuild import toolchain
    from fmubuild.launcher import WARNINGS

    try:
        cc = toolchain.cc()
    except toolchain.ToolchainUnavailable as e:
        raise LoopUnavailable(str(e)) from None
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        # built beside its final name and renamed: two processes building at once each install a whole library
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
    except OSError as e:
        raise LoopUnavailable(f"cannot write the compiled loop into {out.parent}: {e}") from None
    os.close(fd)
    cmd = [*cc, "-shared", "-fPIC", "-O2", "-g0", "-s", *WARNINGS, "-o", tmp, str(SOURCE)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise LoopUnavailable(f"compiling {SOURCE.name} failed:\n{' '.join(cmd)}\n{res.stderr}")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


#: the loaded library, or why it cannot be had (built and tried once per process)
_LIBRARY: dict[str, ctypes.PyDLL | LoopUnavailable] = {}


def library() -> ctypes.PyDLL:
    """The compiled loop, built on first use; :class:`LoopUnavailable` when it cannot be (said once per
    process in the log: runs that could use it step in the Python loop)."""
    if "lib" not in _LIBRARY:
        try:
            _LIBRARY["lib"] = _load()
        except LoopUnavailable as e:
            log.warning("the compiled loop is unavailable, runs step in the Python loop: %s", e)
            _LIBRARY["lib"] = e
    lib = _LIBRARY["lib"]
    if isinstance(lib, LoopUnavailable):
        raise lib
    return lib


def _load() -> ctypes.PyDLL:
    if sys.platform != "linux" or platform.machine() != "x86_64":
        raise LoopUnavailable(f"the compiled loop is built for x86-64 Linux, not {sys.platform} {platform.machine()}")
    from fmubuild import work_dir

    source = SOURCE.read_bytes()
    path = work_dir("loop") / f"loop-{hashlib.sha256(source).hexdigest()[:16]}.so"
    if not path.is_file():
        log.debug("compiling the master's loop into %s", path)
        _compile(path)
    try:
        lib = ctypes.PyDLL(str(path))
    except OSError as e:
        raise LoopUnavailable(f"{path} does not load: {e}") from None
    lib.sarc_loop_run.argtypes = [ctypes.POINTER(_Loop), ctypes.c_int64, ctypes.c_int64]
    lib.sarc_loop_run.restype = ctypes.c_int
    return lib


def problems(config, names: Sequence[str]) -> list[str]:
    """Why ``loop = 'compiled'`` cannot step the components ``names`` of a run of ``config`` (empty when it
    can, or when the loop asked for is another): every component must be an FMU (backend 'fmu'), and the
    library must build here."""
    if config.loop != "compiled":
        return []
    if config.backend != "fmu":
        return [f"loop = 'compiled': the compiled loop steps FMUs only, and {', '.join(names)} run in-process "
                f"(backend {config.backend!r}); allowed with backend 'fmu'"]
    try:
        library()
    except LoopUnavailable as e:
        return [f"loop = 'compiled': {e}"]
    return []


def _array(ctype, values) -> ctypes.Array:
    values = list(values)
    return (ctype * max(len(values), 1))(*values)


def _pointer(array: np.ndarray | None) -> _DOUBLE_P:
    return array.ctypes.data_as(_DOUBLE_P) if array is not None and array.size else _DOUBLE_P()


class Steps:
    """The stepper of :func:`orchestrate.cosim.master._loop` in compiled code: the program of the plan's
    phases (as ``master._phases`` composes them) over the FMUs ``comps``."""

    def __init__(self, plan, comps: Mapping[str, FmuComponent], period: int, phases: Mapping[int, tuple],
                 cur: ctypes.Array, recorder, watch, stamps: np.ndarray | None):
        self.lib = library()
        names = list(comps)
        index = {n: i for i, n in enumerate(names)}
        self.keep: list[object] = []  # every array the C structures point into, alive as long as this
        units = (_Unit * len(names))()
        for i, name in enumerate(names):
            self._unit(units[i], comps[name], plan.bindings[name])
        ops: list[tuple[int, int, float]] = []
        starts, divisors = [0], sorted(phases)
        for p in divisors:
            publish, load, first, second, post = phases[p]
            ops += [(_OP_GET, index[n], 0.0) for n, _ in publish]
            ops += [(_OP_SET, index[n], 0.0) for n, _ in load]
            for n, put, _, hc, get in first:
                ops += ([(_OP_SET, index[n], 0.0)] if put is not None else []) + [(_OP_STEP, index[n], hc)] + \
                       ([(_OP_GET, index[n], 0.0)] if get is not None else [])
            ops += [(_OP_SET, index[n], 0.0) for n, _ in second]
            ops.append((_OP_RECORD, -1, 0.0))
            for n, _, _, hc, get in post:
                ops += [(_OP_STEP, index[n], hc)] + ([(_OP_GET, index[n], 0.0)] if get is not None else [])
            starts.append(len(ops))
        self.ops = [(kind, names[u] if u >= 0 else None) for kind, u, _ in ops]
        op_array = _array(_Op, [_Op(k, u, hc) for k, u, hc in ops])
        start_array, divisor_array = _array(ctypes.c_int64, starts), _array(ctypes.c_int64, divisors)
        self.keep += [units, op_array, start_array, divisor_array]
        self.loop = _Loop(units=units, ops=op_array, phase_start=start_array, divisors=divisor_array,
                          n_phases=len(divisors), period=period,
                          cur=ctypes.cast(cur, _DOUBLE_P), width=len(cur), t0=plan.start_time, h=plan.step_size,
                          every=plan.record_every,
                          # NULL for a record with no column and for a ring the check does not keep
                          rec=_pointer(recorder.data), ring=_pointer(watch.data), stamps=_pointer(stamps),
                          stop=ctypes.pointer(pending_flag))
        self.loop_ref = ctypes.byref(self.loop)
        #: (grid instant, component) of the call that failed, or of the signal (component None)
        self.failed_at: tuple[int, str | None] | None = None

    def _unit(self, u: _Unit, comp: FmuComponent, binding) -> None:
        dll, refs = comp.slave.dll, comp.interface.variables
        routes = sorted(binding.routes)
        in_vr = _array(ctypes.c_uint, [refs[n].valueReference for n in binding.inputs])
        in_col = _array(ctypes.c_int64, [j for _, j, _, _ in routes])
        factor = _array(ctypes.c_double, [f for _, _, f, _ in routes])
        offset = _array(ctypes.c_double, [o for _, _, _, o in routes])
        converted = _array(ctypes.c_uint8, [converts(f, o) for _, _, f, o in routes])
        values = _array(ctypes.c_double, [0.0] * len(binding.inputs))
        out_vr = _array(ctypes.c_uint, [refs[n].valueReference for n in binding.outputs])
        self.keep += [in_vr, in_col, factor, offset, converted, values, out_vr]
        u.instance = comp.slave.component
        u.set_real = ctypes.cast(dll.fmi2SetReal, ctypes.c_void_p).value
        u.get_real = ctypes.cast(dll.fmi2GetReal, ctypes.c_void_p).value
        u.step = ctypes.cast(dll.fmi2DoStep, ctypes.c_void_p).value
        u.in_vr, u.in_col, u.in_factor, u.in_offset = in_vr, in_col, factor, offset
        u.in_converted, u.in_values, u.n_in = converted, values, len(binding.inputs)
        u.out_vr, u.n_out, u.out_offset = out_vr, len(binding.outputs), binding.offset

    def run(self, k_begin: int, k_end: int, base: int, ring_base: int) -> None:
        """Step the grid instants [k_begin, k_end) (``base``, ``ring_base``: the record's and the ring's
        first row); a failed call raises fmpy's ``FMICallException`` as :func:`~orchestrate.cosim.components.checked`
        does, a signal :class:`Interrupted`, and ``failed_at`` says where."""
        loop = self.loop
        loop.rec_base, loop.ring_base = base, ring_base
        outcome = self.lib.sarc_loop_run(self.loop_ref, k_begin, k_end)
        if outcome == _RAN:
            return
        if outcome == _STOPPED:
            self.failed_at = (loop.k_done, None)
            raise Interrupted(pending[0])
        kind, name = self.ops[loop.failed_op]
        self.failed_at = (loop.k_done, name)
        raise call_error(name, _CALLS[kind], loop.status)
