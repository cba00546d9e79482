"""``orchestrate tune SCENARIO``: the gains of the scenario's law searched by closed-loop simulation inside
the law's GUUB design constraints (spec §2.5 leaves the choice of gains to hand tuning within them).

Each candidate is a point of the law's search space (:data:`SPACES`, log-uniform within declared bounds).
Its design check (:func:`design_check`, the one used by ``orchestrate design``) runs first, on the master:
a candidate that breaks a GUUB constraint (or a parameter rule such as L11 < L12) is recorded with every
margin and never simulated. A feasible one is simulated under every condition of the robustness set
(:data:`DEFAULT_CONDITIONS`: nominal; +1 V input disturbance from 3 s; plant mass at 2.5 and 4.2 kg, i.e.
-25 % / +25 % of the 3.34 kg the known-mass laws assume, 2.5 kg being about the least mass whose B/m the
Ch. 2 box B_m <= 20 1/s admits with B = 49.63 N.s/m (at 1.5 kg, the Ch. 3 range, most candidates other
than the thesis's gains limit-cycle); a second noise seed), with ``guub_check = strict`` on the
controller, and must keep the demanded command within ``u_limit`` in every condition. The objectives —
eM (or L2[e]) and the chattering index Cu — are the worst case (or the mean) over the conditions.

The optimizer is Optuna's multi-objective TPE with constraints (infeasible trials ranked by their total
violation): it finds several times more feasible candidates and larger fronts than NSGA-II or random
search, which spends most of its budget on candidates the design check refuses (the comparison is in
``docs/decisions.md``). NSGA-II and random search stay selectable (``sampler``). Trial 0 is the scenario's own gains,
the reference every ratio refers to. Candidates go out in batches of one per worker, told back in the
order they were asked, so a run is reproducible for a given seed and worker count; rows are keyed by a
hash of the whole configuration and the trial, so an interrupted run resumes by replaying the optimizer
over the stored rows (``trials.csv``) and simulating only what is missing.

The chosen point (``best.json``, ``--set`` keys → values) is the feasible trial of lowest eM among those
whose Cu does not exceed the reference's; when none is as smooth, the one with the best worse ratio
max(eM/eM_ref, Cu/Cu_ref).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from orchestrate import api, plots
from orchestrate.cosim import ConfigurationError, Signal
from orchestrate.errors import USER_ERRORS
from orchestrate.extras import require
from orchestrate import scenario as scenario_mod
from orchestrate.scenario import Scenario
from orchestrate.outputs import check_folder, locked, write_text, writing_to
from orchestrate.progress import task as progress_task
from orchestrate.runs import (Executor, ResultsTable, SweepError, changed_keys, check_scheduler,
                              read_json, run_id, sorted_rows)

__all__ = ["Bound", "Condition", "TuningSpec", "TuneResult", "SPACES", "DEFAULT_CONDITIONS", "OBJECTIVES",
           "AGGREGATES", "SAMPLERS", "make_spec", "current_value", "design_check", "evaluate", "pareto_front",
           "choose", "tune"]

#: objective name -> the per-condition index it minimizes (Cu is always the second objective)
OBJECTIVES = {"eM": "eM_um", "L2e": "L2e_um"}
AGGREGATES = ("worst", "mean", "ratio")
SAMPLERS = ("tpe", "nsga2", "random")
#: indices recorded per condition (umax_V: largest |u_demand|, checked against u_limit)
CONDITION_METRICS = ("eM_um", "eF_um", "L2e_um", "L2u_V", "Cu", "umax_V")
#: the largest optimizer seed: numpy's and Optuna's generators take 32-bit seeds
MAX_SEED = 2**32 - 1
#: objective values told to the optimizer for a candidate that was not simulated (it ranks infeasible
#: trials by their violation only, never by these)
_UNSIMULATED = 1e9


@dataclass(frozen=True)
class Bound:
    """One tuned parameter: its ``--set`` key and the interval searched (log-uniform when ``log``).

    With ``per`` (the key of another parameter) the interval bounds the ratio key / per: a parameter
    that must exceed another (L12 > L11) is searched where the law accepts it.
    """

    key: str
    low: float
    high: float
    log: bool = True
    per: str | None = None

    def check(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high)) or not self.low < self.high:
            raise ConfigurationError([f"tune bounds of {self.key!r} = [{self.low:g}, {self.high:g}]: need finite "
                                      "low < high"])
        if self.log and self.low <= 0.0:
            raise ConfigurationError([f"tune bounds of {self.key!r} = [{self.low:g}, {self.high:g}]: a log-scale "
                                      "parameter needs low > 0"])

    @property
    def name(self) -> str:
        return self.key.rsplit(".", 1)[-1]


def _ch2_space(law: str) -> tuple[Bound, ...]:
    # around the thesis sets (SARC: k1 500, L11/L12 50/70 um, k21/k22 1100/1300, L21 0.015; SDCARC: 750,
    # 25/30 um, 1350/1550, 0.0094), wide enough for a factor ~3 either way
    c = f"controller.{law}."
    return (Bound(c + "k1", 200.0, 2000.0), Bound(c + "L11", 5e-6, 150e-6),
            Bound(c + "L12", 1.05, 4.0, per=c + "L11"),
            Bound(c + "k21", 400.0, 6000.0), Bound(c + "k22", 400.0, 8000.0), Bound(c + "L21", 1e-3, 0.05),
            Bound(c + "gamma_B", 20.0, 5000.0), Bound(c + "gamma_Fsc", 20.0, 5000.0),
            Bound(c + "gamma_d0", 3e3, 6e5))


#: the design parameters searched per law, with their declared bounds
SPACES: dict[str, tuple[Bound, ...]] = {
    "sarc": _ch2_space("sarc"),
    "sdcarc": _ch2_space("sdcarc"),
    "darc": _ch2_space("darc"),
    # no GUUB constraints for PID: only the u_limit check and the parameter rules bind
    "pid": (Bound("controller.pid.Kp", 3.5e4, 3.5e6), Bound("controller.pid.Ki", 1.5e6, 1.5e8),
            Bound("controller.pid.Kd", 100.0, 1.2e4)),
}


@dataclass(frozen=True)
class Condition:
    """One run of the robustness set: ``set`` edits (``--set`` keys) and signals replacing (same target)
    or adding to the scenario's."""

    name: str
    set: Mapping[str, Any] = field(default_factory=dict)
    signals: tuple[Signal, ...] = ()

    def apply(self, scen: Scenario) -> Scenario:
        if self.signals:
            own = {s.target: s for s in scen.signals}
            own.update({s.target: s for s in self.signals})
            scen = dataclasses.replace(scen, signals=tuple(own.values()))
        return scen.set_many(self.set)

    def describe(self) -> dict:
        return {"name": self.name, "set": dict(self.set),
                "signals": [[s.target, list(s.times), list(s.values)] for s in self.signals]}


DEFAULT_CONDITIONS: tuple[Condition, ...] = (
    Condition("nominal"),
    Condition("dist1v", signals=(Signal("plant.u_dist", (0.0, 3.0), (0.0, 1.0)),)),
    Condition("m_low", {"plant.m": 2.5}),
    Condition("m_high", {"plant.m": 4.2}),
    Condition("seed2", {"plant.noise_seed": 2}),
)


@dataclass(frozen=True)
class TuningSpec:
    """Everything that defines a tuning run's results (its fingerprint keys the rows)."""

    scenario: Scenario
    law: str
    space: tuple[Bound, ...]
    conditions: tuple[Condition, ...] = DEFAULT_CONDITIONS
    objective: str = "eM"
    aggregate: str = "worst"
    stop_time: float = 10.0
    backend: str = "core"
    seed: int = 0
    sampler: str = "tpe"

    def fingerprint(self) -> dict:
        s = self.scenario
        return {"scenario": s.name, "parameters": s.parameters, "edits": [repr(e) for e in s.edits],
                "signals": [[g.target, list(g.times), list(g.values)] for g in s.signals], "law": self.law,
                "space": [[b.key, b.low, b.high, b.log] for b in self.space],
                "conditions": [c.describe() for c in self.conditions], "objective": self.objective,
                "aggregate": self.aggregate, "stop_time": self.stop_time, "backend": self.backend,
                "seed": self.seed, "sampler": self.sampler}


def _law_of(scen: Scenario) -> str:
    ctrl = scen.parameters.get("controller", {})
    if "law" in ctrl:
        return str(ctrl["law"])
    try:
        return str(scen.system().component("controller").parameters.get("law", "pid"))
    except KeyError:
        raise ConfigurationError([f"scenario {scen.name}: no component 'controller' to tune"]) from None


def current_value(scen: Scenario, key: str) -> Any:
    """The value ``scen`` gives the ``--set`` key ``component.parameter`` (its own, its system's, or the
    controller's default)."""
    comp, _, param = key.partition(".")
    own = scen.parameters.get(comp, {})
    if param in own:
        return own[param]
    sys_params = scen.system().component(comp).parameters
    if param in sys_params:
        return sys_params[param]
    from fmus.controller.block import Controller

    default = next((p.default for p in Controller.PARAMS if p.name == param), None) if comp == "controller" else None
    if default is None:
        raise ConfigurationError([f"scenario {scen.name}: no value for {key!r}"])
    return default


def make_spec(scenario: Scenario | str | Path, params: Mapping[str, tuple[float, float] | None] | None = None,
              **options: Any) -> TuningSpec:
    """The tuning spec of ``scenario``'s law: its whole declared space, or only ``params`` (``--set`` keys
    or bare names such as ``k21``; a value (low, high) replaces the declared bounds). ``options`` are the
    other :class:`TuningSpec` fields. Raises :class:`ConfigurationError` naming the bad input."""
    scen = scenario if isinstance(scenario, Scenario) else api.load(scenario)
    law = _law_of(scen)
    if law not in SPACES:
        raise ConfigurationError([f"scenario {scen.name}: law {law!r} has no design check with a search space "
                                  f"to tune; tunable laws: {', '.join(sorted(SPACES))}"])
    declared = {b.key: b for b in SPACES[law]}
    space = list(SPACES[law])
    if params:
        space = []
        for key, bounds in params.items():
            full = key if key.startswith("controller.") else f"controller.{law}.{key}"
            if full not in declared:
                raise ConfigurationError([f"tune parameter {key!r}: not a design parameter of law {law!r}; "
                                          f"tunable: {', '.join(b.name for b in SPACES[law])}"])
            b = declared[full]
            if bounds is not None:
                lo, hi = bounds
                b = dataclasses.replace(b, low=float(lo), high=float(hi))
            space.append(b)
    for b in space:
        b.check()
    spec = TuningSpec(scen, law, tuple(space), **options)
    if spec.objective not in OBJECTIVES:
        raise ConfigurationError([f"tune objective {spec.objective!r}: allowed {', '.join(OBJECTIVES)}"])
    if spec.aggregate not in AGGREGATES:
        raise ConfigurationError([f"tune aggregate {spec.aggregate!r}: allowed {', '.join(AGGREGATES)}"])
    if spec.sampler not in SAMPLERS:
        raise ConfigurationError([f"tune sampler {spec.sampler!r}: allowed {', '.join(SAMPLERS)}"])
    if spec.backend not in ("core", "fmu"):
        raise ConfigurationError([f"tune backend {spec.backend!r}: allowed 'core' or 'fmu'"])
    if not spec.conditions or len({c.name for c in spec.conditions}) != len(spec.conditions):
        raise ConfigurationError(["tune conditions: need at least one, with distinct names"])
    if not (math.isfinite(spec.stop_time) and spec.stop_time > 0.0):
        raise ConfigurationError([f"tune stop_time = {spec.stop_time:g} s: must be a finite number > 0"])
    horizon = scenario_mod.horizon_problems(spec.stop_time, scen.step_size)
    if horizon:
        raise ConfigurationError([f"tune --stop-time: {p}" for p in horizon])
    if isinstance(spec.seed, bool) or not isinstance(spec.seed, int) or not 0 <= spec.seed <= MAX_SEED:
        raise ConfigurationError([f"tune seed = {spec.seed!r}: allowed an integer in [0, {MAX_SEED}] (the "
                                  "optimizers' random generators take 32-bit seeds)"])
    return spec


# -- the design check, before any simulation ------------------------------------------------------------

@dataclass(frozen=True)
class DesignCheck:
    """A candidate's design verdict: margins per constraint (worst over the conditions), the scaled
    violations the optimizer ranks infeasible trials by, and why it is infeasible."""

    ok: bool
    margins: dict[str, float]
    violations: dict[str, float]
    reason: str = ""


def _nested(candidate: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for key, value in candidate.items():
        comp, _, param = key.partition(".")
        out.setdefault(comp, {})[param] = value
    return out


def design_check(spec: TuningSpec, candidate: Mapping[str, Any]) -> DesignCheck:
    """The GUUB design check (:func:`orchestrate.design.design_report`) of ``candidate`` under every
    condition; a parameter the law refuses (e.g. L12 <= L11) makes the candidate infeasible too."""
    from fmus.common.contract import ParameterError
    from orchestrate.design import design_report

    margins: dict[str, float] = {}
    violations: dict[str, float] = {}
    failed: list[str] = []
    for cond in spec.conditions:
        try:
            rep, _ = design_report(cond.apply(spec.scenario), _nested(candidate), h=spec.scenario.step_size)
        except ParameterError as e:
            return DesignCheck(False, margins, {"(params)": 1.0}, f"parameters refused: {e}")
        if rep is None:
            continue
        hard = {c.id for c in rep.constraints} - set(rep.advisory_only)
        for c in rep.constraints:
            margins[c.id] = min(margins.get(c.id, math.inf), c.margin)
            if c.id in hard:
                scale = max(abs(c.lhs), abs(c.rhs), 1e-300)
                v = 0.0 if c.ok else max(-c.margin / scale, 1e-12)
                violations[c.id] = max(violations.get(c.id, 0.0), v)
                if not c.ok and c.id not in failed:
                    failed.append(c.id)
    reason = "GUUB constraint(s) not met: " + ", ".join(failed) if failed else ""
    return DesignCheck(not failed, margins, violations, reason)


# -- one candidate's simulations (in a worker) ------------------------------------------------------------

def evaluate(scenario: Scenario, candidate: dict, conditions: tuple[Condition, ...], stop_time: float,
             backend: str, fmu_dir: str | None) -> dict:
    """Simulate ``candidate`` under every condition, with ``guub_check = strict``. Returns status (ok or
    failed, with the first error), and per condition its indices as ``<condition>.<index>``."""
    out: dict[str, Any] = {"status": "ok", "error": ""}
    base = scenario.set_many(candidate).set("controller.guub_check", "strict")
    for cond in conditions:
        try:
            res = api.simulate(cond.apply(base), stop_time=stop_time, backend=backend, plot=False,
                               fmu_dir=Path(fmu_dir) if fmu_dir else None)
        except (api.SimulationError, *USER_ERRORS) as err:  # e.g. strict guub_check refusing the set
            out.update(status="failed", error=f"{cond.name}: {err}")
            return out
        demand = res["controller.u_demand"] if "controller.u_demand" in res else res[scenario.metrics["input"]]
        metrics = {**res.metrics, "umax_V": float(abs(demand).max())}
        for k in CONDITION_METRICS:
            out[f"{cond.name}.{k}"] = metrics.get(k)
    return out


# -- rows, objectives, the front ------------------------------------------------------------------------

def _columns(spec: TuningSpec, constraint_ids: Sequence[str]) -> list[str]:
    return (["run_id", "trial", "status", "error", "feasible", "objective", "Cu"] + [b.key for b in spec.space]
            + [f"margin{cid}" for cid in constraint_ids] + ["margin(umax)"]
            + [f"{c.name}.{k}" for c in spec.conditions for k in CONDITION_METRICS] + ["wall_s"])


def _f(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _objectives(spec: TuningSpec, row: Mapping[str, Any],
                reference: Mapping[str, Any] | None = None) -> tuple[float, float, float]:
    """(objective, Cu, u_limit margin) aggregated over the conditions: their worst or mean value, or
    (``ratio``) the worst over the conditions of the value relative to the reference row's in the same
    condition — a point better than 1 in both dominates the reference in every condition."""
    idx = OBJECTIVES[spec.objective]
    obj = [_f(row.get(f"{c.name}.{idx}")) for c in spec.conditions]
    cu = [_f(row.get(f"{c.name}.Cu")) for c in spec.conditions]
    if spec.aggregate == "ratio":
        if reference is None:
            raise ConfigurationError(["tune aggregate 'ratio': the reference (trial 0) did not run to the end"])
        obj = [v / _f(reference.get(f"{c.name}.{idx}")) for v, c in zip(obj, spec.conditions)]
        cu = [v / _f(reference.get(f"{c.name}.Cu")) for v, c in zip(cu, spec.conditions)]
    umax = max(_f(row.get(f"{c.name}.umax_V")) for c in spec.conditions)
    agg = (lambda xs: sum(xs) / len(xs)) if spec.aggregate == "mean" else max
    return agg(obj), agg(cu), _f(current_value(spec.scenario, "controller.u_limit")) - umax


def pareto_front(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The feasible rows no other feasible row dominates in (objective, Cu), by increasing objective."""
    pts = sorted((r for r in rows if str(r.get("feasible")) in ("1", "True")),
                 key=lambda r: (_f(r["objective"]), _f(r["Cu"])))
    front, best_cu = [], math.inf
    for r in pts:
        if _f(r["Cu"]) < best_cu:
            front.append(r)
            best_cu = _f(r["Cu"])
    return front


def choose(rows: Sequence[Mapping[str, Any]], reference: Mapping[str, Any] | None) -> Mapping[str, Any] | None:
    """The chosen feasible row (module docstring): lowest objective at a Cu not above the reference's,
    else the best worse ratio to the reference; without a feasible reference, the lowest objective."""
    front = pareto_front(rows)
    if not front:
        return None
    if reference is None or str(reference.get("feasible")) not in ("1", "True"):
        return front[0]
    o_ref, c_ref = _f(reference["objective"]), _f(reference["Cu"])
    smooth = [r for r in front if _f(r["Cu"]) <= c_ref]
    if smooth:
        return min(smooth, key=lambda r: _f(r["objective"]))
    return min(front, key=lambda r: max(_f(r["objective"]) / o_ref, _f(r["Cu"]) / c_ref))


# -- the tuning loop -------------------------------------------------------------------------------------

def _timed(*task) -> dict:
    """:func:`evaluate` of one candidate (the executor's task), with its wall time."""
    t0 = time.perf_counter()
    row = evaluate(*task)
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    return row


@dataclass
class TuneResult:
    """A tuning run: counts, wall time, the chosen point and the files written."""

    out: Path
    trials: int
    simulated: int
    infeasible: int
    failed: int
    resumed: int
    #: this session's wall time, and the sum over every session of this run (resumed ones included)
    wall_s: float
    wall_s_total: float
    #: the chosen point as ``--set`` keys -> values (None if no candidate was feasible)
    best: dict[str, float] | None
    best_row: dict | None
    reference_row: dict | None
    front: list[dict]
    files: dict[str, str]

    def summary(self) -> dict:
        def objs(r):
            return None if r is None else {"trial": int(r["trial"]), "objective": _f(r["objective"]),
                                           "Cu": _f(r["Cu"])}
        return {"out": str(self.out), "trials": self.trials, "simulated": self.simulated,
                "infeasible": self.infeasible, "failed": self.failed, "resumed": self.resumed,
                "wall_s": self.wall_s, "wall_s_total": self.wall_s_total, "best": self.best,
                "chosen": objs(self.best_row), "reference": objs(self.reference_row),
                "dominates_reference": self.dominates_reference, "front": [objs(r) for r in self.front],
                "files": self.files}

    @property
    def dominates_reference(self) -> bool:
        """Whether the chosen point is strictly better than the reference in one objective and no worse
        in the other (False when the reference itself is chosen)."""
        b, r = self.best_row, self.reference_row
        if b is None or r is None or r.get("status") != "ok" or b["trial"] == r["trial"]:
            return False
        bo, bc, ro, rc = _f(b["objective"]), _f(b["Cu"]), _f(r["objective"]), _f(r["Cu"])
        return bo <= ro and bc <= rc and (bo < ro or bc < rc)


def _sampler(spec: TuningSpec):
    # independent of the budget: a resumed run with a larger --trials replays the same trials
    import optuna

    if spec.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=spec.seed, multivariate=True, constant_liar=True,
                                          n_startup_trials=10)
    if spec.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=spec.seed, population_size=20)
    return optuna.samplers.RandomSampler(seed=spec.seed)


def _candidate(spec: TuningSpec, sampled: Mapping[str, float]) -> dict[str, float]:
    """The ``--set`` values of a sampled point (ratios times the parameter they are relative to)."""
    cand: dict[str, float] = {}
    for b in spec.space:
        if b.per is None:
            cand[b.key] = float(sampled[b.key])
        else:
            base = cand[b.per] if b.per in cand else float(current_value(spec.scenario, b.per))
            cand[b.key] = float(sampled[b.key]) * base
    return cand


def _reference_ids(spec: TuningSpec) -> list[str]:
    ref = {b.key: current_value(spec.scenario, b.key) for b in spec.space}
    check = design_check(spec, ref)
    return sorted(check.margins) if check.margins else []


@dataclass(frozen=True)
class _Reference:
    """The scenario's own gains (trial 0): as ``--set`` values, as a point of the search space (ratios for
    a bound ``per`` another parameter), and whether that point lies within the bounds searched."""

    values: dict[str, float]
    sampled: dict[str, float]
    in_bounds: bool


def _reference(spec: TuningSpec) -> _Reference:
    """The reference point; with ``aggregate = ratio`` (every objective relative to it) it must lie within
    the bounds and pass the design check (:class:`ConfigurationError`)."""
    values = {b.key: float(current_value(spec.scenario, b.key)) for b in spec.space}
    sampled = {b.key: values[b.key] / float(current_value(spec.scenario, b.per)) if b.per else values[b.key]
               for b in spec.space}
    in_bounds = all(b.low <= sampled[b.key] <= b.high for b in spec.space)
    if spec.aggregate == "ratio":
        if not in_bounds:
            raise ConfigurationError(["tune aggregate 'ratio': the scenario's own gains (the reference) lie "
                                      "outside the bounds searched"])
        check = design_check(spec, values)
        if not check.ok:
            raise ConfigurationError(["tune aggregate 'ratio': the scenario's own gains (the reference) fail the "
                                      "design check: " + check.reason])
    return _Reference(values, sampled, in_bounds)


def _check_runnable(spec: TuningSpec, fmu_dir: str | Path | None) -> str | None:
    """The FMU folder the trials run from (resolved; None for the core backend without one), once what every
    trial would fail on (missing FMUs, a --fmu-dir that does not exist, a wiring edit) is refused."""
    given = fmu_dir
    if spec.backend == "fmu":
        fmu_dir = str(Path(fmu_dir or scenario_mod.fmu_dir()).resolve())
    # the default folder of an installed package is made when the FMUs are built there on first use
    if given is not None and not Path(fmu_dir).is_dir():
        raise ConfigurationError([f"tune --fmu-dir {fmu_dir}: no such folder (it holds the FMUs the trials run)"])
    prep = scenario_mod.prepare(spec.scenario, scenario_mod.RunOptions(
        stop_time=spec.stop_time, backend=spec.backend, fmu_dir=Path(fmu_dir) if fmu_dir else None))
    prep.master(backend=spec.backend).plan()
    return None if fmu_dir is None else str(fmu_dir)


def _executor(workers: int | None, scheduler: str | None) -> Executor:
    """In this process for one local worker, else a Dask cluster (local, or the one at ``scheduler``)."""
    if workers is not None and workers < 1:
        raise ConfigurationError([f"tune workers = {workers}: must be >= 1"])
    if scheduler is not None:
        check_scheduler(scheduler)
    workers = workers or os.cpu_count() or 1
    kind = "inprocess" if scheduler is None and workers == 1 else "dask"
    return Executor(kind, workers, scheduler, label="tune")


def _earlier_wall(spec: TuningSpec, out: Path, fresh: bool) -> float:
    """The wall time of the earlier sessions of the run resumed in ``out`` (0 when it starts afresh);
    :class:`ConfigurationError` when ``out`` holds a run of another configuration."""
    cfg_path = out / "tune.json"
    if fresh or not (cfg_path.exists() and (out / "trials.csv").exists()):
        return 0.0
    earlier = read_json(cfg_path)
    summary = earlier.get("summary", {})
    try:
        wall = float(summary.get("wall_s_total", summary.get("wall_s", 0.0)))
    except (AttributeError, TypeError, ValueError):
        raise SweepError(f"{cfg_path}: its summary is not the one orchestrate writes; use --fresh or another "
                         "--out") from None
    before = earlier.get("configuration")
    changed = changed_keys(before, spec.fingerprint()) if isinstance(before, dict) else ["configuration"]
    if changed:
        raise ConfigurationError([f"tune --out {out}: holds a run of another configuration (changed: "
                                  f"{', '.join(changed)}); use --fresh or another --out"])
    return wall


def tune(scenario: Scenario | str | Path, trials: int, out: str | Path, *, workers: int | None = None,
         scheduler: str | None = None, params: Mapping[str, tuple[float, float] | None] | None = None,
         seed: int = 0, objective: str = "eM", aggregate: str = "worst", stop_time: float = 10.0,
         backend: str = "core", sampler: str = "tpe", conditions: tuple[Condition, ...] = DEFAULT_CONDITIONS,
         fresh: bool = False, progress: bool = True, fmu_dir: str | Path | None = None) -> TuneResult:
    """Tune ``scenario``'s law over ``trials`` candidates (trial 0: the scenario's own gains); write
    ``trials.csv``, ``pareto.png``, ``best.json`` and ``tune.json`` into ``out``. Resumes the run found
    there unless ``fresh``. Raises :class:`ConfigurationError` on bad input, before anything runs."""
    require("tune", "orchestrate tune")
    if not isinstance(trials, int) or trials < 1:
        raise ConfigurationError([f"tune trials = {trials!r}: must be an integer >= 1"])
    spec = make_spec(scenario, params, conditions=tuple(conditions), objective=objective, aggregate=aggregate,
                     stop_time=float(stop_time), backend=backend, seed=seed, sampler=sampler)
    executor = _executor(workers, scheduler)
    fmu = _check_runnable(spec, fmu_dir)
    reference = _reference(spec)
    out = check_folder(out, "tune --out")
    with locked(out, f"tune {spec.scenario.name}"), writing_to(out):
        earlier_wall = _earlier_wall(spec, out, fresh)
        search = _Search(spec, out, fresh, reference, fmu)
        t0 = time.perf_counter()
        try:
            search.run(trials, executor, progress)
        finally:
            search.close()
        wall = round(time.perf_counter() - t0, 3)
        return _finish(spec, out, search.columns, search.counts["resumed"], wall, round(earlier_wall + wall, 3))


@dataclass
class _Asked:
    """A trial asked of the optimizer: its candidate, run id, design check, and its row once it has one
    (stored by an earlier session, or made now)."""

    trial: Any
    candidate: dict[str, float]
    run_id: str
    check: DesignCheck
    row: dict | None = None


class _Search:
    """One session of the optimizer over ``trials.csv``: asks candidates in batches of one per executor
    slot, records the design check's refusals without simulating them, simulates the others not stored by
    an earlier session, and tells the results in the order asked (so that the run does not depend on which
    worker finished first). Everything told is recomputed from the candidate and the stored indices: a
    resumed session tells the optimizer exactly what the first one did, and asks the same trials."""

    def __init__(self, spec: TuningSpec, out: Path, fresh: bool, reference: _Reference, fmu_dir: str | None):
        import optuna

        self.spec, self.fmu_dir = spec, fmu_dir
        self.fingerprint = spec.fingerprint()
        self.ids = _reference_ids(spec)
        self.names = self.ids + ["(umax)", "(run)"]
        self.columns = _columns(spec, self.ids)
        numeric = {"trial": 0.0, "feasible": 0.0, "objective": 0.0, "Cu": 0.0, "wall_s": 0.0,
                   **{b.key: -math.inf for b in spec.space},
                   **{c: None for c in self.columns if c.startswith("margin")},  # a margin may be infinite
                   **{f"{c.name}.{k}": 0.0 for c in spec.conditions for k in CONDITION_METRICS}}
        self.table = ResultsTable(out / "trials.csv", self.columns, fresh, keep=("ok", "infeasible", "failed"),
                                  numeric=numeric)
        self.dists = {b.key: optuna.distributions.FloatDistribution(b.low, b.high, log=b.log) for b in spec.space}
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        self.study = optuna.create_study(directions=["minimize", "minimize"], sampler=_sampler(spec))
        if reference.in_bounds:
            self.study.enqueue_trial(reference.sampled)
        self.reference_row: dict | None = None  # trial 0's row, which ``ratio`` divides by
        self.counts = {"ok": 0, "infeasible": 0, "failed": 0, "error": 0, "resumed": 0}
        self.bar = None

    def close(self) -> None:
        self.table.close()

    def run(self, trials: int, executor: Executor, progress: bool) -> None:
        with executor, progress_task(trials, "tune", "trials", show=progress) as self.bar:
            asked = 0
            while asked < trials:
                batch, asked = self._ask(asked, trials, executor.slots)
                todo = [a for a in batch if a.row is None]
                sims = executor.map(_timed, [(self.spec.scenario, a.candidate, self.spec.conditions,
                                              self.spec.stop_time, self.spec.backend, self.fmu_dir) for a in todo])
                for a, sim in zip(todo, sims):
                    a.row = self._record(a, sim)
                for a in batch:
                    self._tell(a)

    def _ask(self, asked: int, trials: int, slots: int) -> tuple[list[_Asked], int]:
        """The next batch of candidates to simulate (or stored by an earlier session), up to ``slots`` of
        them; an infeasible one is recorded and told at once, and takes no slot."""
        batch: list[_Asked] = []
        while asked < trials and len(batch) < slots:
            trial = self.study.ask(self.dists)
            asked += 1
            cand = _candidate(self.spec, trial.params)
            rid = run_id({"configuration": self.fingerprint, "trial": trial.number, "candidate": cand})
            a = _Asked(trial, cand, rid, design_check(self.spec, cand), self.table.kept.get(rid))
            if a.row is not None:
                self.counts["resumed"] += 1
                if trial.number == 0:
                    self.reference_row = a.row
            elif not a.check.ok:
                a.row = self._record(a, {"status": "infeasible", "error": a.check.reason})
            if a.row is not None and a.row["status"] == "infeasible":
                self._tell(a)
            else:
                batch.append(a)
        return batch, asked

    def _record(self, a: _Asked, sim: dict) -> dict:
        """The row of a trial from its simulations (or its refusal), appended to the table unless it is an
        error (a lost worker: rerun when the run resumes)."""
        row = {"run_id": a.run_id, "trial": a.trial.number, **a.candidate, **sim}
        row.update({f"margin{cid}": m for cid, m in a.check.margins.items()})
        if a.trial.number == 0:
            self.reference_row = row
        if row["status"] == "ok":
            obj, cu, umargin = _objectives(self.spec, row, self.reference_row)
            row.update({"objective": obj, "Cu": cu, "margin(umax)": umargin, "feasible": int(umargin >= 0)})
        else:
            row["feasible"] = 0
        self.counts[row["status"]] = self.counts.get(row["status"], 0) + 1
        if row["status"] != "error":
            self.table.add(row)
        return row

    def _tell(self, a: _Asked) -> None:
        import optuna

        row = a.row
        if row["status"] == "error":
            self.study.tell(a.trial, state=optuna.trial.TrialState.FAIL)
            self.bar.update()
            return
        design_v = [a.check.violations.get(cid, 0.0) for cid in self.ids]
        if row["status"] == "ok":
            obj, cu, umargin = _objectives(self.spec, row, self.reference_row)
            violations, values = design_v + [max(0.0, -umargin), 0.0], [obj, cu]
        else:
            # not simulated, or a run that failed: ranked by violation only; refused parameters (no
            # margins) and failed runs count as fully violating
            refused = row["status"] == "failed" or not any(v > 0 for v in design_v)
            violations, values = design_v + [0.0, 1.0 if refused else 0.0], [_UNSIMULATED, _UNSIMULATED]
        for name, v in zip(self.names, violations):
            a.trial.set_constraint(name, v)
        self.study.tell(a.trial, values)
        self.bar.update()


def _finish(spec: TuningSpec, out: Path, columns: list[str], resumed: int, wall: float,
            wall_total: float) -> TuneResult:
    """The run's files once the session's trials are told: trials.csv in trial order, best.json, pareto.png
    and tune.json (the configuration and the summary)."""
    rows = sorted_rows(out / "trials.csv", columns, lambda r: int(r["trial"]))
    reference = next((r for r in rows if r["trial"] == "0"), None)
    best_row = choose(rows, reference)
    best = None if best_row is None else {b.key: float(best_row[b.key]) for b in spec.space}
    front = pareto_front(rows)
    files = {"trials": str(out / "trials.csv")}
    if best is not None:
        write_text(out / "best.json", json.dumps(best, indent=2) + "\n")
        files["best"] = str(out / "best.json")
    png = plots.pareto_plot(spec, rows, front, reference, best_row, out / "pareto.png",
                            OBJECTIVES[spec.objective])
    files["pareto"] = str(png)
    result = TuneResult(out, len(rows), sum(r["status"] in ("ok", "failed") for r in rows),
                        sum(r["status"] == "infeasible" for r in rows), sum(r["status"] == "failed" for r in rows),
                        resumed, wall, wall_total, best, best_row, reference, front, files)
    write_text(out / "tune.json", json.dumps({"configuration": spec.fingerprint(), "summary": result.summary()},
                                             indent=2, default=str) + "\n")
    files["tune"] = str(out / "tune.json")
    return result
