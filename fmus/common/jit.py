"""Compiled inner loops: ``@kernel`` compiles a scalar-math function with numba when it is importable.

The decorated function is plain Python: the source the cores read and the one numba compiles are the
same text, and without numba (or with ``SARC_JIT=0`` in the environment) it runs interpreted. Compiled
and interpreted give the same numbers bit for bit: numba is used without fastmath (no reassociation, no
fused multiply-add) and calls the same libm ``exp``/``sin``/``atan`` as CPython; ``tests/test_jit.py``
checks it on whole runs. ``error_model="numpy"`` only drops the ZeroDivisionError checks: the kernels'
divisors are bounded away from zero by the parameter ranges, and a non-finite result is caught by the
adapter's output check like any other.

Why: the LuGre stage takes 40 RK4 sub-steps per 0.4 ms step, about 55 µs interpreted and 4 µs compiled;
the rest of a closed-loop step is a few µs of scalar Python, where numba's per-call cost (~0.4 µs)
would not pay. Compilation is lazy (per process, ~0.5 s per kernel used); the plant compiles its kernel
in ``initialize``, so a first fmi2DoStep is not half a second long.

Not ``cache=True``: with numba's on-disk cache, processes that ran the kernels inside pythonfmu FMUs
aborted at exit now and then ("corrupted double-linked list", 3 of 24 runs of one 4 s closed loop;
valgrind shows a dict freed twice during interpreter finalization); without the cache, 0 of 28.
"""
from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)

ENABLED = os.environ.get("SARC_JIT", "1").strip().lower() not in ("0", "false", "no", "off")
_njit = None
if ENABLED:
    try:
        from numba import njit as _njit
    except ImportError as exc:  # the project pins numba; without it the cores still run, only slower
        log.warning("numba not importable (%s): the plant's RK4 runs interpreted", exc)
        ENABLED = False


def kernel(fn):
    """``fn`` compiled (lazily, on first call) when numba is enabled, else ``fn`` itself.

    Either way ``result.py_func`` is the interpreted function.
    """
    if not ENABLED:
        fn.py_func = fn
        return fn
    return _njit(cache=False, error_model="numpy")(fn)
