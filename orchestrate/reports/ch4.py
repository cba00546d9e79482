"""Chapter 4: online identification — direct (DARC), indirect (IARC) and integrated (DIARC) (Figs. 4.7–4.8)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from fmus.plant.model import LinearMotor
from orchestrate import plots
from orchestrate.reports.runner import Chapter, Claim, Outcomes, RunSpec
from orchestrate.api import SimulationResult as Outcome

__all__ = ["CHAPTER", "RUNS", "TABLE_4_2"]

#: condition -> the thesis's θ1 [1/s], θ2 [m/s²], θ3 [m/s²], b [m/(s²V)]
TABLE_4_2: dict[str, tuple[float, ...]] = {"no load": (14.86, 2.28, -0.46, 8.32),
                                           "9.06 kg load": (3.05, 0.83, -0.04, 2.24)}
_SIGNALS = {  # estimate signals per law: theta1 [1/s], theta2 [m/s2], theta3 [m/s2], b [m/(s2 V)]
    "darc": ("controller.theta_hat_1", "controller.theta_hat_2", "controller.theta_hat_3", "controller.theta_hat_4"),
    "iarc": ("estimator.theta1_hat", "estimator.theta2_hat", "estimator.theta3_hat", "estimator.b_hat"),
    "diarc": ("estimator.theta1_hat", "estimator.theta2_hat", "estimator.theta3_hat", "estimator.b_hat"),
}
#: line style per law (DIARC dotted over IARC's wider dashes: the two often coincide)
_STYLES = {"darc": "-", "iarc": "--", "diarc": ":"}
_LOADS = (("", "no load"), ("-load", "9.06 kg load"))  # scenario-name suffix, condition
RUNS: tuple[RunSpec, ...] = tuple(RunSpec(f"ch4-online-{law}{sfx}", law.upper(), cond)
                                  for sfx, cond in _LOADS for law in _SIGNALS)


def _plant_truth(o: Outcome) -> tuple[float, float, float, float]:
    """The plant's own θ = [B/m, Fsc/m, d0/m, Kf/m] (the estimates' targets)."""
    sysp = o.scenario.system().component("plant").parameters
    p = LinearMotor(**{**sysp, **o.scenario.parameters.get("plant", {})}).cfg
    return p.B / p.m, p.Fsc / p.m, p.d0 / p.m, p.Kf / p.m


def _finals(o: Outcome, law: str) -> list[float]:
    """Each estimate's mean over the last 2 s of the run."""
    t = o.time
    return [float(np.mean(o[s][t >= t[-1] - 2.0])) for s in _SIGNALS[law]]


def _tables(outs: Outcomes) -> list[str]:
    rows = ["## Final estimates (mean over the last 2 s) against the plant's true values and Table 4.2", "",
            "| run | θ1 = B/m [1/s] | θ2 = Fsc/m [m/s²] | θ3 = d0/m [m/s²] | b = Kf/m [m/(s²V)] |",
            "|---|---|---|---|---|"]
    for sfx, cond in _LOADS:
        for law in _SIGNALS:
            name = f"ch4-online-{law}{sfx}"
            o = outs[name]
            cells = [f"{final:.3g} (true {tv:.3g}, thesis {thesis}; error {final - tv:+.3g})"
                     for final, tv, thesis in zip(_finals(o, law), _plant_truth(o), TABLE_4_2[cond])]
            rows.append(f"| `{name}` | " + " | ".join(cells) + " |")
    return rows


def _figures(outs: Outcomes, out: Path) -> list[tuple[str, str]]:
    figs = []
    labels = ("θ1 = B/m [1/s]", "θ2 = Fsc/m [m/s²]", "θ3 = d0/m [m/s²]", "b = Kf/m [m/(s²V)]")
    for sfx, cond in _LOADS:
        fig, axes = plots.figure(4, size=(8, 9))
        truth = None
        for law in _SIGNALS:
            o = outs[f"ch4-online-{law}{sfx}"]
            truth = _plant_truth(o)
            for i, sig in enumerate(_SIGNALS[law]):  # IARC and DIARC often coincide: both stay visible
                axes[i, 0].plot(o.time, o[sig], lw=1.4 if law == "iarc" else 0.8, ls=_STYLES[law],
                                label=law.upper())
        for i in range(4):
            axes[i, 0].axhline(truth[i], color="k", lw=0.8, ls=":", label="plant's true value")
            axes[i, 0].set_ylabel(labels[i], fontsize=8)
            axes[i, 0].grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=7, ncol=4, loc="lower left", bbox_to_anchor=(0.0, 1.0), frameon=False)
        fig.suptitle(f"Chapter 4: online parameter estimates of DARC, IARC and DIARC, {cond} (as Figs. 4.7–4.8)",
                     fontsize=9)
        axes[3, 0].set_xlabel("time [s]")
        path = out / f"ch4-estimates{sfx or '-noload'}.png"
        fig.savefig(path, dpi=120)
        figs.append((f"estimate histories, {cond}", path.name))
    return figs


def _rls_closer(outs: Outcomes) -> tuple[bool, str]:
    """Thesis: direct estimates seldom converge; gated RLS converges (not exactly, because of Δ)."""
    details, ok = [], True
    for sfx, _ in _LOADS:
        errs = {}
        for law in ("darc", "iarc"):
            o = outs[f"ch4-online-{law}{sfx}"]
            pairs = zip(_finals(o, law), _plant_truth(o))
            errs[law] = float(np.mean([abs(f - tv) / abs(tv) for f, tv in pairs if abs(tv) > 0.1]))
        ok &= errs["iarc"] < errs["darc"]
        details.append(f"{'loaded' if sfx else 'no load'}: mean relative error IARC {errs['iarc']:.2f}, "
                       f"DARC {errs['darc']:.2f}")
    return ok, "; ".join(details)


CHAPTER = Chapter(
    name="ch4",
    title=("Chapter 4: online identification — direct (DARC), indirect (IARC) and integrated (DIARC) "
           "(Figs. 4.7–4.8)"),
    runs=RUNS,
    tables=_tables,
    figures=_figures,
    notes=("Reference plant of spec §1.5 without and with the 9.06 kg load (no unmodelled effects). "
           "Controller (PROPOSED, spec §3.7): DARC is the `darc` law adapting b by the tracking-error gradient; "
           "IARC and DIARC are the `sarc_um` law fed by the estimator's gated RLS in the ϑ form (no batch "
           "mass), DIARC adding the directly adapted d_l of (3.28)."),
    claims=(Claim("Gated RLS (IARC) ends closer to the true parameters than direct adaptation (DARC)", _rls_closer),),
)
