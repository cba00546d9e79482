"""Chapter 2: PID, SARC and SDCARC with known mass on the hardware-like stage (Table 2.1, Figs. 2.6–2.24)."""
from __future__ import annotations

import numpy as np

from orchestrate.reports.runner import Chapter, Claim, Outcomes, RunSpec, tracking_error

__all__ = ["CHAPTER", "RUNS", "TABLE_2_1"]

#: (controller, condition) -> the thesis's e_M, e_F [µm], L2[e] [µm], L2[u] [V], C_u
TABLE_2_1: dict[tuple[str, str], tuple[float, ...]] = {
    ("PID", "no disturbance"): (23.1, 22.5, 3.89, 1.02, 0.191),
    ("SARC", "no disturbance"): (27.6, 26.8, 5.06, 1.09, 0.146),
    ("SDCARC", "no disturbance"): (11.1, 10.4, 1.82, 1.02, 0.352),
    ("PID", "1 V disturbance"): (33.0, 23.0, 4.57, 1.41, 0.138),
    ("SARC", "1 V disturbance"): (31.0, 26.7, 5.18, 1.34, 0.118),
    ("SDCARC", "1 V disturbance"): (15.2, 11.4, 2.45, 1.26, 0.285),
}
_CONTROLLERS = (("pid", "PID"), ("sarc", "SARC"), ("sdcarc", "SDCARC"))
_CONDITIONS = (("ch2-p2p", "no disturbance"), ("ch2-p2p-dist1v", "1 V disturbance"),
               ("ch2-strike6v", "6 V strike, 4 V limit"))
RUNS = tuple(RunSpec(f"{prefix}-{law}", ctrl, cond, thesis=TABLE_2_1.get((ctrl, cond)))
             for prefix, cond in _CONDITIONS for law, ctrl in _CONTROLLERS) + (
    RunSpec("ch2-step-sarc", "SARC", "step reference"),)


def _best(outs: Outcomes, cond_prefix: str, key: str) -> tuple[bool, str]:
    vals = {c: outs[f"{cond_prefix}-{c}"].metrics[key] for c, _ in _CONTROLLERS}
    ok = vals["sdcarc"] < min(vals["pid"], vals["sarc"])
    return ok, ", ".join(f"{c.upper()} {v:.3g} µm" for c, v in vals.items())


def _last_dwell(still: np.ndarray, t: np.ndarray, min_s: float = 0.5) -> np.ndarray:
    """Mask of the last run of ``still`` samples lasting at least ``min_s``."""
    mask = np.zeros_like(still)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], still.astype(np.int8), [0]))))
    for a, b in reversed(list(zip(edges[::2], edges[1::2]))):
        if t[b - 1] - t[a] >= min_s:
            mask[a:b] = True
            break
    return mask


def _strike(outs: Outcomes, name: str, law_saturates: bool) -> tuple[bool, str]:
    """Saturation at the 4 V limit, peak error, and the error at steady state after the strike.

    Steady state = the last dwell phase of the run (v_d = 0), seconds after the strike, as the thesis's
    zoom on the set point long after the strike (S2.8, 35–41 s for a strike at 25.9 s). Recovery itself
    takes seconds at the 4 V limit: sigma1 caps the return speed at M1 (20–30 mm/s) for a 50 mm error.
    """
    o = outs[name]
    e, t, u = tracking_error(o), o.time, o["controller.u"]
    peak = float(np.max(np.abs(e)))
    sat = bool(np.max(np.abs(u)) >= 4.0 - 1e-9)
    dwell = _last_dwell(o["trajectory.v_d"] == 0.0, t)
    tail = float(np.max(np.abs(e[dwell]))) if dwell.any() else float("nan")
    ok = (sat and 0.01 <= peak <= 0.5 and tail <= 2e-6 * (1 + 1e-9)) if law_saturates else peak > 1.0
    span = f"{t[dwell][0]:.3g}–{t[dwell][-1]:.3g} s" if dwell.any() else "none"
    return ok, (f"peak |e| {peak * 1e3:.3g} mm, saturated at 4 V: {sat}, max |e| in the last dwell ({span}) "
                f"{tail * 1e6:.3g} µm")


def _step(outs: Outcomes) -> tuple[bool, str]:
    o = outs["ch2-step-sarc"]
    e, t, u = tracking_error(o), o.time, o["controller.u"]
    full = bool(np.max(u) >= 10.0 - 1e-9 and np.min(u) <= -10.0 + 1e-9)
    outside = np.nonzero(np.abs(e) > 10e-6)[0]
    t_in = float(t[outside[-1] + 1]) if len(outside) and outside[-1] + 1 < len(t) else float("nan")
    final = float(np.abs(e[-1]))
    ok = full and np.isfinite(t_in) and final <= 10e-6
    return ok, (f"±10 V used: {full}; inside ±10 µm from {t_in:.3g} s on (thesis ≈0.12 s); "
                f"final |e| {final * 1e6:.3g} µm")


def _dwell(outs: Outcomes) -> tuple[bool, str]:
    o = outs["ch2-p2p-sarc"]
    e, t = tracking_error(o), o.time
    vd = o["trajectory.v_d"]
    # dwell samples at least 0.5 s after a move ended, in the second half of the run
    still = np.abs(vd) == 0.0
    k = np.arange(len(still))
    since_move = k - np.maximum.accumulate(np.where(still, -1, k))  # samples since the last moving one
    mask = still & (since_move > int(0.5 / (t[1] - t[0]))) & (t > t[-1] / 2)
    dwell_err = float(np.max(np.abs(e[mask]))) if mask.any() else float("nan")
    u_max = float(np.max(np.abs(o["controller.u"])))
    return (dwell_err <= 1e-6 * (1 + 1e-9) and u_max <= 5.0,
            f"dwell |e| ≤ {dwell_err * 1e6:.3g} µm, max |u| {u_max:.3g} V")


CHAPTER = Chapter(
    name="ch2",
    title="Chapter 2: PID, SARC and SDCARC with known mass (Table 2.1, Figs. 2.6–2.24)",
    notes=("All runs use the hardware-like stage `systems/ch2_stage.ssd`: the reference plant plus one set of "
           "unmodelled effects, the same for every controller and condition — LuGre friction with a Stribeck peak "
           "(the controllers assume Coulomb–viscous friction), 0.1 µm encoder noise before the 1 µm quantization, "
           "a 1 N white force disturbance, and a ripple force A_c sin(2πx/30 mm) with A_c = 21.87 N calibrated on "
           "ONE number of Table 2.1, SARC's e_M = 27.6 µm (`tools/calibrate_stage.py`); every other number below is a "
           "prediction of that stage."),
    runs=RUNS,
    claims=(
        Claim("S2.1: SARC's dwell (steady-state) error is within 1 µm and its input within ±5 V", _dwell),
        Claim("S2.5: SDCARC has the smallest e_M of the three controllers (no disturbance)",
              lambda o: _best(o, "ch2-p2p", "eM_um")),
        Claim("S2.5: SDCARC has the smallest e_F of the three controllers (no disturbance)",
              lambda o: _best(o, "ch2-p2p", "eF_um")),
        Claim("S2.6: SDCARC has the smallest e_M with the 1 V disturbance",
              lambda o: _best(o, "ch2-p2p-dist1v", "eM_um")),
        Claim("S2.6: SDCARC has the smallest e_F with the 1 V disturbance",
              lambda o: _best(o, "ch2-p2p-dist1v", "eF_um")),
        Claim("S2.7: PID becomes unstable through integrator windup under the strike (error > 1 m)",
              lambda o: _strike(o, "ch2-strike6v-pid", False)),
        Claim("S2.8: SARC saturates at 4 V, the error reaches tens of mm and returns to within 2 encoder counts",
              lambda o: _strike(o, "ch2-strike6v-sarc", True)),
        Claim("S2.8: SDCARC saturates at 4 V, the error reaches tens of mm and returns to within 2 encoder counts",
              lambda o: _strike(o, "ch2-strike6v-sdcarc", True)),
        Claim("S2.4: the step run uses the full ±10 V and settles inside ±10 µm", _step),
    ),
)
