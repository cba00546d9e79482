"""The figures the commands write: a run's tracking error [µm] and control input [V] against time
(``tracking.png``), a sweep's metrics against its parameters (``summary.png``), a tuning's Pareto front
(``pareto.png``).

Figures use matplotlib's object API (no pyplot global state), so that long-lived processes (sweeps,
reports) do not accumulate figures.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["figure", "tracking", "summary_plot", "pareto_plot"]


def figure(rows: int, cols: int = 1, size=(8, 5.5), sharex=True):
    fig = Figure(figsize=size, constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    return fig, axes


def tracking(t: np.ndarray, e: np.ndarray, u: np.ndarray, title: str, out: Path) -> Path:
    fig, axes = figure(2)
    ax1, ax2 = axes[0, 0], axes[1, 0]
    ax1.plot(t, e * 1e6, lw=0.7)
    ax1.set_ylabel("tracking error [µm]")
    ax1.set_title(title, fontsize=9)
    ax1.grid(True, alpha=0.3)
    ax2.plot(t, u, lw=0.7, color="tab:red")
    ax2.set_ylabel("control input [V]")
    ax2.set_xlabel("time [s]")
    ax2.grid(True, alpha=0.3)
    fig.savefig(out, dpi=120)
    return out


def _number(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def summary_plot(spec, rows: list[dict], path: Path) -> Path | None:
    """Each metric against the first swept parameter, one line per value of the second (grid), or a
    scatter coloured by it (Monte Carlo)."""
    keys = spec.keys
    ok = [r for r in rows if r["status"] == "ok"]
    if not keys or not ok:
        return None
    x_key, c_key = keys[0], (keys[1] if len(keys) > 1 else None)
    fig = Figure(figsize=(5.5 * len(spec.metrics), 4.2), layout="constrained")
    axes = fig.subplots(1, len(spec.metrics), squeeze=False)[0]
    for ax, metric in zip(axes, spec.metrics):
        if c_key is not None and c_key in spec.grid and not spec.random:
            for cv in spec.grid[c_key]:
                pts = sorted((_number(r[x_key]), _number(r.get(metric))) for r in ok if _number(r[c_key]) == _number(cv))
                if pts:
                    ax.plot(*zip(*pts), marker="o", label=f"{c_key} = {cv}")
            ax.legend(fontsize=8)
        else:
            xs = [_number(r[x_key]) for r in ok]
            ys = [_number(r.get(metric)) for r in ok]
            if c_key is not None:
                sc = ax.scatter(xs, ys, c=[_number(r[c_key]) for r in ok], cmap="viridis", s=18)
                fig.colorbar(sc, ax=ax, label=c_key)
            else:
                ax.scatter(xs, ys, s=18)
        ax.set_xlabel(x_key)
        ax.set_ylabel(metric)
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{spec.name} on {Path(spec.scenario).stem}\n{spec.description}", fontsize=9)
    fig.savefig(path, dpi=110)
    return path


def pareto_plot(spec, rows: Sequence[Mapping[str, Any]], front: Sequence[Mapping[str, Any]], reference: Mapping[str, Any] | None,
                chosen: Mapping[str, Any] | None, path: Path) -> Path:
    """Objective against Cu: every feasible simulated trial, the front, the reference and chosen points."""
    from orchestrate.tune import OBJECTIVES

    fig = Figure(figsize=(6.4, 4.6), layout="constrained")
    ax = fig.subplots()
    feas = [r for r in rows if str(r.get("feasible")) == "1"]
    unsafe = [r for r in rows if r["status"] == "ok" and str(r.get("feasible")) != "1"]
    ax.scatter([_number(r["Cu"]) for r in feas], [_number(r["objective"]) for r in feas], s=14, c="0.6",
               label=f"feasible trials ({len(feas)})")
    if unsafe:
        ax.scatter([_number(r["Cu"]) for r in unsafe], [_number(r["objective"]) for r in unsafe], s=14, marker="x",
                   c="tab:orange", label=f"|u_demand| > u_limit ({len(unsafe)})")
    if front:
        ax.plot([_number(r["Cu"]) for r in front], [_number(r["objective"]) for r in front], "-o", c="tab:blue", ms=4,
                label=f"Pareto front ({len(front)})")
    if reference is not None and reference.get("status") == "ok":
        ax.plot(_number(reference["Cu"]), _number(reference["objective"]), "*", c="tab:red", ms=14, label="thesis gains")
    if chosen is not None:
        ax.plot(_number(chosen["Cu"]), _number(chosen["objective"]), "D", mfc="none", mec="k", ms=10,
                label=f"chosen (trial {chosen['trial']})")
    n_inf = sum(r["status"] == "infeasible" for r in rows)
    how = ("worst ratio to the thesis gains'" if spec.aggregate == "ratio" else spec.aggregate)
    ax.set_xlabel(f"Cu ({how} over {len(spec.conditions)} conditions)")
    ax.set_ylabel(f"{OBJECTIVES[spec.objective]} ({how})")
    ax.set_title(f"tune {spec.scenario.name}: {len(rows)} trials, {n_inf} infeasible (not simulated), "
                 f"{spec.stop_time:g} s runs", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    return path
