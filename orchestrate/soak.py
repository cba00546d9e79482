"""Soak test: the closed loop for a long simulated time, watching memory, step time and tracking error.

``orchestrate soak --sim-time 3600`` runs a scenario (default ch2-p2p-pid, through the FMUs) for one
simulated hour and reports, per window of ``--window`` simulated seconds, the resident memory, the wall
time per step and the largest |tracking error|; then whether memory and step time stayed flat and the
error bounded, comparing the first and the last windows (step time as process CPU time, which the load
of a shared machine does not distort). Exit status 1 if not.

The run is the master itself in streaming mode (``RunConfig.window_steps``): one hour at 2.5 kHz is 9e6
rows, so only one window is kept in memory and summarized as it completes.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

#: a soak passes if, from the first window to the last, memory grows less than this [MB] ...
RSS_GROWTH_MB = 10.0
#: ... the wall time per step grows by less than this factor ...
STEP_TIME_RATIO = 1.25
#: ... and the largest |error| of the last window is within this factor of the first windows' largest
ERROR_RATIO = 1.5


class SoakError(RuntimeError):
    """The closed loop failed during the soak (a component refused a step)."""


def rss_mb() -> float:
    """Resident set size of this process [MB], from /proc/self/status."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def soak(scenario_name: str = "ch2-p2p-pid", sim_time: float = 3600.0, window: float = 60.0,
         fmu_dir: Path | None = None, backend: str = "fmu", progress=None) -> dict:
    from orchestrate import scenario as scenario_mod

    scen = scenario_mod.load(scenario_name)
    prep = scenario_mod.prepare(scen, scenario_mod.RunOptions(stop_time=sim_time, fmu_dir=fmu_dir))
    h = prep.step_size
    per_window = max(1, int(round(window / h)))
    windows: list[dict] = []
    clock = {"wall": time.perf_counter(), "cpu": time.process_time()}

    def on_window(first: int, rows) -> None:
        wall, cpu = time.perf_counter(), time.process_time()
        e = rows[:, pos] - rows[:, ref]
        n = len(rows)
        e_max = float(np.max(np.abs(e))) if np.all(np.isfinite(e)) else float("nan")
        windows.append({"t_end_s": round(start + (first + n) * h, 6), "steps": n,
                        "us_per_step": round(1e6 * (wall - clock["wall"]) / n, 2),
                        "cpu_us_per_step": round(1e6 * (cpu - clock["cpu"]) / n, 2),
                        "max_abs_error_um": e_max * 1e6, "rss_mb": round(rss_mb(), 2)})
        clock["wall"], clock["cpu"] = time.perf_counter(), time.process_time()
        if progress is not None:
            progress(windows[-1])

    master = prep.master(backend=backend, window_steps=per_window, on_window=on_window, stop_row=False)
    plan = master.plan()
    start = plan.start_time
    pos, ref = plan.column(scen.metrics["position"]), plan.column(scen.metrics["reference"])
    rss0 = rss_mb()
    result = master.run(plan)
    if result.failure is not None:
        raise SoakError(f"soak failed: {result.failure['message']}")
    if not windows:
        raise SoakError("soak produced no window")
    return _report(scenario_name, backend, sim_time, window, rss0, windows)


def _report(scenario_name, backend, sim_time, window, rss0, windows) -> dict:
    first, last = windows[0], windows[-1]
    head = windows[: max(1, len(windows) // 10)]
    # the first window includes warm-up (imports, caches): memory is judged from its end on
    growth = last["rss_mb"] - first["rss_mb"]
    # CPU time, not wall time: on a shared machine the wall time per step follows the load
    ratio = last["cpu_us_per_step"] / first["cpu_us_per_step"]
    e_head = max(w["max_abs_error_um"] for w in head)
    e_all = max(w["max_abs_error_um"] for w in windows)
    checks = {
        "memory_flat": growth < RSS_GROWTH_MB,
        "step_time_flat": ratio < STEP_TIME_RATIO,
        "error_bounded": e_all == e_all and last["max_abs_error_um"] <= ERROR_RATIO * e_head,
    }
    return {"scenario": scenario_name, "backend": backend, "sim_time_s": sim_time, "window_s": window,
            "rss_mb_before_loop": round(rss0, 2), "rss_mb_first_window": first["rss_mb"],
            "rss_mb_last_window": last["rss_mb"], "rss_growth_mb": round(growth, 2),
            "us_per_step_first_window": first["us_per_step"], "us_per_step_last_window": last["us_per_step"],
            "cpu_us_per_step_first_window": first["cpu_us_per_step"],
            "cpu_us_per_step_last_window": last["cpu_us_per_step"],
            "step_time_ratio": round(ratio, 3),
            "max_abs_error_um_first_windows": e_head, "max_abs_error_um_last_window": last["max_abs_error_um"],
            "max_abs_error_um_overall": e_all, "checks": checks, "ok": all(checks.values()), "windows": windows}
