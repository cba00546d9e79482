"""The compiled stepping loop gives the Python reference loop's results bit for bit, on every family of
bundled scenario: single-rate under both schemes, multi-rate, scheduled signals, input tables, a
third-party FMU, streamed windows; and the same failure, at the same instant, with the same rows, when a
component refuses a step, a run diverges or a signal stops it."""
from __future__ import annotations

import dataclasses
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from orchestrate import api, scenario
from orchestrate.cosim import ConfigurationError, RunConfig, Signal, compiled

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "orchestrate" / "scenarios" / "bench" / "ch2-p2p-sdcarc-estimator.toml"


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint64)


def _both(prep: scenario.Prepared, **kw):
    """The run of ``prep`` by the reference loop and by the compiled one, after checking that the second
    is indeed compiled and that the two agree bit for bit: rows, times, steps and failure."""
    runs = []
    for loop in ("python", "compiled"):
        master = prep.master(loop=loop, **kw)
        runs.append(master.run())
    ref, fast = runs
    assert fast.columns == ref.columns
    assert fast.data.shape == ref.data.shape
    assert np.array_equal(_bits(fast.data), _bits(ref.data)), "the rows differ"
    assert np.array_equal(_bits(fast.time), _bits(ref.time))
    assert fast.steps == ref.steps
    assert fast.failure == ref.failure
    return ref, fast


def _prepared(name, fmu_dir, stop, **opts) -> scenario.Prepared:
    scen = api.load(name) if isinstance(name, str) else name
    return scenario.prepare(scen, scenario.RunOptions(stop_time=stop, fmu_dir=fmu_dir, **opts))


@pytest.mark.parametrize("scheme", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("name", [str(BENCH), "ch2-p2p-pid", "ch3-p2p-mass-a", "ch4-online-diarc-load",
                                  "ch5-lugre-set1"])
def test_single_rate_runs_are_the_reference_loops(fmu_dir, name, scheme):
    ref, _ = _both(_prepared(name, fmu_dir, 1.0), scheme=scheme)
    assert ref.failure is None and ref.steps == 2500 and len(ref.time) == 2501


@pytest.mark.parametrize("name", api.scenarios())
def test_every_bundled_scenario_is_the_reference_loops(fmu_dir, request, name):
    """Each bundled scenario over its first 0.2 s (its controller's start, signals from t = 0); the
    amplifier scenario's CoilAmp comes from qfmu (``make amp``)."""
    fmus = request.getfixturevalue("amp_fmu_dir") if name == "ch2-p2p-sdcarc-amp25k" else fmu_dir
    ref, _ = _both(_prepared(name, fmus, 0.2))
    assert ref.failure is None


def test_scheduled_signals_enter_at_the_same_instants(fmu_dir):
    """ch2-p2p-dist1v-sdcarc: a disturbance step scheduled into the plant's input."""
    ref, _ = _both(_prepared("ch2-p2p-dist1v-sdcarc", fmu_dir, 2.0))
    assert ref.failure is None


def test_routes_with_a_conversion_compute_as_the_python_loop(fmu_dir):
    """A connection with a linear transformation (gain and offset) beside unconverted ones."""
    prep = _prepared("ch2-p2p-pid", fmu_dir, 0.5)
    connections = [dataclasses.replace(c, factor=0.75, offset=0.125) if (c.end_element, c.end_connector) ==
                   ("plant", "u") else c for c in prep.system.connections]
    assert connections != list(prep.system.connections)
    converted = dataclasses.replace(prep, system=dataclasses.replace(prep.system, connections=connections))
    ref, _ = _both(converted)
    plain, _ = _both(prep)
    assert not np.array_equal(ref["plant.x"], plain["plant.x"]), "the conversion changes the run"


@pytest.mark.parametrize("record_rate", [None, 250.0])
def test_multirate_with_a_third_party_fmu(amp_fmu_dir, record_rate):
    """ch2-p2p-sdcarc-amp25k: qfmu's CoilAmp at 25 kHz under a 2.5 kHz loop, recorded at the grid's rate
    or at a tenth of the base rate (the divergence check then reads its own ring)."""
    ref, _ = _both(_prepared("ch2-p2p-sdcarc-amp25k", amp_fmu_dir, 0.5, record_rate=record_rate))
    assert ref.failure is None


def test_a_plant_faster_than_the_loop(fmu_dir):
    """The plant at 25 kHz, the rest at 2.5 kHz, under both schemes."""
    scen = api.load("ch2-p2p-sdcarc").with_rate("plant", 25000.0)
    for scheme in ("gauss-seidel", "jacobi"):
        ref, _ = _both(_prepared(scen, fmu_dir, 0.3), scheme=scheme)
        assert ref.failure is None


def test_input_tables_drive_the_controller_alone(fmu_dir):
    """Replaying a recorded loop into the controller: input events at every instant (interpolated)."""
    closed = api.simulate("ch2-p2p-pid", stop_time=0.2, fmu_dir=fmu_dir, plot=False, record=("plant.*",))
    table = api.read_inputs({"time": closed.time, "controller.x_meas": closed["plant.x_meas"]})
    ref, _ = _both(_prepared("ch2-p2p-pid", fmu_dir, 0.2, inputs=(table,)))
    assert ref.failure is None


def test_streamed_windows_and_progress_are_handed_on_alike(fmu_dir):
    prep = _prepared(str(BENCH), fmu_dir, 1.0)
    seen = {}
    for loop in ("python", "compiled"):
        windows, progress = [], []
        res = prep.master(loop=loop, window_steps=300, on_window=lambda i, rows: windows.append((i, rows.copy())),
                          on_progress=progress.append, progress_rows=700).run()
        assert res.failure is None
        seen[loop] = (windows, progress)
    (wr, pr), (wc, pc) = seen["python"], seen["compiled"]
    assert pr == pc and [i for i, _ in wr] == [i for i, _ in wc]
    assert all(np.array_equal(_bits(a), _bits(b)) for (_, a), (_, b) in zip(wr, wc))


def test_a_refused_step_fails_at_the_same_instant_with_the_same_rows(fmu_dir):
    """An infinite disturbance scheduled into the plant at t = 0.1 s: both loops stop at the same instant,
    name the same component and call, and keep the same rows."""
    prep = _prepared("ch2-p2p-pid", fmu_dir, 0.5)
    prep = dataclasses.replace(prep, signals=prep.signals + (Signal("plant.u_dist", (0.0, 0.1), (0.0, math.inf)),))
    ref, _ = _both(prep)
    assert ref.failure is not None and ref.failure["time_s"] == pytest.approx(0.1), ref.failure


def test_a_diverging_run_stops_at_the_same_verdict(amp_fmu_dir, tmp_path):
    """CoilAmp at the base rate diverges: both loops stop at the same scan, naming the amplifier."""
    scen = api.load("ch2-p2p-sdcarc-amp25k").with_rate("amp", 2500.0)
    ref, _ = _both(_prepared(scen, amp_fmu_dir, 1.0))
    assert ref.failure["component"] == "amp" and ref.failure["divergence"]["kind"] == "growth"


def test_a_signal_stops_both_loops_before_the_same_instant(fmu_dir):
    """SIGINT while a window is handed on: the run stops before the next instant, in either loop."""
    def on_window(first, rows):
        if first == 300:
            os.kill(os.getpid(), signal.SIGINT)

    prep = _prepared(str(BENCH), fmu_dir, 1.0)
    results = [prep.master(loop=loop, window_steps=300, on_window=on_window).run() for loop in ("python", "compiled")]
    ref, fast = results
    assert ref.steps == fast.steps == 600
    assert fast.failure == ref.failure and ref.failure["component"] == "master"


def test_compiled_is_refused_where_it_cannot_run(fmu_dir):
    prep = _prepared("ch2-p2p-pid", fmu_dir, 0.1)
    with pytest.raises(ConfigurationError, match=r"loop = 'compiled': the compiled loop steps FMUs only, and "
                                                 r"trajectory, controller, plant run in-process"):
        prep.master(loop="compiled", backend="core").run()
    with pytest.raises(ConfigurationError, match="the compiled loop steps FMUs only"):  # with the plan's problems
        prep.master(loop="compiled", backend="core").plan()
    with pytest.raises(ConfigurationError, match=r"loop = 'fast': allowed 'auto', 'compiled', 'python'"):
        RunConfig(stop_time=1.0, loop="fast")


def test_auto_runs_the_compiled_loop_on_fmus_and_the_reference_in_process(fmu_dir, monkeypatch):
    calls = []
    run = compiled.Steps.run
    monkeypatch.setattr(compiled.Steps, "run", lambda self, *a: calls.append(a) or run(self, *a))
    prep = _prepared("ch2-p2p-pid", fmu_dir, 0.1)
    assert prep.master().run().failure is None and calls
    calls.clear()
    assert prep.master(backend="core").run().failure is None and not calls


def test_without_a_compiler_auto_steps_in_python_and_says_so_once(fmu_dir, tmp_path, monkeypatch, caplog):
    import fmubuild
    from fmubuild import toolchain

    def no_zig():
        raise toolchain.ToolchainUnavailable("the ziglang package is not installed")

    monkeypatch.setattr(compiled, "_LIBRARY", {})  # this process has not tried to load it yet
    monkeypatch.setattr(fmubuild, "work_dir", lambda name: tmp_path / name)  # where nothing is built
    monkeypatch.setattr(toolchain, "cc", no_zig)
    prep = _prepared("ch2-p2p-pid", fmu_dir, 0.1)
    with caplog.at_level("WARNING", logger="orchestrate"):
        first = prep.master().run()
        second = prep.master().run()
    assert first.failure is None and second.failure is None
    said = [r.getMessage() for r in caplog.records if "compiled loop is unavailable" in r.getMessage()]
    assert said == ["the compiled loop is unavailable, runs step in the Python loop: the ziglang package is "
                    "not installed"]
    with pytest.raises(ConfigurationError, match="loop = 'compiled': the ziglang package is not installed"):
        prep.master(loop="compiled").run()


def test_a_build_folder_that_cannot_be_written_is_said_not_raised(fmu_dir, tmp_path, monkeypatch, caplog):
    import fmubuild

    blocked = tmp_path / "file"
    blocked.write_text("")  # a file where the folder would be
    monkeypatch.setattr(compiled, "_LIBRARY", {})
    monkeypatch.setattr(fmubuild, "work_dir", lambda name: blocked / name)
    with caplog.at_level("WARNING", logger="orchestrate"):
        res = _prepared("ch2-p2p-pid", fmu_dir, 0.1).master().run()
    assert res.failure is None
    assert any("cannot write the compiled loop into" in r.getMessage() for r in caplog.records)
