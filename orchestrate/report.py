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
from orchestrate.run import Outcome, RunOptions, run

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
    #: (scenario, controller label, condition label)
    runs: tuple[tuple[str, str, str], ...]
    #: (controller, condition) -> thesis index values
    thesis: dict = field(default_factory=dict)
    claims: tuple[Claim, ...] = ()
    notes: str = ""
    figures: Callable[[dict[str, Outcome], Path], list[tuple[str, str]]] | None = None


def _err(o: Outcome) -> np.ndarray:
    s = o.scenario.metrics
    return o.result[s["position"]] - o.result[s["reference"]]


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
    o = outs[name]
    e, t, u = _err(o), o.result.time, o.result["controller.u"]
    peak = float(np.max(np.abs(e)))
    sat = bool(np.max(np.abs(u)) >= 4.0 - 1e-9)
    tail = float(np.max(np.abs(e[t >= t[-1] - 2.0])))
    ok = sat and 0.01 <= peak <= 0.5 and tail <= 2e-6 if law_saturates else peak > 1.0
    return ok, f"peak |e| {peak * 1e3:.3g} mm, saturated at 4 V: {sat}, max |e| over the last 2 s {tail * 1e6:.3g} µm"


def _step(outs) -> tuple[bool, str]:
    o = outs["ch2-step-sarc"]
    e, t, u = _err(o), o.result.time, o.result["controller.u"]
    full = bool(np.max(u) >= 10.0 - 1e-9 and np.min(u) <= -10.0 + 1e-9)
    outside = np.nonzero(np.abs(e) > 10e-6)[0]
    t_in = float(t[outside[-1] + 1]) if len(outside) and outside[-1] + 1 < len(t) else float("nan")
    final = float(np.abs(e[-1]))
    ok = full and np.isfinite(t_in) and final <= 10e-6
    return ok, f"±10 V used: {full}; inside ±10 µm from {t_in:.3g} s on (thesis ≈0.12 s); final |e| {final * 1e6:.3g} µm"


def _dwell(outs) -> tuple[bool, str]:
    o = outs["ch2-p2p-sarc"]
    e, t = _err(o), o.result.time
    vd = o.result["trajectory.v_d"]
    # dwell samples at least 0.5 s after a move ended, in the second half of the run
    still = np.abs(vd) == 0.0
    idx = np.nonzero(still)[0]
    settled = np.zeros_like(still)
    k_half = int(0.5 / (t[1] - t[0]))
    run_len = 0
    for k in range(len(still)):
        run_len = run_len + 1 if still[k] else 0
        settled[k] = run_len > k_half
    mask = settled & (t > t[-1] / 2)
    dwell_err = float(np.max(np.abs(e[mask]))) if idx.size and mask.any() else float("nan")
    u_max = float(np.max(np.abs(o.result["controller.u"])))
    return dwell_err <= 1e-6 and u_max <= 5.0, f"dwell |e| ≤ {dwell_err * 1e6:.3g} µm, max |u| {u_max:.3g} V"


CH2 = Chapter(
    name="ch2",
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
        r = outs[name].result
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
    r = o.result
    e = r["plant.x"] - r["trajectory.x_d"]
    t = r.time
    m = float(np.max(np.abs(e[t >= 1.0])))
    return m <= bound, f"max |e| after 1 s: {m * 1e6:.3g} µm"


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

CHAPTERS: dict[str, Chapter] = {"ch2": CH2, "ch5": CH5}


def register(ch: Chapter) -> None:
    CHAPTERS[ch.name] = ch


def generate(chapter: str, out: Path, opts: RunOptions = RunOptions(), extra_sections=None) -> Path:
    if chapter not in CHAPTERS:
        raise scenario.ScenarioError(f"unknown report {chapter!r}; known: {', '.join(CHAPTERS)}")
    ch = CHAPTERS[chapter]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    outs: dict[str, Outcome] = {}
    for name, ctrl, cond in ch.runs:
        log.warning("report %s: running %s", chapter, name)
        o = run(scenario.load(name), replace(opts, out=out / name))
        outs[name] = o
    lines = [f"# {ch.title}", "",
             f"Generated by `orchestrate report {chapter}`; every number below was measured in this run "
             f"(backend `{opts.backend}`). Figures and raw results are in the sub-folders.", ""]
    if ch.notes:
        lines += [ch.notes, ""]
    lines += ["## Runs", "", "| scenario | controller | condition | thesis ref. | steps | wall [s] |", "|---|---|---|---|---|---|"]
    for name, ctrl, cond in ch.runs:
        o = outs[name]
        status = "" if o.ok else f" **FAILED: {o.result.failure['message']}**"
        lines.append(f"| `{name}` | {ctrl} | {cond} | {o.scenario.thesis} | {o.result.steps} | "
                     f"{o.metrics.get('wall_s', 0):.1f}{status} |")
    lines += ["", "## Indices (ours, thesis, ratio ours/thesis)", "",
              "| controller | condition | " + " | ".join(h for _, h in INDICES) + " |",
              "|---|---|" + "---|" * len(INDICES)]
    table = {}
    for name, ctrl, cond in ch.runs:
        m = outs[name].metrics
        ref = ch.thesis.get((ctrl, cond))
        cells = []
        for i, (key, _) in enumerate(INDICES):
            ours = m.get(key)
            if ref is not None and ours is not None:
                cells.append(f"{_fmt(ours)} / {_fmt(ref[i])} / {ours / ref[i]:.2f}")
            else:
                cells.append(_fmt(ours))
        lines.append(f"| {ctrl} | {cond} | " + " | ".join(cells) + " |")
        table[name] = {k: m.get(k) for k, _ in INDICES}
    lines += ["", "## Claims of the thesis (spec §6.1), checked", "", "| claim | measured | holds |", "|---|---|---|"]
    verdicts = []
    for c in ch.claims:
        try:
            ok, detail = c.check(outs)
        except (KeyError, ValueError, IndexError) as e:
            ok, detail = False, f"could not be evaluated: {e}"
        verdicts.append({"claim": c.text, "holds": bool(ok), "measured": detail})
        lines.append(f"| {c.text} | {detail} | {'yes' if ok else 'no'} |")
    lines += ["", "## Figures", ""]
    for name, ctrl, cond in ch.runs:
        if (out / name / "tracking.png").exists():
            lines.append(f"**{name}** ({ctrl}, {cond})\n\n![{name}]({name}/tracking.png)\n")
    if ch.figures:
        for caption, fname in ch.figures(outs, out):
            lines.append(f"**{caption}**\n\n![{caption}]({fname})\n")
    for section in extra_sections or ():
        lines += ["", section]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    (out / "report.json").write_text(json.dumps({"indices": table, "claims": verdicts}, indent=2) + "\n")
    return out / "report.md"
