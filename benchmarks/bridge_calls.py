"""Per-call cost of an FMU's native bridge, through raw ctypes (no fmpy wrapper in the timed loop).

``python benchmarks/bridge_calls.py [FMU_DIR ...]`` (default ``dist/fmus``) times, on each build's
Trajectory FMU, one ``fmi2GetReal`` of its three outputs, one ``fmi2SetReal`` of its inputs (to the values
they have), one ``fmi2DoStep`` of 0.4 ms, and a communication step of a master (set, step, get): 15 rounds
of 20 000 calls, the builds in alternation in one process, the least round per call in µs. Give two builds
(e.g. before and after a change of the launcher) to compare them; docs/decisions.md holds the numbers.
"""
from __future__ import annotations

import argparse
import ctypes
import sys
import tempfile
import time
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

ROUNDS, CALLS, H = 15, 20_000, 0.0004


class Bench:
    """One instance of the Trajectory FMU of ``fmu_dir``, initialized, with its four timed loops."""

    def __init__(self, fmu_dir: Path, tmp: Path):
        fmu = fmu_dir / "Trajectory.fmu"
        d = Path(extract(str(fmu), str(tmp)))
        md = read_model_description(str(d))
        lib = ctypes.CDLL(str(d / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"))
        lib.fmi2Instantiate.restype = ctypes.c_void_p
        lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                        ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = fmi2CallbackLoggerTYPE(lambda *args: None)
        c = lib.fmi2Instantiate(b"bench", 1, md.guid.encode(), (d / "resources").as_uri().encode(),
                                ctypes.byref(self.callbacks), 0, 0)
        if not c:
            raise RuntimeError(f"{fmu}: fmi2Instantiate returned NULL")
        self.c, self.lib = ctypes.c_void_p(c), lib
        for name, args in (("fmi2SetupExperiment", (0, ctypes.c_double(0), ctypes.c_double(0), 0, ctypes.c_double(0))),
                           ("fmi2EnterInitializationMode", ()), ("fmi2ExitInitializationMode", ())):
            if getattr(lib, name)(self.c, *args) != 0:
                raise RuntimeError(f"{fmu}: {name} failed")
        outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"][:3]
        self.n = len(outputs)
        self.vr = (ctypes.c_uint * self.n)(*outputs)
        self.values = (ctypes.c_double * self.n)()
        inputs = [v.valueReference for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
        self.n_in = len(inputs)
        self.vr_in = (ctypes.c_uint * self.n_in)(*inputs)
        self.inputs = (ctypes.c_double * self.n_in)()
        if lib.fmi2GetReal(self.c, self.vr_in, self.n_in, self.inputs) != 0:
            raise RuntimeError(f"{fmu}: fmi2GetReal of the inputs failed")
        lib.fmi2DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
        self.k = 0

    def gets(self) -> float:
        get_real, c, vr, n, values = self.lib.fmi2GetReal, self.c, self.vr, self.n, self.values
        t0 = time.perf_counter()
        for _ in range(CALLS):
            get_real(c, vr, n, values)
        return (time.perf_counter() - t0) / CALLS * 1e6

    def sets(self) -> float:
        set_real, c, vr, n, values = self.lib.fmi2SetReal, self.c, self.vr_in, self.n_in, self.inputs
        t0 = time.perf_counter()
        for _ in range(CALLS):
            set_real(c, vr, n, values)
        return (time.perf_counter() - t0) / CALLS * 1e6

    def cycles(self) -> float:
        lib, c, k = self.lib, self.c, self.k
        set_real, do_step, get_real = lib.fmi2SetReal, lib.fmi2DoStep, lib.fmi2GetReal
        vr_in, n_in, inputs, vr, n, values = self.vr_in, self.n_in, self.inputs, self.vr, self.n, self.values
        t0 = time.perf_counter()
        for _ in range(CALLS):
            set_real(c, vr_in, n_in, inputs)
            if do_step(c, k * H, H, 1) != 0:
                raise RuntimeError(f"fmi2DoStep at step {k} failed")
            get_real(c, vr, n, values)
            k += 1
        self.k = k
        return (time.perf_counter() - t0) / CALLS * 1e6

    def steps(self) -> float:
        do_step, c, k = self.lib.fmi2DoStep, self.c, self.k
        t0 = time.perf_counter()
        for _ in range(CALLS):
            if do_step(c, k * H, H, 1) != 0:
                raise RuntimeError(f"fmi2DoStep at step {k} failed")
            k += 1
        self.k = k
        return (time.perf_counter() - t0) / CALLS * 1e6


def measure(fmu_dirs: list[Path]) -> dict[Path, dict[str, float]]:
    """µs per call (the least of the rounds: the machine's other load only adds) of fmi2GetReal (3 values),
    fmi2SetReal, fmi2DoStep and set + step + get on each of ``fmu_dirs``' Trajectory FMU, the builds
    measured in alternation."""
    with tempfile.TemporaryDirectory(prefix="sarc_bridge_bench_") as tmp:
        benches = {d: Bench(d, Path(tmp, str(i))) for i, d in enumerate(fmu_dirs)}
        timed = {"fmi2GetReal (3 values)": Bench.gets, "fmi2SetReal (inputs)": Bench.sets, "fmi2DoStep": Bench.steps,
                 "set + step + get": Bench.cycles}
        best = {d: dict.fromkeys(timed, float("inf")) for d in fmu_dirs}
        for _ in range(ROUNDS):
            for d, b in benches.items():
                for call, run in timed.items():
                    best[d][call] = min(best[d][call], run(b))
        for b in benches.values():
            b.lib.fmi2Terminate(b.c)
            b.lib.fmi2FreeInstance(b.c)
        return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fmu_dirs", nargs="*", type=Path, default=[Path("dist/fmus")])
    args = ap.parse_args(argv)
    for d, calls in measure(args.fmu_dirs).items():
        for call, us in calls.items():
            print(f"{d}: {call}: {us:.3f} µs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
