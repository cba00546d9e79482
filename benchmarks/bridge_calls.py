"""Per-call cost of an FMU's native bridge, through raw ctypes (no fmpy wrapper in the timed loop).

``python benchmarks/bridge_calls.py [FMU_DIR]`` (default ``dist/fmus``) times, on the Trajectory FMU,
one ``fmi2GetReal`` of its three outputs and one ``fmi2DoStep`` of 0.4 ms, each the median of 7 rounds of
20 000 calls, and prints one line per call in µs. Run it on two builds (e.g. before and after a change
of the launcher) in the same Python to compare them; docs/decisions.md holds the measured numbers.
"""
from __future__ import annotations

import argparse
import ctypes
import statistics
import sys
import tempfile
import time
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

ROUNDS, CALLS, H = 7, 20_000, 0.0004


def _per_call(fn) -> float:
    times = []
    for _ in range(ROUNDS):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) / CALLS * 1e6)
    return statistics.median(times)


def measure(fmu: Path) -> dict[str, float]:
    """µs per call of fmi2GetReal (3 values) and fmi2DoStep on the unzipped ``fmu``."""
    with tempfile.TemporaryDirectory(prefix="sarc_bridge_bench_") as tmp:
        d = Path(extract(str(fmu), tmp))
        md = read_model_description(str(d))
        lib = ctypes.CDLL(str(d / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"))
        lib.fmi2Instantiate.restype = ctypes.c_void_p
        lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                        ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(lambda *args: None)
        c = lib.fmi2Instantiate(b"bench", 1, md.guid.encode(), (d / "resources").as_uri().encode(),
                                ctypes.byref(callbacks), 0, 0)
        if not c:
            raise RuntimeError(f"{fmu}: fmi2Instantiate returned NULL")
        c = ctypes.c_void_p(c)
        for name, args in (("fmi2SetupExperiment", (0, ctypes.c_double(0), ctypes.c_double(0), 0, ctypes.c_double(0))),
                           ("fmi2EnterInitializationMode", ()), ("fmi2ExitInitializationMode", ())):
            if getattr(lib, name)(c, *args) != 0:
                raise RuntimeError(f"{fmu}: {name} failed")
        outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"][:3]
        vr = (ctypes.c_uint * len(outputs))(*outputs)
        values = (ctypes.c_double * len(outputs))()
        get_real, do_step = lib.fmi2GetReal, lib.fmi2DoStep
        do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        n = len(outputs)

        def gets():
            for _ in range(CALLS):
                get_real(c, vr, n, values)

        clock = [0]

        def steps():
            k = clock[0]
            for _ in range(CALLS):
                do_step(c, k * H, H, 1)
                k += 1
            clock[0] = k

        out = {f"fmi2GetReal ({n} values)": _per_call(gets), "fmi2DoStep": _per_call(steps)}
        lib.fmi2Terminate(c)
        lib.fmi2FreeInstance(c)
        return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fmu_dir", nargs="?", type=Path, default=Path("dist/fmus"))
    args = ap.parse_args(argv)
    for call, us in measure(args.fmu_dir / "Trajectory.fmu").items():
        print(f"{call}: {us:.3f} µs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
