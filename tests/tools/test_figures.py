"""The figures on small synthetic runs: titles true to the run (name, edits, how it ran, failure), a unit
on every axis, lengths in a unit that reads well, the failure marked, the zoom panel of a long run,
undefined estimates not drawn, and the sweep and tuning figures labelled by name and unit."""
from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.figure import Figure

from orchestrate import api, plots
from orchestrate.cli import main
from orchestrate.cosim import ConfigurationError, Result
from orchestrate.reports import ch3
from orchestrate.scenario import RunOptions

H = 1 / 2500


def _moves(t: np.ndarray) -> np.ndarray:
    """A P2P-like reference: 0.4 m out in 1 s, dwell 1 s, back in 1 s, dwell 1 s, repeated."""
    ph = t % 4.0
    return np.where(ph < 1, 0.4 * ph, np.where(ph < 2, 0.4, np.where(ph < 3, 0.4 - 0.4 * (ph - 2), 0.0)))


def _result(scen: api.Scenario, signals: dict[str, np.ndarray], t: np.ndarray, failure: dict | None = None,
            options: RunOptions | None = None, metrics: dict | None = None) -> api.SimulationResult:
    data = np.column_stack(list(signals.values()))
    record = Result(t, list(signals), data, steps=len(t) - 1, wall_s=0.0, failure=failure)
    return api.SimulationResult(scen, options or RunOptions(), scen.system(), record, metrics or {})


def _loop(t: np.ndarray, error: np.ndarray) -> dict[str, np.ndarray]:
    xd = _moves(t)
    return {"plant.x_meas": xd + error, "trajectory.x_d": xd, "controller.u": np.sin(t), "plant.x": xd + error}


def _texts(fig: Figure) -> list[str]:
    return [fig.get_suptitle()] + [t for ax in fig.axes for t in
                                   (ax.get_title("left"), ax.get_ylabel(), ax.get_xlabel())]


def test_tracking_title_is_the_run_and_its_edits_wrapped():
    scen = api.load("ch2-p2p-sdcarc-amp25k").set("plant.m", 4.0).with_rate("amp", 2500.0, "--rate")
    t = np.arange(0, 2.0, H)
    res = _result(scen, _loop(t, np.full(len(t), 2e-6)), t, options=RunOptions(backend="core", scheme="jacobi"))
    title = res.plot().get_suptitle()
    lines = title.splitlines()
    assert lines[0] == "ch2-p2p-sdcarc-amp25k"
    assert all(len(line) <= plots.TITLE_WIDTH for line in lines)  # wrapped, not cut
    flat = " ".join(lines)
    assert "bundled as: ch2-p2p-sdcarc with a 2 kHz current-loop amplifier" in flat  # the whole description
    assert "edited: plant.m = 4; amp at 2500 Hz" in flat
    assert "run: jacobi, core backend, base rate 2.5 kHz, 40 s" in flat
    # the bundled scenario as it is: no "edited" line, the description as written
    plain = _result(api.load("ch2-p2p-sdcarc-amp25k"), _loop(t, np.zeros(len(t))), t).plot().get_suptitle()
    assert "edited" not in plain and "bundled as" not in plain


def test_tracking_marks_the_failure_and_greys_what_was_not_simulated():
    t = np.arange(0, 30.0, 10 * H)
    failure = {"component": "plant", "call": "fmi2DoStep", "time_s": 30.0,
               "message": "plant: plant.x = 1.2e3 m left its bound [-10, 10] m; the run is stopped, rows kept"}
    res = _result(api.load("ch2-p2p-sarc"), _loop(t, 1e-9 * t ** 4), t, failure=failure)
    fig = res.plot()
    assert fig.get_suptitle().splitlines()[0] == ("ch2-p2p-sarc — FAILED at t = 30 s: plant: plant.x = 1.2e3 m left "
                                                  "its bound [-10, 10] m")
    time_axes = [ax for ax in fig.axes if ax.get_xlim()[1] == 40.0]  # drawn to the planned 40 s
    assert len(time_axes) == 3
    for ax in time_axes:
        assert [ln for ln in ax.get_lines() if list(ln.get_xdata()) == [30.0, 30.0]], "a line at the failure"
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert "failed at 30 s of 40 s (plant)" in labels and "not simulated" in labels
    # a run failing early is drawn over what it recorded, not squeezed into the horizon
    early = _result(api.load("ch2-p2p-sarc"), _loop(t[:20], 0 * t[:20]), t[:20],
                    failure={**failure, "time_s": float(t[19])}).plot()
    assert early.axes[0].get_xlim()[1] < 1.0
    assert "failed at 0.076 s of 40 s (plant)" in early.axes[0].get_legend_handles_labels()[1]


def test_tracking_lengths_in_a_unit_that_reads_well_and_every_axis_has_one():
    t = np.arange(0, 2.0, H)
    fig = _result(api.load("ch2-p2p-sarc"), _loop(t, -0.12 * t / 2), t).plot()  # e down to -0.12 m
    ylabels = [ax.get_ylabel() for ax in fig.axes]
    assert ylabels[0] == "position [mm]"
    assert ylabels[1] == "tracking error e [mm]"  # −120 mm, not −120000 µm
    assert ylabels[-1] == "control input [V]" and fig.axes[-1].get_title("left") == "controller.u"
    assert all(label.endswith("]") for label in ylabels)
    assert plots.length_scale([3e-6, -27e-6]) == (1e6, "µm")
    assert plots.length_scale([-0.12]) == (1e3, "mm")
    assert plots.length_scale([1.6]) == (1.0, "m")
    assert plots.length_scale([math.nan, math.inf]) == (1e6, "µm")


def test_a_long_run_of_many_moves_gets_a_zoom_on_its_largest_error():
    t = np.arange(0, 40.0, H)
    e = 1e-6 * np.sin(50 * t)
    e[(t > 21.0) & (t < 21.2)] = 30e-6  # the largest error, in the dwell after the move starting at 20 s
    fig = _result(api.load("ch2-p2p-sarc"), _loop(t, e), t).plot()
    assert len(fig.axes) == 4
    zoom = fig.axes[2]
    assert zoom.get_ylabel() == "e, zoomed [µm]"
    lo, hi = zoom.get_xlim()
    assert 19.9 <= lo <= 20.0 and hi == pytest.approx(22.0, abs=2 * H)  # that move and its dwell
    assert "the move with the largest |e|" in zoom.get_title("left")
    # a short run of one move reads at a glance: no zoom
    short = np.arange(0, 1.5, H)
    assert len(_result(api.load("ch2-p2p-sarc"), _loop(short, 0 * short), short).plot().axes) == 3


def test_plot_signals_globs_units_and_refusals(tmp_path):
    t = np.arange(0, 1.0, H)
    sig = {**_loop(t, np.zeros(len(t))), "plant.v": np.cos(t), "estimator.m_star_running": 3 + 0 * t}
    res = _result(api.load("ch2-p2p-sarc"), sig, t)
    fig = res.plot(signals=["plant.x*", "trajectory.x_d", "estimator.m_star_running"])
    ylabels = [ax.get_ylabel() for ax in fig.axes]
    assert ylabels == ["length [mm]", "mass [kg]"]  # one panel per unit, lengths scaled
    legend = [text.get_text() for text in fig.axes[0].get_legend().get_texts()]
    assert legend == ["measured position x_meas (plant)", "true position x (plant)", "reference x_d (trajectory)"]
    assert fig.get_suptitle().startswith("ch2-p2p-sarc: plant.x_meas, plant.x, trajectory.x_d, estimator.m_star_running")
    assert res.plot(tmp_path / "s.png", signals=["plant.v"]) == tmp_path / "s.png"
    with pytest.raises(ConfigurationError, match=r"signal 'plant.xx': no recorded signal matches; did you mean plant.x"):
        res.plot(signals=["plant.xx"])


def test_orchestrate_plot_reads_a_run_folder(tmp_path, capsys):
    t = np.arange(0, 1.0, H)
    failure = {"component": "controller", "call": "fmi2DoStep", "time_s": 0.5, "message": "u is NaN"}
    res = _result(api.load("ch2-p2p-sarc"), _loop(t, np.zeros(len(t))), t, failure=failure)
    res.record.write_csv(tmp_path / "results.csv")
    (tmp_path / "failure.json").write_text('{"component": "controller", "time_s": 0.5, "message": "u is NaN"}')
    assert main(["plot", str(tmp_path), "plant.*", "controller.u"]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "plot.png")
    assert (tmp_path / "plot.png").stat().st_size > 0
    t_read, signals, fail = plots.read_run_folder(tmp_path, ["controller.u"])
    assert np.array_equal(t_read, t) and np.array_equal(signals["controller.u"], np.sin(t)) and fail["time_s"] == 0.5
    assert main(["plot", str(tmp_path), "nothing.here"]) == 2
    assert "signal 'nothing.here': no recorded signal matches" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "absent"), "plant.x"]) == 2
    assert not (tmp_path / "absent").exists()


def test_quantities_come_from_one_table_or_the_cores_contract():
    assert plots.axis_label("eM_um") == "e_M = max |e| [µm]"
    assert plots.axis_label("Cu") == "C_u = L2[Δu] / L2[u] [–]"
    assert plots.axis_label("plant.m") == "plant.m, moving mass [kg]"
    assert plots.axis_label("plant.a") == "plant.a, true acceleration [m/s²]"
    assert plots.axis_label("controller.sdcarc.k1").startswith("controller.sdcarc.k1, ")
    assert plots.quantity("signal.plant.u_dist.values.1") == plots.Quantity("plant.u_dist: value 1", "V")
    assert plots.quantity("signal.plant.u_dist.times.1") == plots.Quantity("plant.u_dist: time of step 1", "s")
    assert plots.quantity("no_such_key") == plots.Quantity("no_such_key", "")


def test_sweep_summary_names_axes_and_legend(tmp_path, monkeypatch):
    spec = SimpleNamespace(name="dist-mass", scenario="ch2-p2p-sdcarc", description="eM over disturbance x mass",
                           stop_time=10.0, metrics=("eM_um",), grid={"plant.m": [1.5, 3.0],
                                                                     "signal.plant.u_dist.values.1": [0.0, 0.5]},
                           random={}, keys=["plant.m", "signal.plant.u_dist.values.1"],
                           signals=[{"target": "plant.u_dist", "times": [0.0, 3.0], "values": [0.0, 1.0]}])
    rows = [{"status": "ok", "plant.m": m, "signal.plant.u_dist.values.1": d, "eM_um": 10 * m + d}
            for m in (1.5, 3.0) for d in (0.0, 0.5)] + [{"status": "failed", "plant.m": 3.0}]
    saved = {}
    monkeypatch.setattr(Figure, "savefig", lambda self, path, **kw: saved.setdefault("fig", self))
    assert plots.summary_plot(spec, rows, tmp_path / "summary.png") == tmp_path / "summary.png"
    fig = saved["fig"]
    ax = fig.axes[0]
    assert ax.get_xlabel() == "plant.m, moving mass [kg]"
    assert ax.get_ylabel() == "e_M = max |e| [µm]"
    legend = ax.get_legend()
    assert legend.get_title().get_text() == "plant.u_dist from t = 3 s [V]"
    assert [x.get_text() for x in legend.get_texts()] == ["0 V", "0.5 V"]
    assert " ".join(fig.get_suptitle().splitlines()) == ("sweep dist-mass on ch2-p2p-sdcarc: 4 runs ok, 1 failed (not "
                                                         "drawn), 10 s each eM over disturbance x mass")


@pytest.mark.parametrize("aggregate, ylabel", [
    ("worst", "e_M = max |e|, worst over 5 conditions [µm]"),
    ("ratio", "e_M = max |e|, worst ratio to the scenario's gains' [–]")])
def test_pareto_axes_say_the_index_its_unit_and_the_aggregate(tmp_path, monkeypatch, aggregate, ylabel):
    spec = SimpleNamespace(objective="eM", aggregate=aggregate, conditions=(1, 2, 3, 4, 5),
                           scenario=SimpleNamespace(name="ch2-p2p-sdcarc"), stop_time=10.0)
    rows = [{"trial": str(i), "status": "ok", "feasible": "1", "Cu": 0.3 + i / 10, "objective": 10 - i}
            for i in range(3)]
    saved = {}
    monkeypatch.setattr(Figure, "savefig", lambda self, path, **kw: saved.setdefault("fig", self))
    plots.pareto_plot(spec, rows, rows, rows[0], rows[2], tmp_path / "pareto.png", "eM_um")
    ax = saved["fig"].axes[0]
    assert ax.get_ylabel() == ylabel
    assert ax.get_xlabel().startswith("C_u = L2[Δu] / L2[u], ") and ax.get_xlabel().endswith("[–]")
    assert "eM_um" not in ax.get_ylabel()


def _ch3_outcomes() -> dict[str, api.SimulationResult]:
    """Synthetic ch3 runs: the running estimate undefined (0) until 0.4 s and after 2.5 s."""
    t = np.arange(0, 20.0, 10 * H)
    outs = {}
    for spec in ch3.RUNS:
        if "noreplan" in spec.key:
            continue
        m = np.where((t >= 0.4) & (t < 2.5), 3.4, 0.0)
        sig = {**_loop(t, 1e-6 * np.sin(t)), "estimator.m_star_running": m}
        outs[spec.key] = _result(api.load(spec.scenario), sig, t, metrics={"t_m_star_s": 0.8, "m_star_kg": 3.4})
    return outs


def test_ch3_mass_figure_masks_undefined_estimates_and_labels_every_trace():
    outs = _ch3_outcomes()
    fig = ch3.mass_figure(outs, "p2p")
    ax_m, ax_e = fig.axes
    assert fig.get_suptitle().startswith("Chapter 3, P2P moves, mass ranges (a)–(c): running batch mass estimate")
    assert ax_m.get_xlim() == ax_e.get_xlim() == (0.0, pytest.approx(2.9))  # one time range for both panels
    lines = {ln.get_label(): ln for ln in ax_m.get_lines()}
    assert {"P2P (a), fixed N = 2500", "P2P (a), automatic N", "P2P (c), automatic N"} <= set(lines)
    assert f"true mass {ch3.TRUE_MASS} kg" in lines
    y = np.asarray(lines["P2P (b), fixed N = 2500"].get_ydata(), dtype=float)
    assert np.isnan(y[:10]).all() and not (y == 0.0).any()  # undefined: not drawn, never 0 kg
    assert ax_m.get_ylabel() == "running batch mass estimate [kg]" and ax_e.get_ylabel() == "tracking error e [µm]"



def test_one_peak_that_hides_the_rest_gets_a_panel_with_its_y_range_cut():
    t = np.arange(0, 14.0, 10 * H)
    e = 1e-6 * np.sin(20 * t)
    e[(t > 3.0) & (t < 4.0)] = 0.05  # a 50 mm strike among µm errors
    fig = _result(api.load("ch2-strike6v-sarc"), _loop(t, e), t).plot()
    assert len(fig.axes) == 4
    band = fig.axes[2]
    assert band.get_ylabel() == "e, y-range cut [µm]"
    peak_at = t[np.argmax(np.abs(e))]  # the first sample after 3 s
    assert band.get_title("left").endswith(f"the peak of 50 mm at {peak_at:.4g} s is off this scale")
    assert 1.0 < band.get_ylim()[1] < 10.0
    assert plots.error_band(1e-6 * np.sin(20 * t)) is None  # no peak dwarfs the rest: no such panel
