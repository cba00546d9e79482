"""Chapter 5: ARC with LuGre dynamic-friction compensation (Figs. 5.1–5.8)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from orchestrate import plots
from orchestrate.reports.runner import Chapter, Claim, Outcomes, RunSpec

__all__ = ["CHAPTER", "RUNS"]

RUNS: tuple[RunSpec, ...] = (
    RunSpec("ch5-lugre-cv", "Coulomb–viscous ARC", "LuGre plant"),
    RunSpec("ch5-lugre-set1", "LuGre ARC set 1", "LuGre plant"),
    RunSpec("ch5-lugre-set2", "LuGre ARC set 2 (+d0)", "LuGre plant, 10 kHz"),
)


def _figures(outs: Outcomes, out: Path) -> list[tuple[str, str]]:
    figs = []
    for name in ("ch5-lugre-set1", "ch5-lugre-set2"):
        if name not in outs or not outs[name].ok:
            continue
        r = outs[name]
        fig, axes = plots.figure(3, size=(8, 7))
        t = r.time
        zs = {"z (plant)": r["plant.z"], "ẑ1 (observer 1)": r["controller.zf_hat1"],
              "ẑ2 (observer 2)": r["controller.zf_hat2"]}
        fz, zunit = plots.length_scale(np.concatenate(list(zs.values())))
        for (label, z), ls in zip(zs.items(), ("-", "--", ":")):
            axes[0, 0].plot(t, z * fz, lw=0.8, ls=ls, label=label)
        axes[0, 0].set_ylabel(f"bristle state [{zunit}]")
        axes[0, 0].legend(loc="upper right", fontsize=8)
        axes[1, 0].plot(t, r["plant.F_fric"], lw=0.8, label="friction f (plant)")
        axes[1, 0].plot(t, r["controller.f_hat"], lw=0.8, ls="--", label="estimate f̂ (controller)")
        axes[1, 0].set_ylabel("friction, normalized (Kf = 1) [V]")
        axes[1, 0].legend(loc="upper right", fontsize=8)
        e = r["plant.x"] - r["trajectory.x_d"]
        fe, eunit = plots.length_scale(e)
        axes[2, 0].plot(t, e * fe, lw=0.7)
        axes[2, 0].set_ylabel(f"tracking error x − x_d [{eunit}]")
        axes[2, 0].set_xlabel("time [s]")
        for ax in axes[:, 0]:
            ax.grid(True, alpha=0.3)
        fig.suptitle(plots.wrap([f"{name}: friction state and its observers, friction and its estimate, tracking error "
                                 "(true position)", r.scenario.description]), fontsize=9)
        path = out / f"{name}-friction.png"
        fig.savefig(path, dpi=120)
        figs.append((f"{name}: friction state and its observers, friction and its estimate", path.name))
    return figs


def _lugre_max(outs: Outcomes, name: str, bound: float) -> tuple[bool, str]:
    """Whether the true position ``plant.x`` stays within ``bound`` [m] of the reference over the whole run."""
    r = outs[name]
    m = float(np.max(np.abs(r["plant.x"] - r["trajectory.x_d"])))
    return m <= bound, f"max |e| over the run: {m * 1e6:.3g} µm (true position)"


def _set1_below_cv(outs: Outcomes) -> tuple[bool, str]:
    set1, cv = outs["ch5-lugre-set1"].metrics["eM_um"], outs["ch5-lugre-cv"].metrics["eM_um"]
    return set1 < cv, f"set 1 {set1:.3g} µm vs CV {cv:.3g} µm"


CHAPTER = Chapter(
    name="ch5",
    title="Chapter 5: ARC with LuGre dynamic-friction compensation (Figs. 5.1–5.8)",
    runs=RUNS,
    claims=(
        Claim("LuGre ARC (set 1) has a smaller e_M than the Coulomb–viscous ARC on the LuGre plant", _set1_below_cv),
        Claim("S5.1: set 1 keeps the error within ±1 µm", lambda o: _lugre_max(o, "ch5-lugre-set1", 1e-6)),
        Claim("S5.2: set 2 (with d0, 10 kHz) keeps the error within ±0.1 µm",
              lambda o: _lugre_max(o, "ch5-lugre-set2", 0.1e-6)),
    ),
    figures=_figures,
)
