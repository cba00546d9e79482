"""Calibrate the hardware-like Chapter 2 stage on ONE number of Table 2.1.

The stage (orchestrate/scenarios/systems/ch2_stage.ssd) adds to the reference plant a set of unmodelled
effects chosen a priori (LuGre friction with a Stribeck peak where the controllers assume
Coulomb–viscous, 0.1 µm encoder interpolation noise, a 1 N white force disturbance) and one calibrated
effect: a position-periodic cogging/ripple force A_c sin(2 pi x / 30 mm). This script finds A_c by
bisection so that one controller's e_M over the 40 s S2.5 run equals the thesis's value; every other
controller and condition then uses the stage as is.

The number used is SARC's e_M = 27.6 µm: on the ideal plant SARC gives 4.7 µm, so the unmodelled
effects make up most of that hardware number, while PID's 23.1 µm is mostly its own acceleration error
without feedforward (17.6 µm on the ideal plant) and says little about them. (Calibrated on PID's e_M
instead, A_c = 6.76 N; the Ch. 2 report then gives e_M = 10.9 µm for SARC and 6.76 µm for SDCARC.)

    .venv/bin/python tools/calibrate_stage.py [--scenario ch2-p2p-sarc --target 27.6]
"""
from __future__ import annotations

import argparse
import sys

from orchestrate import scenario
from orchestrate.api import simulate


def e_m(name: str, amplitude: float) -> float:
    o = simulate(scenario.load(name).set("plant.cogging_amplitude", amplitude), backend="core")
    return o.metrics["eM_um"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="ch2-p2p-sarc")
    ap.add_argument("--target", type=float, default=27.6, help="the thesis's e_M [µm] for that scenario")
    ap.add_argument("--hi", type=float, default=40.0, help="upper end of the search [N]")
    args = ap.parse_args(argv)
    lo, hi = 0.0, args.hi
    e_lo, e_hi = e_m(args.scenario, lo), e_m(args.scenario, hi)
    print(f"A_c = {lo:g} N: eM {e_lo:.3f} µm; A_c = {hi:g} N: {e_hi:.3f} µm", flush=True)
    if not e_lo < args.target < e_hi:
        print(f"target {args.target} µm is not bracketed", file=sys.stderr)
        return 1
    while hi - lo > 0.02:
        mid = 0.5 * (lo + hi)
        e = e_m(args.scenario, mid)
        print(f"A_c = {mid:.4f} N: eM {e:.3f} µm", flush=True)
        lo, hi = (mid, hi) if e < args.target else (lo, mid)
    print(f"calibrated cogging_amplitude = {0.5 * (lo + hi):.2f} N")
    return 0


if __name__ == "__main__":
    sys.exit(main())
