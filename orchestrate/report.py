"""``orchestrate report CHAPTER``: run a chapter's scenarios and write ``report.md`` with figures.

Each report puts the thesis's numbers beside ours (with their ratio) and checks every qualitative claim
of the spec's §6.1 for that chapter with a measured yes/no. Everything in the report comes from the runs
it just made; nothing is typed in by hand except the thesis's own numbers (spec §6.2–§6.3).
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from orchestrate import plots, scenario
from orchestrate import api
from orchestrate.api import SimulationResult as Outcome
from orchestrate.scenario import RunOptions

log = logging.getLogger("orchestrate")

INDICES = (("eM_um", "e_M [µm]"), ("eF_um", "e_F [µm]"), ("L2e_um", "L2[e] [µm]"), ("L2u_V", "L2[u] [V]"),
           ("Cu", "C_u [-]"))


@dataclass(frozen=True)
class Claim:
    text: str
    check: Callable[[dict[str, Outcome]], tuple[bool, str]]


@dataclass(frozen=True)
class Chapter:
    name: str
    title: str
    #: (scenario, controller label, condition label[, {component: {param: value}} overrides[, key]])
    runs: tuple[tuple, ...]
    #: (controller, condition) -> thesis index values
    thesis: dict = field(default_factory=dict)
    claims: tuple[Claim, ...] = ()
    notes: str = ""
    figures: Callable[[dict[str, Outcome], Path], list[tuple[str, str]]] | None = None
    #: extra markdown tables made from the runs
    tables: Callable[[dict[str, Outcome]], list[str]] | None = None
    #: further metrics keys stored in report.json
    extra_indices: tuple[tuple[str, str], ...] = ()


def _spec(r: tuple) -> tuple[str, str, str, str, dict]:
    name, ctrl, cond = r[:3]
    over = r[3] if len(r) > 3 else {}
    key = r[4] if len(r) > 4 else name
    return key, name, ctrl, cond, over


def _err(o: Outcome) -> np.ndarray:
    s = o.scenario.metrics
    return o[s["position"]] - o[s["reference"]]


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    return f"{x:.4g}" if abs(x) < 1e4 else f"{x:.3e}"


# -- chapter 2 ---------------------------------------------------------------------------------------

TABLE_2_1 = {
    ("PID", "no disturbance"): (23.1, 22.5, 3.89, 1.02, 0.191),
    ("SARC", "no disturbance"): (27.6, 26.8, 5.06, 1.09, 0.146),
    ("SDCARC", "no disturbance"): (11.1, 10.4, 1.82, 1.02, 0.352),
    ("PID", "1 V disturbance"): (33.0, 23.0, 4.57, 1.41, 0.138),
    ("SARC", "1 V disturbance"): (31.0, 26.7, 5.18, 1.34, 0.118),
    ("SDCARC", "1 V disturbance"): (15.2, 11.4, 2.45, 1.26, 0.285),
}


def _best(outs, cond_prefix: str, key: str) -> tuple[bool, str]:
    vals = {c: outs[f"{cond_prefix}-{c}"].metrics[key] for c in ("pid", "sarc", "sdcarc")}
    ok = vals["sdcarc"] < min(vals["pid"], vals["sarc"])
    return ok, ", ".join(f"{c.upper()} {v:.3g} µm" for c, v in vals.items())


def _strike(outs, name: str, law_saturates: bool) -> tuple[bool, str]:
    """Saturation at the 4 V limit, peak error, and the error at steady state after the strike.

    Steady state = the last dwell phase of the run (v_d = 0), seconds after the strike, as the thesis's
    zoom on the set point long after the strike (S2.8, 35–41 s for a strike at 25.9 s). Recovery itself
    takes seconds at the 4 V limit: sigma1 caps the return speed at M1 (20–30 mm/s) for a 50 mm error.
    """
    o = outs[name]
    e, t, u = _err(o), o.time, o["controller.u"]
    peak = float(np.max(np.abs(e)))
    sat = bool(np.max(np.abs(u)) >= 4.0 - 1e-9)
    dwell = _last_dwell(o["trajectory.v_d"] == 0.0, t)
    tail = float(np.max(np.abs(e[dwell]))) if dwell.any() else float("nan")
    ok = (sat and 0.01 <= peak <= 0.5 and tail <= 2e-6 * (1 + 1e-9)) if law_saturates else peak > 1.0
    span = f"{t[dwell][0]:.3g}–{t[dwell][-1]:.3g} s" if dwell.any() else "none"
    return ok, (f"peak |e| {peak * 1e3:.3g} mm, saturated at 4 V: {sat}, max |e| in the last dwell ({span}) "
                f"{tail * 1e6:.3g} µm")


def _last_dwell(still: np.ndarray, t: np.ndarray, min_s: float = 0.5) -> np.ndarray:
    """Mask of the last run of ``still`` samples lasting at least ``min_s``."""
    mask = np.zeros_like(still)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], still.astype(np.int8), [0]))))
    for a, b in reversed(list(zip(edges[::2], edges[1::2]))):
        if t[b - 1] - t[a] >= min_s:
            mask[a:b] = True
            break
    return mask


def _step(outs) -> tuple[bool, str]:
    o = outs["ch2-step-sarc"]
    e, t, u = _err(o), o.time, o["controller.u"]
    full = bool(np.max(u) >= 10.0 - 1e-9 and np.min(u) <= -10.0 + 1e-9)
    outside = np.nonzero(np.abs(e) > 10e-6)[0]
    t_in = float(t[outside[-1] + 1]) if len(outside) and outside[-1] + 1 < len(t) else float("nan")
    final = float(np.abs(e[-1]))
    ok = full and np.isfinite(t_in) and final <= 10e-6
    return ok, f"±10 V used: {full}; inside ±10 µm from {t_in:.3g} s on (thesis ≈0.12 s); final |e| {final * 1e6:.3g} µm"


def _dwell(outs) -> tuple[bool, str]:
    o = outs["ch2-p2p-sarc"]
    e, t = _err(o), o.time
    vd = o["trajectory.v_d"]
    # dwell samples at least 0.5 s after a move ended, in the second half of the run
    still = np.abs(vd) == 0.0
    k = np.arange(len(still))
    since_move = k - np.maximum.accumulate(np.where(still, -1, k))  # samples since the last moving one
    mask = still & (since_move > int(0.5 / (t[1] - t[0]))) & (t > t[-1] / 2)
    dwell_err = float(np.max(np.abs(e[mask]))) if mask.any() else float("nan")
    u_max = float(np.max(np.abs(o["controller.u"])))
    return dwell_err <= 1e-6 * (1 + 1e-9) and u_max <= 5.0, f"dwell |e| ≤ {dwell_err * 1e6:.3g} µm, max |u| {u_max:.3g} V"


CH2 = Chapter(
    name="ch2",
    notes=("All runs use the hardware-like stage `systems/ch2_stage.ssd`: the reference plant plus one set of "
           "unmodelled effects, the same for every controller and condition — LuGre friction with a Stribeck peak "
           "(the controllers assume Coulomb–viscous friction), 0.1 µm encoder noise before the 1 µm quantization, a "
           "1 N white force disturbance, and a ripple force A_c sin(2πx/30 mm) with A_c = 21.87 N calibrated on ONE "
           "number of Table 2.1, SARC's e_M = 27.6 µm (`tools/calibrate_stage.py`); every other number below is a "
           "prediction of that stage."),
    title="Chapter 2: PID, SARC and SDCARC with known mass (Table 2.1, Figs. 2.6–2.24)",
    runs=(("ch2-p2p-pid", "PID", "no disturbance"), ("ch2-p2p-sarc", "SARC", "no disturbance"),
          ("ch2-p2p-sdcarc", "SDCARC", "no disturbance"), ("ch2-p2p-dist1v-pid", "PID", "1 V disturbance"),
          ("ch2-p2p-dist1v-sarc", "SARC", "1 V disturbance"), ("ch2-p2p-dist1v-sdcarc", "SDCARC", "1 V disturbance"),
          ("ch2-strike6v-pid", "PID", "6 V strike, 4 V limit"), ("ch2-strike6v-sarc", "SARC", "6 V strike, 4 V limit"),
          ("ch2-strike6v-sdcarc", "SDCARC", "6 V strike, 4 V limit"), ("ch2-step-sarc", "SARC", "step reference")),
    thesis=TABLE_2_1,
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


def _lugre_figures(outs: dict[str, Outcome], out: Path) -> list[tuple[str, str]]:
    figs = []
    for name in ("ch5-lugre-set1", "ch5-lugre-set2"):
        if name not in outs or not outs[name].ok:
            continue
        r = outs[name]
        fig, axes = plots.figure(3, size=(8, 7))
        t = r.time
        axes[0, 0].plot(t, r["plant.z"], lw=0.8, label="z (plant)")
        axes[0, 0].plot(t, r["controller.zf_hat1"], lw=0.8, ls="--", label="ẑ1")
        axes[0, 0].plot(t, r["controller.zf_hat2"], lw=0.8, ls=":", label="ẑ2")
        axes[0, 0].set_ylabel("bristle state [m]")
        axes[0, 0].legend(loc="upper right", fontsize=8)
        axes[1, 0].plot(t, r["plant.F_fric"], lw=0.8, label="friction f")
        axes[1, 0].plot(t, r["controller.f_hat"], lw=0.8, ls="--", label="estimate f̂")
        axes[1, 0].set_ylabel("friction [V]")
        axes[1, 0].legend(loc="upper right", fontsize=8)
        axes[2, 0].plot(t, (r["plant.x"] - r["trajectory.x_d"]) * 1e6, lw=0.7)
        axes[2, 0].set_ylabel("tracking error [µm]")
        axes[2, 0].set_xlabel("time [s]")
        for ax in axes[:, 0]:
            ax.grid(True, alpha=0.3)
        axes[0, 0].set_title(f"{name}: friction state, friction force and tracking error", fontsize=9)
        path = out / f"{name}-friction.png"
        fig.savefig(path, dpi=120)
        figs.append((f"{name}: friction state and its observers, friction and its estimate", path.name))
    return figs


def _lugre_max(outs, name: str, bound: float) -> tuple[bool, str]:
    o = outs[name]
    r = o
    e = r["plant.x"] - r["trajectory.x_d"]
    m = float(np.max(np.abs(e)))
    return m <= bound, f"max |e| over the run: {m * 1e6:.3g} µm (true position)"


CH5 = Chapter(
    name="ch5",
    title="Chapter 5: ARC with LuGre dynamic-friction compensation (Figs. 5.1–5.8)",
    runs=(("ch5-lugre-cv", "Coulomb–viscous ARC", "LuGre plant"), ("ch5-lugre-set1", "LuGre ARC set 1", "LuGre plant"),
          ("ch5-lugre-set2", "LuGre ARC set 2 (+d0)", "LuGre plant, 10 kHz")),
    claims=(
        Claim("LuGre ARC (set 1) has a smaller e_M than the Coulomb–viscous ARC on the LuGre plant",
              lambda o: (o["ch5-lugre-set1"].metrics["eM_um"] < o["ch5-lugre-cv"].metrics["eM_um"],
                         f"set 1 {o['ch5-lugre-set1'].metrics['eM_um']:.3g} µm vs CV "
                         f"{o['ch5-lugre-cv'].metrics['eM_um']:.3g} µm")),
        Claim("S5.1: set 1 keeps the error within ±1 µm", lambda o: _lugre_max(o, "ch5-lugre-set1", 1e-6)),
        Claim("S5.2: set 2 (with d0, 10 kHz) keeps the error within ±0.1 µm",
              lambda o: _lugre_max(o, "ch5-lugre-set2", 0.1e-6)),
    ),
    figures=_lugre_figures,
)

# -- chapter 3 ---------------------------------------------------------------------------------------

TABLE_3_1 = {  # m* [kg], eM_before [µm], eM_after [µm], ts5um [s]
    "ch3-p2p-mass-a": (3.27, 35.5, 11.8, None), "ch3-p2p-mass-b": (3.08, 85.7, 13.6, None),
    "ch3-p2p-mass-c": (3.22, 154.0, 18.0, None), "ch3-steplike-mass-a": (4.06, 76.7, 351.0, 0.342),
    "ch3-steplike-mass-b": (4.18, 3850.0, 303.0, 0.320), "ch3-steplike-mass-c": (4.0, 8000.0, 723.0, 0.321),
}
TRUE_MASS = 3.34
AUTO_P2P = {"estimator": {"batch_mode": "auto"}}
#: step-like: m* must come before braking, so no braking-balance requirement and a short settling window
AUTO_STEPLIKE = {"estimator": {"batch_mode": "auto", "auto_balance": 0.0, "auto_settle_window": 125}}
NO_REPLAN = {"trajectory": {"replan": False}}

_CH3_RUNS = []
for _r in "abc":
    _CH3_RUNS += [(f"ch3-p2p-mass-{_r}", "SARC, unknown mass", f"P2P ({_r}), fixed N = 2500"),
                  (f"ch3-p2p-mass-{_r}", "SARC, unknown mass", f"P2P ({_r}), automatic N", AUTO_P2P,
                   f"ch3-p2p-mass-{_r}+auto")]
for _r in "abc":
    _CH3_RUNS += [(f"ch3-steplike-mass-{_r}", "SARC, unknown mass", f"step-like ({_r}), fixed N = 175"),
                  (f"ch3-steplike-mass-{_r}", "SARC, unknown mass", f"step-like ({_r}), automatic N", AUTO_STEPLIKE,
                   f"ch3-steplike-mass-{_r}+auto"),
                  (f"ch3-steplike-mass-{_r}", "SARC, unknown mass", f"step-like ({_r}), N = 175, no replanning",
                   NO_REPLAN, f"ch3-steplike-mass-{_r}+noreplan")]


def _num(x, fmt="{:.4g}"):
    return "–" if x is None else fmt.format(x)


def _ch3_tables(outs: dict[str, Outcome]) -> list[str]:
    rows = ["## Table 3.1: ours (fixed N | automatic N) beside the thesis", "",
            "| run | m* [kg] fixed / auto / thesis | t(m*) [s] fixed / auto | e_M,bef [µm] fixed / auto / thesis "
            "| e_M,aft [µm] fixed / auto / thesis | t_s,5µm [s] fixed / auto / thesis |", "|---|---|---|---|---|---|"]
    for name, ref in TABLE_3_1.items():
        f, a = outs[name].metrics, outs[name + "+auto"].metrics
        rows.append(f"| `{name}` | {_num(f.get('m_star_kg'))} / {_num(a.get('m_star_kg'))} / {ref[0]} | "
                    f"{_num(f.get('t_m_star_s'))} / {_num(a.get('t_m_star_s'))} | "
                    f"{_num(f.get('eM_before_um'))} / {_num(a.get('eM_before_um'))} / {ref[1]} | "
                    f"{_num(f.get('eM_after_um'))} / {_num(a.get('eM_after_um'))} / {ref[2]} | "
                    f"{_num(f.get('ts5um_s'))} / {_num(a.get('ts5um_s'))} / {_num(ref[3])} |")
    rows += ["", f"Errors of m* against the plant's true mass {TRUE_MASS} kg:", "",
             "| run | fixed N | automatic N |", "|---|---|---|"]
    for name in TABLE_3_1:
        errs = []
        for key in (name, name + "+auto"):
            mk = outs[key].metrics.get("m_star_kg")
            errs.append("never valid" if mk is None else f"{(mk - TRUE_MASS) / TRUE_MASS * 100:+.1f} %")
        rows.append(f"| `{name}` | {errs[0]} | {errs[1]} |")
    rows += ["", "Step-like moves with and without replanning (N = 175):", "",
             "| range | t_s,5µm with replanning [s] | without [s] | move end with / without [s] |", "|---|---|---|---|"]
    for r in "abc":
        w, wo = outs[f"ch3-steplike-mass-{r}"], outs[f"ch3-steplike-mass-{r}+noreplan"]
        rows.append(f"| ({r}) | {_num(w.metrics.get('ts5um_s'))} | {_num(wo.metrics.get('ts5um_s'))} | "
                    f"{_move_end(w):.4g} / {_move_end(wo):.4g} |")
    return rows


def _move_end(o: Outcome) -> float:
    v = o["trajectory.v_d"]
    moving = np.nonzero(np.abs(v) > 0)[0]
    return float(o.time[moving[-1] + 1]) if moving.size and moving[-1] + 1 < len(v) else float("nan")


def _p2p_mass(outs, auto: bool) -> tuple[bool, str]:
    details, ok = [], True
    for r in "abc":
        m = outs[f"ch3-p2p-mass-{r}" + ("+auto" if auto else "")].metrics
        mk, tk = m.get("m_star_kg"), m.get("t_m_star_s")
        good = mk is not None and abs(mk - TRUE_MASS) <= 0.1 * TRUE_MASS and tk <= 1.5
        ok &= good
        details.append(f"({r}) {_num(mk)} kg at {_num(tk)} s")
    return ok, "; ".join(details)


def _p2p_after_below_before(outs) -> tuple[bool, str]:
    details, ok = [], True
    for r in "abc":
        m = outs[f"ch3-p2p-mass-{r}"].metrics
        b, a = m.get("eM_before_um"), m.get("eM_after_um")
        ok &= b is not None and a is not None and a < b
        details.append(f"({r}) {_num(b)} → {_num(a)} µm")
    return ok, "; ".join(details)


def _replan_shortens(outs) -> tuple[bool, str]:
    details, ok = [], True
    for r in "abc":
        w, wo = _move_end(outs[f"ch3-steplike-mass-{r}"]), _move_end(outs[f"ch3-steplike-mass-{r}+noreplan"])
        m = outs[f"ch3-steplike-mass-{r}"].metrics.get("m_star_kg")
        clipped = m is not None and m >= {"a": 12.4, "b": 6.0, "c": 4.0}[r] - 1e-9
        if not clipped:
            ok &= w < wo
        details.append(f"({r}) {w:.4g} s vs {wo:.4g} s" + (" (m* clipped at m_u: no replanning by design)" if clipped else ""))
    return ok, "; ".join(details)


def _settling(outs) -> tuple[bool, str]:
    vals = [outs[f"ch3-steplike-mass-{r}"].metrics.get("ts5um_s") for r in "abc"]
    ok = all(v is not None for v in vals)
    return ok, ", ".join(f"({r}) {_num(v)} s" for r, v in zip("abc", vals)) + " (thesis 0.342 / 0.320 / 0.321 s)"


def _mass_figures(outs: dict[str, Outcome], out: Path) -> list[tuple[str, str]]:
    figs = []
    for kind in ("p2p", "steplike"):
        fig, axes = plots.figure(2, size=(8, 6), sharex=False)
        for r in "abc":
            for key, ls in ((f"ch3-{kind}-mass-{r}", "-"), (f"ch3-{kind}-mass-{r}+auto", "--")):
                o = outs[key]
                t = o.time
                axes[0, 0].plot(t, o["estimator.m_star_running"], ls=ls, lw=0.8, label=f"{key}")
                axes[1, 0].plot(t, _err(o) * 1e6, ls=ls, lw=0.6, label=key)
        axes[0, 0].axhline(TRUE_MASS, color="k", lw=0.6)
        axes[0, 0].set_ylim(0, 8)
        axes[0, 0].set_ylabel("running batch m [kg]")
        axes[0, 0].legend(fontsize=6, ncol=2)
        axes[1, 0].set_ylabel("tracking error [µm]")
        axes[1, 0].set_xlabel("time [s]")
        if kind == "p2p":
            axes[0, 0].set_xlim(0, 3)
        for ax in axes[:, 0]:
            ax.grid(True, alpha=0.3)
        path = out / f"ch3-{kind}-mass.png"
        fig.savefig(path, dpi=120)
        figs.append((f"{kind}: running batch mass estimate (fixed N solid, automatic dashed) and tracking error",
                     path.name))
    return figs


CH3 = Chapter(
    name="ch3",
    title="Chapter 3: SARC with unknown mass — batch mass estimate, gain switch, step-like replanning (Table 3.1)",
    runs=tuple(_CH3_RUNS),
    notes=("These runs use the reference plant of spec §1.5 (Coulomb–viscous friction, 1 µm encoder, no other "
           "unmodelled effect; the hardware-like stage is calibrated for Chapter 2 only), so the tracking errors "
           "are far below the thesis's hardware numbers; the mass estimates and their timing are the point of "
           "comparison. Automatic N (spec §8.1): m* becomes valid once the filtered data are informative (energy, "
           "conditioning, both signs of acceleration) and the running estimate has settled; step-like runs drop the "
           "braking-balance test and use a 125-sample settling window, because m* must come before braking."),
    tables=_ch3_tables,
    extra_indices=(("m_star_kg", ""), ("t_m_star_s", ""), ("eM_before_um", ""), ("eM_after_um", ""), ("ts5um_s", "")),
    claims=(
        Claim("P2P: m* arrives within about 1 s and within 10 % of 3.34 kg for all three ranges (fixed N)",
              lambda o: _p2p_mass(o, False)),
        Claim("P2P: the same with the automatic N", lambda o: _p2p_mass(o, True)),
        Claim("P2P: the maximum error after the switch is below the one before", _p2p_after_below_before),
        Claim("Step-like: replanning on m* shortens the move", _replan_shortens),
        Claim("Step-like: the 5 µm settling time is reached (thesis 0.32–0.34 s)", _settling),
    ),
    figures=_mass_figures,
)


# -- chapter 4 ---------------------------------------------------------------------------------------

TABLE_4_2 = {"no load": (14.86, 2.28, -0.46, 8.32), "9.06 kg load": (3.05, 0.83, -0.04, 2.24)}
_CH4_SIGNALS = {  # estimate signals per law: theta1 [1/s], theta2 [m/s2], theta3 [m/s2], b [m/(s2 V)]
    "darc": ("controller.theta_hat_1", "controller.theta_hat_2", "controller.theta_hat_3", "controller.theta_hat_4"),
    "iarc": ("estimator.theta1_hat", "estimator.theta2_hat", "estimator.theta3_hat", "estimator.b_hat"),
    "diarc": ("estimator.theta1_hat", "estimator.theta2_hat", "estimator.theta3_hat", "estimator.b_hat"),
}
_CH4_RUNS = tuple((f"ch4-online-{law}{sfx}", law.upper(), cond)
                  for sfx, cond in (("", "no load"), ("-load", "9.06 kg load")) for law in ("darc", "iarc", "diarc"))


def _plant_truth(o: Outcome) -> tuple[float, float, float, float]:
    """The plant's own θ = [B/m, Fsc/m, d0/m, Kf/m] (the estimates' targets)."""
    from fmus.plant.model import LinearMotor

    sysp = o.scenario.system().component("plant").parameters
    p = LinearMotor(**{**sysp, **o.scenario.parameters.get("plant", {})}).cfg
    return p.B / p.m, p.Fsc / p.m, p.d0 / p.m, p.Kf / p.m


def _ch4_tables(outs: dict[str, Outcome]) -> list[str]:
    rows = ["## Final estimates (mean over the last 2 s) against the plant's true values and Table 4.2", "",
            "| run | θ1 = B/m [1/s] | θ2 = Fsc/m [m/s²] | θ3 = d0/m [m/s²] | b = Kf/m [m/(s²V)] |", "|---|---|---|---|---|"]
    for name, ctrl, cond in _CH4_RUNS:
        o = outs[name]
        truth = _plant_truth(o)
        t = o.time
        cells = []
        for sig, tv, thesis in zip(_CH4_SIGNALS[name.split("-")[2]], truth, TABLE_4_2[cond]):
            final = float(np.mean(o[sig][t >= t[-1] - 2.0]))
            cells.append(f"{final:.3g} (true {tv:.3g}, thesis {thesis}; error {final - tv:+.3g})")
        rows.append(f"| `{name}` | " + " | ".join(cells) + " |")
    return rows


def _ch4_figures(outs: dict[str, Outcome], out: Path) -> list[tuple[str, str]]:
    figs = []
    labels = ("θ1 = B/m [1/s]", "θ2 = Fsc/m [m/s²]", "θ3 = d0/m [m/s²]", "b = Kf/m [m/(s²V)]")
    for sfx, cond in (("", "no load"), ("-load", "9.06 kg load")):
        fig, axes = plots.figure(4, size=(8, 9))
        truth = None
        for law in ("darc", "iarc", "diarc"):
            o = outs[f"ch4-online-{law}{sfx}"]
            truth = _plant_truth(o)
            for i, sig in enumerate(_CH4_SIGNALS[law]):
                axes[i, 0].plot(o.time, o[sig], lw=0.8, label=law.upper())
        for i in range(4):
            axes[i, 0].axhline(truth[i], color="k", lw=0.8, ls="--", label="true")
            axes[i, 0].set_ylabel(labels[i], fontsize=8)
            axes[i, 0].grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=7, ncol=4)
        axes[0, 0].set_title(f"online estimates, {cond} (as Figs. 4.7–4.8)", fontsize=9)
        axes[3, 0].set_xlabel("time [s]")
        path = out / f"ch4-estimates{sfx or '-noload'}.png"
        fig.savefig(path, dpi=120)
        figs.append((f"estimate histories, {cond}", path.name))
    return figs


def _rls_closer(outs) -> tuple[bool, str]:
    """Thesis: direct estimates seldom converge; gated RLS converges (not exactly, because of Δ)."""
    details, ok = [], True
    for sfx in ("", "-load"):
        errs = {}
        for law in ("darc", "iarc"):
            o = outs[f"ch4-online-{law}{sfx}"]
            truth = _plant_truth(o)
            t = o.time
            finals = [float(np.mean(o[s][t >= t[-1] - 2.0])) for s in _CH4_SIGNALS[law]]
            errs[law] = float(np.mean([abs(f - tv) / abs(tv) for f, tv in zip(finals, truth) if abs(tv) > 0.1]))
        ok &= errs["iarc"] < errs["darc"]
        details.append(f"{'loaded' if sfx else 'no load'}: mean relative error IARC {errs['iarc']:.2f}, "
                       f"DARC {errs['darc']:.2f}")
    return ok, "; ".join(details)


CH4 = Chapter(
    name="ch4",
    title="Chapter 4: online identification — direct (DARC), indirect (IARC) and integrated (DIARC) (Figs. 4.7–4.8)",
    runs=_CH4_RUNS,
    tables=_ch4_tables,
    figures=_ch4_figures,
    notes=("Reference plant of spec §1.5 without and with the 9.06 kg load (no unmodelled effects). "
           "Controller (PROPOSED, spec §3.7): DARC is the `darc` law adapting b by the tracking-error gradient; "
           "IARC and DIARC are the `sarc_um` law fed by the estimator's gated RLS in the ϑ form (no batch "
           "mass), DIARC adding the directly adapted d_l of (3.28)."),
    claims=(Claim("Gated RLS (IARC) ends closer to the true parameters than direct adaptation (DARC)", _rls_closer),),
)

CHAPTERS: dict[str, Chapter] = {"ch2": CH2, "ch3": CH3, "ch4": CH4, "ch5": CH5}


def generate(chapter: str, out: Path, opts: RunOptions | None = None, extra_sections=None,
             edit: Callable | None = None) -> Path:
    """Run the chapter's scenarios (each first edited by ``edit``, e.g. the command line's --set, then
    given the chapter's own parameter values) and write ``report.md``, ``report.json`` and figures."""
    opts = opts or RunOptions()
    edit = edit or (lambda s: s)
    if chapter not in CHAPTERS:
        raise scenario.ScenarioError(f"unknown report {chapter!r}; known: {', '.join(CHAPTERS)}")
    ch = CHAPTERS[chapter]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    outs: dict[str, Outcome] = {}
    runs = [_spec(r) for r in ch.runs]
    for key, name, ctrl, cond, over in runs:
        log.warning("report %s: running %s", chapter, key)
        try:
            outs[key] = api.simulate(edit(scenario.load(name)).with_parameters(over), replace(opts, out=out / key))
        except api.SimulationError as err:
            outs[key] = err.result
    lines = [f"# {ch.title}", "",
             f"Generated by `orchestrate report {chapter}`; every number below was measured in this run "
             f"(backend `{opts.backend}`). Figures and raw results are in the sub-folders.", ""]
    if ch.notes:
        lines += [ch.notes, ""]
    lines += ["## Runs", "", "| scenario | controller | condition | thesis ref. | steps | wall [s] |", "|---|---|---|---|---|---|"]
    for key, name, ctrl, cond, over in runs:
        o = outs[key]
        status = "" if o.ok else f" **FAILED: {o.failure['message']}**"
        lines.append(f"| `{key}` | {ctrl} | {cond} | {o.scenario.thesis} | {o.steps} | "
                     f"{o.metrics.get('wall_s', 0):.1f}{status} |")
    lines += ["", "## Indices (ours, thesis, ratio ours/thesis)", "",
              "| controller | condition | " + " | ".join(h for _, h in INDICES) + " |",
              "|---|---|" + "---|" * len(INDICES)]
    table = {}
    for key, name, ctrl, cond, over in runs:
        m = outs[key].metrics
        ref = ch.thesis.get((ctrl, cond))
        cells = []
        for i, (key, _) in enumerate(INDICES):
            ours = m.get(key)
            if ref is not None and ours is not None:
                cells.append(f"{_fmt(ours)} / {_fmt(ref[i])} / {ours / ref[i]:.2f}")
            else:
                cells.append(_fmt(ours))
        lines.append(f"| {ctrl} | {cond} | " + " | ".join(cells) + " |")
        table[key] = {k: m.get(k) for k, _ in INDICES + ch.extra_indices}
    if ch.tables:
        lines += [""] + ch.tables(outs)
    lines += ["", "## Claims of the thesis (spec §6.1), checked", "", "| claim | measured | holds |", "|---|---|---|"]
    verdicts = []
    for c in ch.claims:
        try:
            ok, detail = c.check(outs)
        except (KeyError, ValueError, IndexError) as e:
            ok, detail = False, f"could not be evaluated: {e}"
        verdicts.append({"claim": c.text, "holds": bool(ok), "measured": detail})
        cell = detail.replace("|", "\\|")  # |e| would split a markdown table cell
        lines.append(f"| {c.text} | {cell} | {'yes' if ok else 'no'} |")
    lines += ["", "## Figures", ""]
    for key, name, ctrl, cond, over in runs:
        if (out / key / "tracking.png").exists():
            lines.append(f"**{key}** ({ctrl}, {cond})\n\n![{key}]({key}/tracking.png)\n")
    if ch.figures:
        for caption, fname in ch.figures(outs, out):
            lines.append(f"**{caption}**\n\n![{caption}]({fname})\n")
    for section in extra_sections or ():
        lines += ["", section]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(json.dumps({"indices": table, "claims": verdicts}, indent=2) + "\n")
    return out / "report.md"
