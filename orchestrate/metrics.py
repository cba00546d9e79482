"""Performance indices (spec §7), evaluated on the sampled run k = 0..N-1 (not on the row at the stop time).

e = x_meas - x_d (measured position, as on hardware), u = the commanded voltage after the software
limit. eM = max|e|; eF = max|e| over the last 2 s; L2[e] = RMS(e); L2[u] = RMS(u);
Cu = RMS(u_k - u_k-1) / RMS(u).
"""
from __future__ import annotations

import numpy as np


def indices(t: np.ndarray, e: np.ndarray, u: np.ndarray, final_window: float = 2.0) -> dict[str, float]:
    if len(t) < 2:
        raise ValueError(f"indices need at least 2 samples, got {len(t)}")
    final = t >= t[-1] - final_window
    l2u = float(np.sqrt(np.mean(u ** 2)))
    du = np.diff(u)
    return {
        "eM_um": float(np.max(np.abs(e)) * 1e6),
        "eF_um": float(np.max(np.abs(e[final])) * 1e6),
        "L2e_um": float(np.sqrt(np.mean(e ** 2)) * 1e6),
        "L2u_V": l2u,
        "Cu": float(np.sqrt(np.mean(du ** 2)) / l2u) if l2u > 0 else float("nan"),
    }


def mass_switch(t: np.ndarray, e: np.ndarray, valid: np.ndarray, m_star: np.ndarray, x: np.ndarray,
                x_ref: np.ndarray | None = None, band: float = 5e-6) -> dict[str, float | None]:
    """Chapter 3 extras (spec §7): m*, the time it became valid, max |e| before/after, 5 µm settling.

    ``t_m_star_s`` is the first sample with ``m_star_valid`` set (the controller switches its gains at
    that sample boundary); eM_before/after are max |e| over [0, t_sw) and [t_sw, T_f]. ``ts5um_s``
    (step-like runs, ``x_ref`` given): time from motion start until |x - x_set| stays within ``band``,
    x_set the final reference; None if it never settles.
    """
    on = np.nonzero(valid >= 0.5)[0]
    out: dict[str, float | None] = {"m_star_kg": None, "t_m_star_s": None, "eM_before_um": None,
                                    "eM_after_um": None}
    if on.size:
        k = int(on[0])
        out["m_star_kg"] = float(m_star[k])
        out["t_m_star_s"] = float(t[k])
        out["eM_before_um"] = float(np.max(np.abs(e[:k])) * 1e6) if k > 0 else None
        out["eM_after_um"] = float(np.max(np.abs(e[k:])) * 1e6)
    if x_ref is not None:
        x_set = x_ref[-1]
        outside = np.nonzero(np.abs(x - x_set) > band)[0]
        moving = np.nonzero(np.abs(np.diff(x_ref)) > 0)[0]
        t0 = t[moving[0]] if moving.size else t[0]
        if outside.size == 0:
            out["ts5um_s"] = 0.0
        elif outside[-1] + 1 < len(t):
            out["ts5um_s"] = float(t[outside[-1] + 1] - t0)
        else:
            out["ts5um_s"] = None
    return out


def of_run(scenario, result, step_size: float) -> dict:
    """``metrics.json`` of one run: run statistics, the indices on the scenario's index signals and, with
    an estimator that reports m*, the Chapter 3 extras. ``step_size`` is the step the run actually used."""
    m = {"steps": result.steps, "wall_s": round(result.wall_s, 4),
         "us_per_step": round(1e6 * result.wall_s / max(result.steps, 1), 2),
         "sim_time_s": round(result.steps * step_size, 6)}
    # the steps' sampling instants: rows 0 .. steps-1 (a complete run also records row N, at the stop time)
    n = result.steps
    try:
        x, x_ref = result[scenario.metrics["position"]][:n], result[scenario.metrics["reference"]][:n]
        e = x - x_ref
        u = result[scenario.metrics["input"]][:n]
    except KeyError as err:
        m["metrics_error"] = str(err)
        return m
    if n >= 2:
        t = result.time[:n]
        m.update(indices(t, e, u))
        if "estimator.m_star_valid" in result.columns:
            steplike = scenario.parameters.get("trajectory", {}).get("profile") == "steplike"
            m.update(mass_switch(t, e, result["estimator.m_star_valid"][:n], result["estimator.m_star"][:n], x,
                                 x_ref if steplike else None))
    return m
