"""The tuning report: the thesis's SDCARC gains (``ch2-p2p-sdcarc``) against the tuned ones
(``ch2-p2p-sdcarc-tuned``, found by ``orchestrate tune ch2-p2p-sdcarc --seed 0``), on the tuning conditions
and on conditions not used in tuning, with the tuning run's Pareto figure and front.

``orchestrate report tune [--tuning runs/tune/ch2-p2p-sdcarc] [--out docs/reports/tune]`` writes
``report.md``, ``report.json`` and (from the tuning folder, when given) ``pareto.png``.
"""
from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from typing import Any, Sequence

from orchestrate.outputs import write_text
from orchestrate import api, tune
from orchestrate.cosim import Signal
from orchestrate.runs import read_json, read_results

__all__ = ["Case", "HELD_OUT", "compare", "generate", "main"]

THESIS, TUNED = "ch2-p2p-sdcarc", "ch2-p2p-sdcarc-tuned"
INDICES = ("eM_um", "eF_um", "L2e_um", "Cu", "umax_V")


@dataclasses.dataclass(frozen=True)
class Case:
    """One comparison run: a condition applied to the base scenario (or a named scenario's parameters and
    signals replacing the base's, for the bundled disturbance scenario) over ``stop_time``."""

    name: str
    condition: tune.Condition
    stop_time: float | None = None
    scenario: str | None = None


#: not used in tuning: other noise seeds, the bundled 1 V disturbance scenario over its 40 s, a mass inside
#: the range but not at its ends, a slower trajectory, all at the scenarios' full length
HELD_OUT: tuple[Case, ...] = (
    Case("noise seed 3", tune.Condition("seed3", {"plant.noise_seed": 3})),
    Case("noise seed 4", tune.Condition("seed4", {"plant.noise_seed": 4})),
    Case("ch2-p2p-dist1v-sdcarc (+1 V from 3 s)", tune.Condition("dist1v_40s", signals=(
        Signal("plant.u_dist", (0.0, 3.0), (0.0, 1.0)),)), scenario="ch2-p2p-dist1v-sdcarc"),
    Case("m = 3.0 kg, noise seed 5", tune.Condition("m3_seed5", {"plant.m": 3.0, "plant.noise_seed": 5})),
    Case("P2P 0.2 m / 0.5 m/s / 6 m/s2", tune.Condition("slow_p2p", {"trajectory.distance": 0.2,
                                                                       "trajectory.v_max": 0.5,
                                                                       "trajectory.a_max": 6.0})),
)


def _run(scen: api.Scenario, case: Case) -> dict[str, Any]:
    run = case.condition.apply(scen)
    try:
        res = api.simulate(run, stop_time=case.stop_time, backend="core", plot=False)
    except api.SimulationError as err:
        return {"failed": str(err)}
    demand = res["controller.u_demand"]
    return {**{k: res.metrics[k] for k in INDICES if k in res.metrics}, "umax_V": float(abs(demand).max())}


def compare(gains: dict[str, float], cases: Sequence[Case]) -> list[dict[str, Any]]:
    """Each case run with the thesis gains and with ``gains`` (``--set`` keys); indices and ratios."""
    thesis = api.load(THESIS)
    tuned = thesis.set_many(gains).set("controller.guub_check", "strict")
    out = []
    for case in cases:
        a, b = _run(thesis, case), _run(tuned, case)
        row = {"case": case.name, "stop_time": case.stop_time or thesis.stop_time, "thesis": a, "tuned": b}
        if "failed" not in a and "failed" not in b:
            row["ratio"] = {k: b[k] / a[k] for k in ("eM_um", "L2e_um", "Cu") if a.get(k)}
        out.append(row)
    return out


def _gains(tuning: Path | None, trial: int | None) -> tuple[dict[str, float], str]:
    """The gains compared and where they come from: a trial of the tuning run, else the bundled tuned
    scenario, else the tuning run's ``best.json``."""
    if trial is not None:
        if tuning is None:
            raise api.ConfigurationError(["tune report: --trial needs --tuning (the folder holding trials.csv)"])
        row = next((r for r in read_results(Path(tuning) / "trials.csv") if r["trial"] == str(trial)), None)
        if row is None or row.get("feasible") != "1":
            raise api.ConfigurationError([f"tune report: trial {trial} is not a feasible trial of {tuning}"])
        keys = [k for k in row if k.startswith("controller.sdcarc.")]
        return {k: float(row[k]) for k in keys}, f"trial {trial} of `{tuning}`"
    if TUNED in api.scenarios():
        ctrl = api.load(TUNED).parameters["controller"]
        return ({f"controller.{k}": float(v) for k, v in ctrl.items() if k.startswith("sdcarc.")},
                f"the bundled scenario `{TUNED}`")
    if tuning is None or not (Path(tuning) / "best.json").exists():
        raise api.ConfigurationError([f"tune report: no scenario {TUNED!r} bundled; give --tuning (with best.json) "
                                      "or --trial"])
    best = read_json(Path(tuning) / "best.json")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in best.values()):
        raise api.ConfigurationError([f"{Path(tuning) / 'best.json'}: allowed an object of gain = number"])
    return best, f"`{tuning}/best.json`"


def _table(rows: list[dict[str, Any]]) -> list[str]:
    lines = ["| condition | T [s] | eM thesis | eM tuned | ratio | L2[e] ratio | Cu thesis | Cu tuned | ratio | "
             "max abs(u_demand) thesis / tuned [V] |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        a, b = r["thesis"], r["tuned"]
        if "ratio" not in r:
            lines.append(f"| {r['case']} | {r['stop_time']:g} | {a.get('failed', '')} | {b.get('failed', '')} |"
                         " | | | | | |")
            continue
        q = r["ratio"]
        lines.append(f"| {r['case']} | {r['stop_time']:g} | {a['eM_um']:.2f} | {b['eM_um']:.2f} | "
                     f"{q['eM_um']:.3f} | {q['L2e_um']:.3f} | {a['Cu']:.3f} | {b['Cu']:.3f} | {q['Cu']:.3f} | "
                     f"{a['umax_V']:.2f} / {b['umax_V']:.2f} |")
    return lines


def generate(out: Path, tuning: Path | None = None, trial: int | None = None) -> Path:
    """Write the report into ``out``; ``tuning`` is the ``orchestrate tune`` folder (figure, front),
    ``trial`` one of its trials to compare instead of the bundled tuned gains."""
    from orchestrate.design import design_report

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    gains, source = _gains(tuning, trial)
    tuning_cases = [Case(c.name, c, stop_time=10.0) for c in tune.DEFAULT_CONDITIONS]
    on_tuning, held_out = compare(gains, tuning_cases), compare(gains, HELD_OUT)
    thesis_scn = api.load(THESIS)
    rep, _ = design_report(thesis_scn.set_many(gains), h=thesis_scn.step_size)
    summary, aggregate = None, "worst"
    if tuning is not None and (Path(tuning) / "tune.json").exists():
        run = read_json(Path(tuning) / "tune.json")
        try:
            summary, aggregate = run["summary"], run["configuration"]["aggregate"]
        except (KeyError, TypeError):
            raise api.ConfigurationError([f"{Path(tuning) / 'tune.json'}: not the summary orchestrate tune writes "
                                          "(no summary or configuration.aggregate)"]) from None
        for name in ("pareto.png", "tune.json", "best.json"):  # trials.csv (~1 MB) stays in the run folder
            if (Path(tuning) / name).exists():
                shutil.copyfile(Path(tuning) / name, out / name)
    ok_all = all("ratio" in r for r in held_out)
    worst_em = max(r["ratio"]["eM_um"] for r in held_out) if ok_all else float("nan")
    worst_cu = max(r["ratio"]["Cu"] for r in held_out) if ok_all else float("nan")
    reached = ok_all and worst_em <= 0.6 and worst_cu <= 1.0
    lines = ["# Tuned SDCARC gains against the thesis's (Ch. 2 stage)", "",
             "Generated by `orchestrate report tune`; every number below was measured in this run "
             f"(core backend). Thesis gains: `{THESIS}`; tuned gains: {source} (from `orchestrate tune "
             f"{THESIS} --seed 0`), run with `guub_check = strict`.", "",
             "## Gains", "", "| parameter | thesis | tuned |", "|---|---|---|"]
    for key, v in gains.items():
        lines.append(f"| `{key}` | {tune.current_value(thesis_scn, key):g} | {v:.6g} |")
    lines += ["", "GUUB design check of the tuned set: " + ("all constraints met" if rep.ok else
                                                         "FAILED: " + rep.summary_of_failures()), "",
              "```", rep.table(), "```", "",
              "## On the tuning conditions (10 s runs, as tuned)", ""] + _table(on_tuning)
    lines += ["", "## On conditions not used in tuning (full-length runs)", ""] + _table(held_out)
    lines += ["", "## Target", "",
              f"Target: eM <= 0.6x and Cu <= 1.0x the thesis gains' on every condition not used in tuning. "
              f"Measured: worst eM ratio {worst_em:.3f}, worst Cu ratio {worst_cu:.3f}: "
              + ("**reached**." if reached else "**not reached**.")]
    if ok_all:
        met = [r for r in held_out if r["ratio"]["eM_um"] <= 0.6 and r["ratio"]["Cu"] <= 1.0]
        missed = [f"{r['case']} (eM {r['ratio']['eM_um']:.3f}x, Cu {r['ratio']['Cu']:.3f}x)"
                  for r in held_out if r not in met]
        lines += ["", f"Met on {len(met)} of {len(held_out)} held-out conditions"
                  + (f"; missed on {', '.join(missed)}." if missed else ".")]
    if summary is not None:
        ref = summary["reference"]
        lines += ["", "## Tuning run", "",
                  f"{summary['trials']} trials ({summary['simulated']} simulated, {summary['infeasible']} "
                  f"infeasible by design and never simulated), wall time "
                  + (f"{summary['wall_s_total']:.0f} s over all sessions" if "wall_s_total" in summary else
                     f"{summary['wall_s']:.0f} s (last session)")
                  + (f" ({' + '.join(f'{w:.0f}' for w in summary['sessions_wall_s'])} s)"
                     if "sessions_wall_s" in summary else "")
                  + ". Configuration and front: `tune.json`; chosen point: `best.json`. Pareto front "
                  + ("(the worst over the five tuning conditions of each index relative to the thesis gains' in "
                     "the same condition, `--aggregate ratio`):" if aggregate == "ratio" else
                     f"({aggregate} over the five tuning conditions; ratios to the thesis gains = trial 0):"), ""]
        if aggregate == "ratio":
            lines += ["| trial | eM ratio | Cu ratio |", "|---|---|---|"]
            lines += [f"| {p['trial']} | {p['objective']:.3f} | {p['Cu']:.3f} |" for p in summary["front"]]
        else:
            lines += ["| trial | eM [um] | Cu | eM ratio | Cu ratio |", "|---|---|---|---|---|"]
            lines += [f"| {p['trial']} | {p['objective']:.2f} | {p['Cu']:.3f} | "
                      f"{p['objective'] / ref['objective']:.3f} | {p['Cu'] / ref['Cu']:.3f} |"
                      for p in summary["front"]]
        lines += ["", "![Pareto front](pareto.png)"]
    write_text(out / "report.md", "\n".join(lines) + "\n")
    write_text(out / "report.json", json.dumps({"gains": gains, "tuning_conditions": on_tuning,
                                                 "held_out": held_out, "target_reached": reached,
                                                 "tuning": summary}, indent=2) + "\n")
    return out / "report.md"
