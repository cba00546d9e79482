"""Long-run behaviour: memory over 1,000 instantiate/free cycles of every FMU, and a short closed-loop soak.

The full soak (one simulated hour) is ``orchestrate soak --sim-time 3600``; CI runs 10 s of it here.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fmus.registry import FMUS
from orchestrate.soak import RSS_GROWTH_MB, soak

pytestmark = pytest.mark.fmu
HOST = Path(__file__).resolve().parents[1].joinpath("fmi_host.py")


@pytest.mark.parametrize("name", list(FMUS))
def test_thousand_instantiate_free_cycles_keep_memory_flat(fmu_dir, name):
    # 1,100 cycles in a fresh process; memory measured from cycle 100 (imports and caches warmed) on
    p = subprocess.run([sys.executable, str(HOST), str(fmu_dir), "--cycles", name, "1100", "100"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    marks = json.loads(p.stdout.strip().splitlines()[-1])
    print(name, marks)
    assert marks["cycles_measured"] == 1000
    assert marks["growth_mb"] < RSS_GROWTH_MB, marks


def test_short_soak_is_flat_and_bounded(fmu_dir):
    rep = soak(sim_time=10.0, window=2.0, fmu_dir=fmu_dir)
    print({k: v for k, v in rep.items() if k != "windows"})
    assert len(rep["windows"]) == 5 and rep["windows"][-1]["t_end_s"] == pytest.approx(10.0)
    assert rep["checks"]["memory_flat"] and rep["checks"]["error_bounded"], rep
    # the p2p cycle repeats every 2 (Tm + dwell) s: the error pattern does too
    assert rep["max_abs_error_um_last_window"] == pytest.approx(rep["max_abs_error_um_first_windows"], rel=0.2)
