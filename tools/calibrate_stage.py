"""Calibrate the hardware-like Chapter 2 stage on ONE number of Table 2.1: PID's e_M = 23.1 µm.

The stage (orchestrate/scenarios/systems/ch2_stage.ssd) adds to the reference plant a set of unmodelled
effects chosen a priori (LuGre friction with a Stribeck peak where the controllers assume
Coulomb–viscous, 0.1 µm encoder interpolation noise, a 1 N white force disturbance) and one calibrated
effect: a position-periodic cogging/ripple force A_c sin(2 pi x / 30 mm). This script finds A_c by
bisection so that the PID baseline's e_M over the 40 s S2.5 run equals the thesis's 23.1 µm; every other
controller and condition then uses the stage as is.

    .venv/bin/python tools/calibrate_stage.py     # prints A_c; copy it into ch2_stage.ssd
"""
from __future__ import annotations

import sys

from orchestrate import scenario
from orchestrate.run import RunOptions, run

TARGET_UM = 23.1


def pid_em(amplitude: float) -> float:
    o = run(scenario.load("ch2-p2p-pid"), RunOptions(backend="core", set={"plant": {"cogging_amplitude": amplitude}}))
    if not o.ok:
        raise RuntimeError(o.result.failure["message"])
    return o.metrics["eM_um"]


def main() -> int:
    lo, hi = 0.0, 30.0
    e_lo, e_hi = pid_em(lo), pid_em(hi)
    print(f"A_c = {lo:g} N: PID eM {e_lo:.3f} µm; A_c = {hi:g} N: {e_hi:.3f} µm", flush=True)
    if not e_lo < TARGET_UM < e_hi:
        print(f"target {TARGET_UM} µm is not bracketed", file=sys.stderr)
        return 1
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        e = pid_em(mid)
        print(f"A_c = {mid:.4f} N: PID eM {e:.3f} µm", flush=True)
        lo, hi = (mid, hi) if e < TARGET_UM else (lo, mid)
        if hi - lo < 0.02:
            break
    print(f"calibrated cogging_amplitude = {0.5 * (lo + hi):.2f} N")
    return 0


if __name__ == "__main__":
    sys.exit(main())
