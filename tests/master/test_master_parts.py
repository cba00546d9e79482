"""The master's parts on their own: the public plan, the backends behind one protocol, the recorder."""
from __future__ import annotations

import ctypes
from dataclasses import replace

import numpy as np
import pytest

from orchestrate import scenario
from orchestrate.cosim import (Component, ConfigurationError, FmiLogger, Master, Recorder, RunConfig, Signal,
                                build_plan, make_component)


@pytest.fixture(scope="module")
def pid():
    scen = scenario.load("ch2-p2p-pid")
    return scen, scen.system()


def _cfg(scen, fmu_dir=None, **kw):
    """The run's configuration; the core backend needs no ``fmu_dir`` (no FMU file)."""
    return RunConfig(stop_time=0.1, step_size=scen.step_size, signals=scen.signals, fmu_dir=fmu_dir, **kw)


def test_plan_is_what_the_loop_records(pid):
    scen, system = pid
    cfg = _cfg(scen, backend="core")
    plan = build_plan(system, cfg, scen.parameters)
    result = Master(system, cfg, scen.parameters).run(plan)
    assert result.failure is None and result.columns == list(plan.columns) and result.steps == plan.n_steps == 250
    assert result.data.shape == (251, len(plan.columns))  # the steps' instants, then the stop time
    assert plan.feedthrough == ("controller",) and set(plan.order) == {c.name for c in system.components}
    for comp in system.components:
        assert plan.parameters[comp.name] == {**comp.parameters, **scen.parameters.get(comp.name, {})}
    for name, b in plan.bindings.items():
        assert list(plan.columns[b.offset:b.offset + len(b.outputs)]) == [f"{name}.{o}" for o in b.outputs]
        for i, j, factor, offset in b.routes:  # every connected input reads its source's column
            k = next((k for k in system.connections if (k.end_element, k.end_connector) == (name, b.inputs[i])), None)
            if k is not None:
                assert plan.columns[j] == f"{k.start_element}.{k.start_connector}"
                assert (factor, offset) == (k.factor, k.offset)
            else:
                assert plan.columns[j] == f"{name}.{b.inputs[i]}"  # a signal, at its target's column


def test_signal_events_give_the_values_of_signal_at(pid):
    scen, system = pid
    sig = Signal("plant.u_dist", (0.0, 0.0101, 0.0101, 0.05, 0.07), (0.5, 1.0, -2.0, 3.0, 0.0))
    cfg = replace(_cfg(scen, backend="core"), signals=(sig,))
    plan = build_plan(system, cfg, scen.parameters)
    j = plan.column("plant.u_dist")
    value, per_step = 0.0, []
    events = dict(plan.events)
    for k in range(plan.n_steps):
        value = dict(events.get(k, ())).get(j, value)
        per_step.append(value)
    assert per_step == [sig.at(plan.start_time + k * plan.step_size) for k in range(plan.n_steps)]
    assert len(plan.events) == 4  # t = 0, 0.0104 (first grid point after 0.0101), 0.05, 0.07


def test_plan_lists_every_problem(pid):
    scen, system = pid
    cfg = replace(_cfg(scen, backend="core"), signals=(Signal("plant.nope", (0.0,), (1.0,)),))
    with pytest.raises(ConfigurationError) as e:
        build_plan(system, cfg, {"plant": {"mass": 1.0}, "ghost": {}})
    assert len(e.value.problems) == 3
    assert "no parameter 'mass'" in str(e.value) and "unknown component 'ghost'" in str(e.value)
    assert "signal plant.nope: 'nope' is not an input of 'plant'" in str(e.value)


@pytest.mark.parametrize("backend", ["fmu", "core"])
def test_both_backends_satisfy_the_component_protocol(pid, fmu_dir, backend):
    scen, system = pid
    plan = build_plan(system, _cfg(scen, fmu_dir, backend=backend), scen.parameters)
    c = make_component("plant", plan.components["plant"], backend, FmiLogger(False))
    assert not isinstance(c, Component)  # the exchange calls exist once bound
    c.instantiate()
    try:
        c.set_parameters(plan.parameters["plant"])
        c.initialize(plan.start_time, plan.stop_time)
        cur = (ctypes.c_double * len(plan.columns))()
        c.bind(plan.bindings["plant"], cur)
        assert isinstance(c, Component)
        c.get_outputs()
        b = plan.bindings["plant"]
        assert cur[b.offset + b.outputs.index("x")] == plan.parameters["plant"].get("x0", 0.0)
    finally:
        c.terminate()
        c.free()


def test_unknown_backend_is_named():
    with pytest.raises(ValueError, match="backend = 'gpu': allowed 'fmu' or 'core'"):
        make_component("plant", None, "gpu", None)


@pytest.mark.parametrize("window", [7, 250, 1000])
def test_streamed_windows_are_the_rows_kept_in_memory(pid, window):
    scen, system = pid
    whole = Master(system, _cfg(scen, backend="core"), scen.parameters).run()
    parts = []
    cfg = _cfg(scen, backend="core", window_steps=window,
               on_window=lambda first, rows: parts.append((first, rows.copy())))
    streamed = Master(system, cfg, scen.parameters).run()
    assert streamed.failure is None and streamed.steps == 250 and streamed.data.shape == (0, len(whole.columns))
    assert [first for first, _ in parts] == list(range(0, 251, window))  # 251 rows: the last at the stop time
    assert np.array_equal(np.concatenate([rows for _, rows in parts]), whole.data)


def test_recorder_refuses_a_window_without_a_sink():
    with pytest.raises(ValueError, match="window_steps = 5 and on_window go together"):
        Recorder((ctypes.c_double * 2)(), 10, window_steps=5)


def test_result_is_read_by_label(pid):
    scen, system = pid
    r = Master(system, _cfg(scen, backend="core"), scen.parameters).run()
    signals = r.signals()
    assert list(signals) == r.columns and "plant.x" in r and "plant.nope" not in r
    assert np.array_equal(signals["controller.u"], r["controller.u"])
    assert np.array_equal(r.time, np.arange(251) * scen.step_size)
    with pytest.raises(KeyError, match="no signal 'plant.nope'; recorded: "):
        r["plant.nope"]


@pytest.mark.parametrize("stop, step, path, needle", [
    (1.0, 0.0, "x.ssp", "step_size = 0.0 s: allowed a finite number > 0"),
    (1.0, float("nan"), "x.ssp", "step_size = nan s: allowed a finite number > 0"),
    (1.0, 0.3, "x.ssp", "stop_time = 1.0 s must be a positive multiple of step_size = 0.3 s"),
    (0.0001, 0.0004, "x.ssp", "must be a positive multiple"),
    (1.0, 0.0004, "missing.ssp", "missing.ssp' does not exist"),
])
def test_ssp_tool_runs_check_their_arguments_in_one_place(tmp_path, stop, step, path, needle):
    """libcosim's and ecos's runs take their time arguments and archive through export.run_arguments."""
    from orchestrate.export import run_arguments

    (tmp_path / "x.ssp").write_bytes(b"")
    with pytest.raises(ValueError) as err:
        run_arguments(tmp_path / path, stop, step)
    assert needle in str(err.value)
    assert run_arguments(tmp_path / "x.ssp", 1.0, 0.0004) == ((tmp_path / "x.ssp").resolve(), 2500)
