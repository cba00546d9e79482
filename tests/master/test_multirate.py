"""Multi-rate co-simulation: each component at its own rate on the finest grid.

The hand-computed case: two third-party qfmu FMUs in a loop, a feed-through gain ``g`` (y1 = u1 - u2: the
error between a unit step r into u1 and the amplifier's output into u2) and the first-order amplifier
``a`` (CurrentAmp.fmu: one Euler step per communication step of x' = A (x - u), y1 = x, with
A = (phi - 1) / T, so that at its design step T = 0.4 ms one step is x <- u + (x - u) phi). Stepped every
H, ten steps multiply x - u by q = (1 + H A)^10. What each component reads at which instant is the rule of
:mod:`orchestrate.cosim.plan`; the recurrences below are that rule written out for this loop.
"""
from __future__ import annotations

import dataclasses
import math
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from orchestrate import ssp
from orchestrate.cosim import ConfigurationError, Master, RunConfig, Signal
from orchestrate.cosim.divergence import FIRST_SCAN

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parents[2]
QFMU = ROOT / ".venv-qfmu" / "bin"
T = 1.0 / 2500.0
PHI = math.exp(-T * 2.0 * math.pi * 1500.0)
A = (PHI - 1.0) / T


@pytest.fixture(scope="module")
def loop_fmus(tmp_path_factory):
    if not (QFMU / "python").exists():
        pytest.skip("no .venv-qfmu: run `make amp`")
    d = tmp_path_factory.mktemp("multirate")
    subprocess.run([str(QFMU / "python"), str(ROOT / "tools" / "current_amp.py"), "--dest", str(d / "CurrentAmp.fmu")],
                   check=True, capture_output=True, text=True)
    subprocess.run([str(QFMU / "qfmu"), "ss", "-A", "[[0.0]]", "-B", "[[0.0, 0.0]]", "-C", "[[0.0]]",
                    "-D", "[[1.0, -1.0]]", "-o", "Gain.fmu"], check=True, capture_output=True, text=True, cwd=d)
    return d


def _system(d: Path) -> ssp.SystemStructure:
    return ssp.SystemStructure("loop", [ssp.Component("g", str(d / "Gain.fmu")), ssp.Component("a", str(d / "CurrentAmp.fmu"))],
                               [ssp.Connection("a", "y1", "g", "u2"), ssp.Connection("g", "y1", "a", "u1")])


def _run(d: Path, rates: dict, scheme: str, record_rate: float | None = None, stop: float = 0.02):
    cfg = RunConfig(stop_time=stop, step_size=T, scheme=scheme, signals=(Signal("g.u1", (0.0,), (1.0,)),),
                    rates=tuple(rates.items()), record_rate=record_rate)
    res = Master(_system(d), cfg).run()
    assert res.failure is None, res.failure
    return res["g.y1"], res["a.y1"], res


def test_fast_amplifier_under_a_base_rate_gain_gauss_seidel(loop_fmus):
    """a at 25 kHz, g at 2.5 kHz: g reads a's output at t_k (its step that ended there), holds its command
    over its 0.4 ms; a steps ten times on that held command. Row j (base rate): g_j = 1 - a_j,
    a_{j+1} = g_j + (a_j - g_j) q."""
    g, a, res = _run(loop_fmus, {"a": 25000.0}, "gauss-seidel")
    q = (1.0 + T / 10 * A) ** 10
    assert len(a) == 51 and np.allclose(np.diff(res.time), T)
    assert a[0] == 0.0 and g[0] == 1.0
    np.testing.assert_allclose(g[:-1], 1.0 - a[:-1], rtol=0, atol=1e-11)
    np.testing.assert_allclose(a[1:], g[:-1] + (a[:-1] - g[:-1]) * q, rtol=0, atol=1e-11)
    assert a[1] == pytest.approx(1.0 - q, abs=1e-11)


def test_fast_amplifier_under_a_base_rate_gain_jacobi(loop_fmus):
    """Jacobi: g's command computed at t_k enters the exchange when its step ends, at t_k + 0.4 ms. Row j
    shows G_j, the command a steps on over [t_j, t_j+1): G_0 = 1 - a_0 = 1 (g's output at t0, from its
    inputs at t0, read before the first step), G_j = 1 - a_{j-1}; a_{j+1} = G_j + (a_j - G_j) q."""
    g, a, _ = _run(loop_fmus, {"a": 25000.0}, "jacobi")
    q = (1.0 + T / 10 * A) ** 10
    assert g[0] == 1.0 and g[1] == 1.0 and a[1] == pytest.approx(1.0 - q, abs=1e-11)
    np.testing.assert_allclose(g[1:-1], 1.0 - a[:-2], rtol=0, atol=1e-11)
    # the stop row: g given its inputs at T and read, without a step (master's docstring)
    assert g[-1] == pytest.approx(1.0 - a[-1], abs=1e-11)
    np.testing.assert_allclose(a[1:], g[:-1] + (a[:-1] - g[:-1]) * q, rtol=0, atol=1e-11)


def test_slow_amplifier_is_held_between_its_steps(loop_fmus):
    """g at 25 kHz, a at 2.5 kHz (its design step: one step is exact ZOH, factor PHI), every grid instant
    recorded: a's output changes only every ten rows (held), g follows it at once (Gauss-Seidel)."""
    g, a, res = _run(loop_fmus, {"g": 25000.0}, "gauss-seidel", record_rate=25000.0)
    assert len(a) == 501 and np.allclose(np.diff(res.time), T / 10)
    blocks = a[:-1].reshape(-1, 10)
    assert np.all(blocks == blocks[:, :1]), "a's output is held over its 0.4 ms step"
    # rows of the steps (the stop row: see the master's docstring)
    np.testing.assert_allclose(g[:-1], 1.0 - a[:-1], rtol=0, atol=1e-11)
    aj, gj = a[::10], g[::10]
    np.testing.assert_allclose(aj[1:], gj[:-1] + (aj[:-1] - gj[:-1]) * PHI, rtol=0, atol=1e-11)


def test_slow_amplifier_jacobi(loop_fmus):
    """Jacobi, g at 25 kHz, a at 2.5 kHz: a reads at t_j g's output of the grid step before (1 - a_{j-1};
    at t_0 g's output at t0, 1 - a_0 = 1), a_{j+1} = u_j + (a_j - u_j) PHI; g at t_k reads a's output
    published at t_k."""
    g, a, _ = _run(loop_fmus, {"g": 25000.0}, "jacobi")
    u = np.concatenate(([1.0], 1.0 - a[:-2]))
    np.testing.assert_allclose(a[1:], u + (a[:-1] - u) * PHI, rtol=0, atol=1e-11)
    np.testing.assert_allclose(g[:-1], 1.0 - a[:-1], rtol=0, atol=1e-11)


def test_a_coarser_record_rate_keeps_every_other_row(loop_fmus):
    """A record rate below the base rate (every component at the base rate): its rows are every other row of
    the run recorded at the base rate."""
    for scheme in ("gauss-seidel", "jacobi"):
        g1, a1, _ = _run(loop_fmus, {}, scheme)
        g2, a2, _ = _run(loop_fmus, {"a": 2500.0}, scheme, record_rate=1250.0)
        assert np.array_equal(a1[::2], a2) and np.array_equal(g1[::2], g2)


def test_rates_that_do_not_nest_along_a_connection_are_refused(loop_fmus):
    with pytest.raises(ConfigurationError, match="do not nest"):
        _run(loop_fmus, {"a": 5000.0, "g": 7500.0}, "gauss-seidel")


# -- divergence ---------------------------------------------------------------------------------

def test_a_component_growing_geometrically_stops_the_run_at_the_verdict(loop_fmus, tmp_path):
    """x' = 1e5 x + u stepped by one Euler step of 0.4 ms grows 41x per step; it declares no scale (FMI's
    nominal 1): the run stops at the step ending eight growing steps counted from the floor (1e-3), beyond
    1000; failure.json names the component and suggests a finer rate; the rows kept end at that step."""
    subprocess.run([str(QFMU / "qfmu"), "ss", "-A", "[[100000.0]]", "-B", "[[1.0]]", "-C", "[[1.0]]", "-D", "[[0.0]]",
                    "-o", "Unstable.fmu"], check=True, capture_output=True, text=True, cwd=tmp_path)
    system = ssp.SystemStructure("one", [ssp.Component("fast", str(tmp_path / "Unstable.fmu"))], [])
    cfg = RunConfig(stop_time=2.0, step_size=T, signals=(Signal("fast.u1", (0.0,), (1.0,)),))
    res = Master(system, cfg).run()
    f = res.failure
    assert f is not None and f["component"] == "fast" and f["divergence"]["kind"] == "growth"
    x = res["fast.y1"]
    k = int(np.argmax(x >= 1e-3))  # the first value from which growth counts
    assert k >= 1 and np.all(x[k + 1:] > 2 * x[k:-1]) and x[-1] > 1e3
    assert f["time_s"] == pytest.approx((k + 8) * T) and res.steps == k + 9 == len(x)
    assert f["divergence"]["rows_kept"] == len(x) and f["divergence"]["reached_s"] == pytest.approx(FIRST_SCAN * T)
    assert "--rate fast=25000" in f["message"] and "base rate 2500 Hz" in f["message"]
    assert f"rows kept end at t = {(k + 8) * T:.6g} s" in f["message"]
    # streamed in windows of 4 rows: the windows handed on end at the verdict too
    got = []
    streamed = Master(system, dataclasses.replace(cfg, window_steps=4,
                                                  on_window=lambda i, rows: got.append((i, rows.copy())))).run()
    assert streamed.failure["time_s"] == f["time_s"] and [i for i, _ in got] == list(range(0, len(x), 4))
    assert np.array_equal(np.vstack([r for _, r in got])[:, streamed.columns.index("fast.y1")], x)


def test_a_component_fed_an_overflow_before_the_first_scan_blames_its_producer(loop_fmus, amp_fmu_dir, tmp_path):
    """x' = 1e200 x + u overflows in its third step; the plant refuses the non-finite input at once, long
    before the first scan: the check of the rows so far names the producer, then the plant's refusal."""
    subprocess.run([str(QFMU / "qfmu"), "ss", "-A", "[[1e200]]", "-B", "[[1.0]]", "-C", "[[1.0]]", "-D", "[[0.0]]",
                    "-o", "Overflow.fmu"], check=True, capture_output=True, text=True, cwd=tmp_path)
    system = ssp.SystemStructure("two", [ssp.Component("fast", str(tmp_path / "Overflow.fmu")),
                                         ssp.Component("plant", str(amp_fmu_dir / "Plant.fmu"))],
                                 [ssp.Connection("fast", "y1", "plant", "u")])
    cfg = RunConfig(stop_time=1.0, step_size=T, signals=(Signal("fast.u1", (0.0,), (1.0,)),))
    res = Master(system, cfg).run()
    f = res.failure
    assert f["component"] == "fast" and f["divergence"]["kind"] == "non-finite"
    assert "(then plant: fmi2DoStep failed at t = " in f["message"]
    assert f["time_s"] < FIRST_SCAN * T and f["divergence"]["reached_s"] >= f["time_s"]
    # the row of the failing instant is not kept (its steps were not all done): the rows end before it
    assert len(res.time) == f["divergence"]["rows_kept"] and res.time[-1] == f["divergence"]["last_row_s"]
    assert res.time[-1] <= f["time_s"]


def test_the_amplifier_diverging_at_the_base_rate_is_named_not_the_plant(amp_fmu_dir, tmp_path):
    """CoilAmp stepped once per 0.4 ms (|1 - w_c h| = 4): its output grows fourfold per step and
    overflows, the plant then refuses the non-finite input; failure.json names the amplifier, at its
    growth, and suggests --rate amp=25000 (exit 1, the results up to the verdict kept)."""
    import json

    from orchestrate.cli import main

    scen = ROOT / "orchestrate" / "scenarios" / "ch2-p2p-sdcarc-amp25k.toml"
    toml = tmp_path / "amp-base.toml"
    toml.write_text(scen.read_text().replace("amp = 25000.0", "amp = 2500.0")
                    .replace('system = "systems/', f'system = "{scen.parent}/systems/'))
    out = tmp_path / "run"
    assert main(["run", str(toml), "--stop-time", "1", "--out", str(out), "--fmu-dir", str(amp_fmu_dir)]) == 1
    failure = json.loads((out / "failure.json").read_text())
    assert failure["component"] == "amp" and failure["divergence"]["output"] == "y1"
    assert "--rate amp=25000" in failure["message"]
    d = failure["divergence"]
    assert d["kind"] == "growth" and failure["time_s"] < 0.01, "found at its growth, long before it overflows"
    assert d["reached_s"] < 0.1, "stopped at an early scan, long before the plant would refuse the overflow"
    assert "then plant" not in failure["message"]
    assert (out / "results.csv").read_text().count("\n") == 1 + d["rows_kept"], "the rows end at the verdict"


# -- export and libcosim ------------------------------------------------------------------------

def test_export_writes_the_grid_and_step_size_hints_and_reads_them_back(amp_fmu_dir, tmp_path):
    """The exported archive's base step is the grid step (40 us); every component but the amplifier carries
    osp:StepSizeHint = its step (+ half a nanosecond against libcosim's truncation); read back, the rates
    are the same and the run is the same."""
    from lxml import etree

    from orchestrate import api, scenario
    from orchestrate.export import step_hint

    path = api.export_ssp("ch2-p2p-sdcarc-amp25k", tmp_path / "mr.ssp", stop_time=0.2, fmu_dir=amp_fmu_dir)
    root = etree.fromstring(zipfile.ZipFile(path).read("SystemStructure.ssd"))
    hints = {c.get("name"): c.find("ssd:Annotations/ssc:Annotation/osp:StepSizeHint", ssp.NS)
             for c in root.iter(f"{{{ssp.NS['ssd']}}}Component")}
    assert hints.pop("amp") is None
    assert {n: float(h.get("value")) for n, h in hints.items()} == {n: step_hint(10, T / 10) for n in hints}
    assert step_hint(10, T / 10) == 0.0004000005
    system = ssp.read(path)
    assert system.step_size == pytest.approx(T / 10)
    back = scenario.load(path)
    assert back.step_size == pytest.approx(T / 10)
    assert back.rates == {n: pytest.approx(2500.0) for n in hints}
    a = api.simulate("ch2-p2p-sdcarc-amp25k", stop_time=0.2, fmu_dir=amp_fmu_dir)
    b = api.simulate(back, fmu_dir=amp_fmu_dir, record_rate=2500.0)
    assert np.array_equal(a["plant.x"], b["plant.x"])


@pytest.mark.slow
def test_libcosim_steps_the_exported_multirate_system_as_our_jacobi_run(amp_fmu_dir):
    """ch2-p2p-sdcarc-amp25k exported and run by OSP libcosim (amplifier at 25 kHz, the rest at 2.5 kHz):
    plant.x equals our --scheme jacobi run within 1e-9 m, and so do the amplifier's and controller's outputs."""
    pytest.importorskip("libcosimpy")
    from orchestrate import api

    ours = api.simulate("ch2-p2p-sdcarc-amp25k", stop_time=2.0, scheme="jacobi", fmu_dir=amp_fmu_dir)
    theirs = api.simulate("ch2-p2p-sdcarc-amp25k", stop_time=2.0, engine="libcosim", fmu_dir=amp_fmu_dir)
    assert len(ours.time) == len(theirs.time) == 5001
    assert np.max(np.abs(ours["plant.x"] - theirs["plant.x"])) < 1e-9
    for name in ("amp.y1", "controller.u"):
        assert np.max(np.abs(ours[name] - theirs[name])) < 1e-9 * max(1.0, np.max(np.abs(ours[name])))


def test_record_rate_changes_the_rows_not_the_indices(amp_fmu_dir, tmp_path):
    """--record-rate 25000 writes every 40 us row; the indices stay at the controller's sampling instants
    (the same numbers as with rows at the base rate)."""
    from orchestrate.cli import main

    base, fine = tmp_path / "base", tmp_path / "fine"
    args = ["run", "ch2-p2p-sdcarc-amp25k", "--stop-time", "0.4", "--fmu-dir", str(amp_fmu_dir)]
    assert main(args + ["--out", str(base)]) == 0
    assert main(args + ["--out", str(fine), "--record-rate", "25000"]) == 0
    rows_base = np.loadtxt(base / "results.csv", delimiter=",", skiprows=1)
    rows_fine = np.loadtxt(fine / "results.csv", delimiter=",", skiprows=1)
    assert len(rows_base) == 1001 and len(rows_fine) == 10001
    np.testing.assert_allclose(np.diff(rows_fine[:, 0]), T / 10, rtol=1e-9)
    # every signal bit for bit; the time column is t0 + j * the record step of each run, so row 10 k of the
    # fine run is 10 k * (T / 10), row k of the base run k * T: the same instant up to the last bit
    assert np.array_equal(rows_fine[::10, 1:], rows_base[:, 1:])
    assert np.max(np.abs(rows_fine[::10, 0] - rows_base[:, 0]) / np.maximum(rows_base[:, 0], T)) <= 2.0**-52
    import json

    m_base, m_fine = (json.loads((d / "metrics.json").read_text()) for d in (base, fine))
    for key in ("eM_um", "eF_um", "L2e_um", "L2u_V", "Cu"):
        assert m_fine[key] == m_base[key], key
