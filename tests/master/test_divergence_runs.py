"""The divergence check across the bundled work: no healthy run is stopped, whatever its record rate or
component rates; the known divergent ones are, with the component named and the rate advice.

Runs in a pool of two processes (spawn, as ``orchestrate sweep --executor processes``)."""
from __future__ import annotations

import logging
import multiprocessing
import subprocess
import time
from pathlib import Path

import pytest

from orchestrate import api

pytestmark = [pytest.mark.slow, pytest.mark.fmu]

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[2]
QFMU = ROOT / ".venv-qfmu" / "bin"
STOP = 5.0
AMP = "ch2-p2p-sdcarc-amp25k"
MASSES = (2.5, 3.0, 3.34, 4.2)
SEEDS = range(1, 9)


def _run(case: tuple) -> tuple[str, str | None, float, float]:
    """(label, the failure message or None, the last recorded time, wall seconds) of one case:
    (label, scenario, {--set}, {component: rate}, RunOptions fields)."""
    label, name, sets, rates, kw = case
    scen = api.load(name).set_many(sets)
    for comp, hz in rates.items():
        scen = scen.with_rate(comp, hz)
    t = time.perf_counter()
    try:
        res = api.simulate(scen, plot=False, **kw)
        failure = None
    except api.SimulationError as e:
        res, failure = e.result, e.result.failure["message"]
    return label, failure, float(res.time[-1]) if len(res.time) else float("nan"), time.perf_counter() - t


def _run_all(cases: list[tuple]) -> dict[str, tuple]:
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        return {r[0]: r[1:] for r in pool.imap_unordered(_run, cases)}


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    """The session's FMUs, with CoilAmp.fmu beside them when qfmu is installed (``make amp``)."""
    if (QFMU / "python").exists() and not (fmu_dir / "CoilAmp.fmu").exists():
        subprocess.run([str(QFMU / "python"), str(ROOT / "tools" / "current_amp.py"), "--model", "coil", "--dest",
                        str(fmu_dir / "CoilAmp.fmu")], check=True, capture_output=True, text=True)
    return fmu_dir


def test_no_healthy_run_is_stopped(fmus):
    """Every bundled scenario over 5 s, recorded at the base rate, half and a tenth of it (core backend;
    the amplifier scenario, whose CoilAmp is third-party, on the FMU backend); ch5-lugre-set2 at 2.5 kHz
    (a bounded limit cycle); ch2-p2p-sdcarc with the plant at 25 kHz; the tuned scenario over masses x
    noise seeds. Each one reaches its stop time."""
    base = dict(stop_time=STOP, fmu_dir=fmus)
    cases = []
    for name in api.scenarios():
        scen = api.load(name)
        if name == AMP and not (fmus / "CoilAmp.fmu").exists():
            continue  # its amplifier is built by qfmu (make amp)
        backend = "fmu" if name == AMP else "core"
        rate = 1.0 / scen.step_size
        for rr in (None, rate / 2, rate / 10):
            cases.append((f"{name} record {rr}", name, {}, {}, dict(base, backend=backend, record_rate=rr)))
    cases.append(("ch5-lugre-set2 at 2.5 kHz", "ch5-lugre-set2", {}, {},
                  dict(base, backend="core", step_size=0.0004, record_rate=250.0)))
    cases.append(("ch2-p2p-sdcarc plant at 25 kHz", "ch2-p2p-sdcarc", {}, {"plant": 25000.0},
                  dict(base, backend="core", record_rate=250.0)))
    for m in MASSES:
        for seed in SEEDS:
            cases.append((f"tuned m={m} seed={seed}", "ch2-p2p-sdcarc-tuned",
                          {"plant.m": m, "plant.noise_seed": seed}, {}, dict(base, backend="core")))
    t = time.perf_counter()
    out = _run_all(cases)
    wall = time.perf_counter() - t
    log.info("%d runs of %g s in %.1f s (two processes)", len(cases), STOP, wall)
    stopped = {k: v[0] for k, v in out.items() if v[0] is not None}
    assert not stopped, stopped
    short = {k: v[1] for k, v in out.items() if not abs(v[1] - STOP) <= 1e-9}
    assert not short, f"runs that did not reach {STOP} s: {short}"
    assert len(out) == len(cases)


def test_the_amplifier_at_the_base_rate_stops_at_the_same_step_whatever_the_record_rate(fmus):
    """CoilAmp stepped at 2.5 kHz diverges (|1 - w_c h| = 4): the run stops naming amp with the --rate
    advice, at the same instant whether rows are recorded at 2500, 1250 or 250 Hz."""
    if not (fmus / "CoilAmp.fmu").exists():
        pytest.skip("no .venv-qfmu: run `make amp`")
    cases = [(f"record {rr}", AMP, {}, {"amp": 2500.0}, dict(stop_time=STOP, fmu_dir=fmus, record_rate=rr))
             for rr in (None, 1250.0, 250.0)]
    out = _run_all(cases)
    messages = [out[c[0]][0] for c in cases]
    assert all(m is not None and m.startswith("amp: diverged at t = ") and "--rate amp=25000" in m for m in messages)
    assert len({m.split(":")[1] for m in messages}) == 1, messages

