"""Chapter 3: SARC with unknown mass — batch mass estimate, gain switch, step-like replanning (Table 3.1)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from orchestrate import plots
from orchestrate.reports.runner import Chapter, Claim, Outcomes, RunSpec, tracking_error
from orchestrate.api import SimulationResult as Outcome

__all__ = ["AUTO_P2P", "AUTO_STEPLIKE", "CHAPTER", "NO_REPLAN", "RUNS", "TABLE_3_1", "TRUE_MASS"]

#: scenario -> the thesis's m* [kg], e_M before the switch [µm], e_M after [µm], t_s,5µm [s]
TABLE_3_1: dict[str, tuple[float | None, ...]] = {
    "ch3-p2p-mass-a": (3.27, 35.5, 11.8, None), "ch3-p2p-mass-b": (3.08, 85.7, 13.6, None),
    "ch3-p2p-mass-c": (3.22, 154.0, 18.0, None), "ch3-steplike-mass-a": (4.06, 76.7, 351.0, 0.342),
    "ch3-steplike-mass-b": (4.18, 3850.0, 303.0, 0.320), "ch3-steplike-mass-c": (4.0, 8000.0, 723.0, 0.321),
}
TRUE_MASS = 3.34
AUTO_P2P = {"estimator": {"batch_mode": "auto"}}
#: step-like: m* must come before braking, so no braking-balance requirement and a short settling window
AUTO_STEPLIKE = {"estimator": {"batch_mode": "auto", "auto_balance": 0.0, "auto_settle_window": 125}}
NO_REPLAN = {"trajectory": {"replan": False}}
#: m_u of each step-like range: an estimate clipped there leaves nothing to replan
_M_UPPER = {"a": 12.4, "b": 6.0, "c": 4.0}

_CTRL = "SARC, unknown mass"
RUNS: tuple[RunSpec, ...] = tuple(
    run for r in "abc" for run in (
        RunSpec(f"ch3-p2p-mass-{r}", _CTRL, f"P2P ({r}), fixed N = 2500"),
        RunSpec(f"ch3-p2p-mass-{r}", _CTRL, f"P2P ({r}), automatic N", AUTO_P2P, "auto"))
) + tuple(
    run for r in "abc" for run in (
        RunSpec(f"ch3-steplike-mass-{r}", _CTRL, f"step-like ({r}), fixed N = 175"),
        RunSpec(f"ch3-steplike-mass-{r}", _CTRL, f"step-like ({r}), automatic N", AUTO_STEPLIKE, "auto"),
        RunSpec(f"ch3-steplike-mass-{r}", _CTRL, f"step-like ({r}), N = 175, no replanning", NO_REPLAN, "noreplan"))
)


def _num(x: float | None) -> str:
    return "–" if x is None else f"{x:.4g}"


def _move_end(o: Outcome) -> float:
    v = o["trajectory.v_d"]
    moving = np.nonzero(np.abs(v) > 0)[0]
    return float(o.time[moving[-1] + 1]) if moving.size and moving[-1] + 1 < len(v) else float("nan")


def _tables(outs: Outcomes) -> list[str]:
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
             "| range | t_s,5µm with replanning [s] | without [s] | move end with / without [s] |",
             "|---|---|---|---|"]
    for r in "abc":
        w, wo = outs[f"ch3-steplike-mass-{r}"], outs[f"ch3-steplike-mass-{r}+noreplan"]
        rows.append(f"| ({r}) | {_num(w.metrics.get('ts5um_s'))} | {_num(wo.metrics.get('ts5um_s'))} | "
                    f"{_move_end(w):.4g} / {_move_end(wo):.4g} |")
    return rows


def _p2p_mass(outs: Outcomes, auto: bool) -> tuple[bool, str]:
    details, ok = [], True
    for r in "abc":
        m = outs[f"ch3-p2p-mass-{r}" + ("+auto" if auto else "")].metrics
        mk, tk = m.get("m_star_kg"), m.get("t_m_star_s")
        good = mk is not None and abs(mk - TRUE_MASS) <= 0.1 * TRUE_MASS and tk <= 1.5
        ok &= good
        details.append(f"({r}) {_num(mk)} kg at {_num(tk)} s")
    return ok, "; ".join(details)


def _p2p_after_below_before(outs: Outcomes) -> tuple[bool, str]:
    details, ok = [], True
    for r in "abc":
        m = outs[f"ch3-p2p-mass-{r}"].metrics
        b, a = m.get("eM_before_um"), m.get("eM_after_um")
        ok &= b is not None and a is not None and a < b
        details.append(f"({r}) {_num(b)} → {_num(a)} µm")
    return ok, "; ".join(details)


def _replan_shortens(outs: Outcomes) -> tuple[bool, str]:
    details, ok = [], True
    for r in "abc":
        w, wo = _move_end(outs[f"ch3-steplike-mass-{r}"]), _move_end(outs[f"ch3-steplike-mass-{r}+noreplan"])
        m = outs[f"ch3-steplike-mass-{r}"].metrics.get("m_star_kg")
        clipped = m is not None and m >= _M_UPPER[r] - 1e-9
        if not clipped:
            ok &= w < wo
        note = " (m* clipped at m_u: no replanning by design)" if clipped else ""
        details.append(f"({r}) {w:.4g} s vs {wo:.4g} s{note}")
    return ok, "; ".join(details)


def _settling(outs: Outcomes) -> tuple[bool, str]:
    vals = [outs[f"ch3-steplike-mass-{r}"].metrics.get("ts5um_s") for r in "abc"]
    ok = all(v is not None for v in vals)
    return ok, ", ".join(f"({r}) {_num(v)} s" for r, v in zip("abc", vals)) + " (thesis 0.342 / 0.320 / 0.321 s)"


#: one colour per mass range, the same in both panels; fixed N solid, automatic N dashed
_RANGE_COLOURS = {"a": "tab:blue", "b": "tab:green", "c": "tab:purple"}


def _running_mass(o: Outcome) -> np.ndarray:
    """The running batch mass estimate, NaN where it is undefined (the estimator outputs 0 there)."""
    m = np.array(o["estimator.m_star_running"], dtype=float)
    m[m == 0.0] = np.nan
    return m


def _shown_until(outs: Outcomes, keys: list[str]) -> float:
    """The end of the figure's common time range: a little after the last instant any running estimate
    is defined (the runs go on without one), within the longest run."""
    last, end = 0.0, 0.0
    for key in keys:
        o = outs[key]
        defined = np.flatnonzero(np.isfinite(_running_mass(o)))
        end = max(end, float(o.time[-1]))
        if defined.size:
            last = max(last, float(o.time[defined[-1]]))
    return min(end, math.ceil(last * 1.15 / 0.1) * 0.1) if last > 0 else end


def mass_figure(outs: Outcomes, kind: str):
    """The figure of the ``kind`` runs (``p2p`` or ``steplike``), fixed and automatic N for ranges (a)–(c):
    the running batch mass estimate (NaN, not drawn, where it is undefined) with the true mass and each
    gain switch, and the tracking error, over one common time range."""
    what = {"p2p": "P2P", "steplike": "step-like"}[kind]
    label = {spec.key: spec.condition for spec in RUNS}
    keys = [key for r in "abc" for key in (f"ch3-{kind}-mass-{r}", f"ch3-{kind}-mass-{r}+auto")]
    until = _shown_until(outs, keys)
    fig, axes = plots.figure(2, size=(8, 7))
    ax_m, ax_e = axes[0, 0], axes[1, 0]
    errors = {key: tracking_error(outs[key]) for key in keys}
    factor, unit = plots.length_scale(np.concatenate([e[outs[key].time <= until] for key, e in errors.items()]))
    for key in keys:
        o, r = outs[key], key.split("-")[3][0]
        style = dict(color=_RANGE_COLOURS[r], ls="--" if key.endswith("+auto") else "-")
        t = o.time
        ax_m.plot(t, _running_mass(o), lw=0.9, label=label[key], **style)
        ax_e.plot(t, errors[key] * factor, lw=0.6, **style)
        t_sw, m_sw = o.metrics.get("t_m_star_s"), o.metrics.get("m_star_kg")
        if t_sw is not None and m_sw is not None:
            ax_m.plot(t_sw, m_sw, "o", ms=5, mfc="white", mec=style["color"])
            ax_e.axvline(t_sw, lw=0.6, alpha=0.6, **style)
    ax_m.axhline(TRUE_MASS, color="k", lw=0.9, ls=":", label=f"true mass {TRUE_MASS} kg")
    ax_m.plot([], [], "o", ms=5, mfc="white", mec="k", ls="", label="m* becomes valid (gain switch)")
    ax_m.set_ylabel("running batch mass estimate [kg]")
    ax_m.legend(fontsize=7, ncol=3, loc="upper right")
    ax_e.set_ylabel(f"tracking error e [{unit}]")
    ax_e.set_xlabel("time [s]")
    ax_e.set_title("vertical lines: the gain switch of each run", fontsize=8, loc="left")
    ax_m.set_xlim(0.0, until)
    for ax in axes[:, 0]:
        ax.grid(True, alpha=0.3)
    longest = max(float(outs[key].time[-1]) for key in keys)
    span = f"the first {until:g} s of {longest:g} s runs" if until < longest else f"{longest:g} s runs"
    fig.suptitle(plots.wrap([f"Chapter 3, {what} moves, mass ranges (a)–(c): running batch mass estimate "
                             f"(undefined: not drawn) and tracking error, {span}",
                             "fixed N solid, automatic N dashed"]), fontsize=9)
    return fig


def _figures(outs: Outcomes, out: Path) -> list[tuple[str, str]]:
    figs = []
    for kind in ("p2p", "steplike"):
        path = out / f"ch3-{kind}-mass.png"
        mass_figure(outs, kind).savefig(path, dpi=120)
        figs.append((f"{kind}: running batch mass estimate (fixed N solid, automatic dashed) and tracking error",
                     path.name))
    return figs


CHAPTER = Chapter(
    name="ch3",
    title="Chapter 3: SARC with unknown mass — batch mass estimate, gain switch, step-like replanning (Table 3.1)",
    runs=RUNS,
    notes=("These runs use the reference plant of spec §1.5 (Coulomb–viscous friction, 1 µm encoder, no other "
           "unmodelled effect; the hardware-like stage is calibrated for Chapter 2 only), so the tracking errors "
           "are far below the thesis's hardware numbers; the mass estimates and their timing are the point of "
           "comparison. Automatic N (spec §8.1): m* becomes valid once the filtered data are informative (energy, "
           "conditioning, both signs of acceleration) and the running estimate has settled; step-like runs drop the "
           "braking-balance test and use a 125-sample settling window, because m* must come before braking."),
    tables=_tables,
    extra_indices=("m_star_kg", "t_m_star_s", "eM_before_um", "eM_after_um", "ts5um_s"),
    claims=(
        Claim("P2P: m* arrives within about 1 s and within 10 % of 3.34 kg for all three ranges (fixed N)",
              lambda o: _p2p_mass(o, False)),
        Claim("P2P: the same with the automatic N", lambda o: _p2p_mass(o, True)),
        Claim("P2P: the maximum error after the switch is below the one before", _p2p_after_below_before),
        Claim("Step-like: replanning on m* shortens the move", _replan_shortens),
        Claim("Step-like: the 5 µm settling time is reached (thesis 0.32–0.34 s)", _settling),
    ),
    figures=_figures,
)
