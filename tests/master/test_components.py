"""The three verbs of a step (set_inputs, do_step, get_outputs) of both backends, the routed inputs and the
checked FMI call they are built from, and the core backend without any FMU file."""
from __future__ import annotations

import ctypes
import math

import pytest
from fmpy.fmi1 import FMICallException

from orchestrate import scenario, ssp
from orchestrate.cosim import (Binding, ConfigurationError, CoreComponent, FmiLogger, FmuComponent, Master, RunConfig,
                               block_interface, build_plan, read_interface)
from orchestrate.cosim.components import checked, routed

H = 1.0 / 2500.0
#: a small plan around the plant: its command u is twice cur[0]; its x and v are cur[1:3]; cur[3] is another's
BINDING = Binding(inputs=("u",), outputs=("x", "v"), offset=1, routes=((0, 0, 2.0, 0.0),))


def test_routed_values_are_the_sources_with_their_conversions():
    cur = (ctypes.c_double * 4)(-0.0, 2.0, 3.0, 5.0)
    assert list(routed(((0, 3, 1.0, 0.0), (1, 0, 1.0, 0.0)), cur)()) == [5.0, -0.0]
    assert math.copysign(1.0, routed(((0, 0, 1.0, 0.0),), cur)()[0]) == -1.0  # one route, the value itself
    # a conversion only where one is declared: an unconverted -0.0 stays -0.0 next to a converted input
    values = routed(((1, 0, 1.0, 0.0), (0, 2, 2.0, -1.0)), cur)()
    assert values == [5.0, -0.0] and math.copysign(1.0, values[1]) == -1.0
    cur[2] = 4.0  # read as the row is when called
    assert routed(((1, 0, 1.0, 0.0), (0, 2, 2.0, -1.0)), cur)() == [7.0, -0.0]


@pytest.mark.parametrize("status", [0, 1])
def test_a_checked_call_passes_ok_and_warning(status):
    calls = []
    call = checked("plant", "fmi2DoStep", lambda *args: calls.append(args) or status, "instance")
    call(0.5, 0.1)
    assert calls == [("instance", 0.5, 0.1)]


@pytest.mark.parametrize("status, label", [(2, "discard"), (3, "error"), (4, "fatal")])
def test_a_checked_call_raises_on_a_failed_status_naming_component_call_and_status(status, label):
    call = checked("plant", "fmi2GetReal", lambda *args: status)
    with pytest.raises(FMICallException, match=f"fmi2GetReal failed with status {status} \\({label}\\)") as err:
        call()
    assert (err.value.component, err.value.function, err.value.status) == ("plant", "fmi2GetReal", status)


def test_a_binding_must_route_each_input_once():
    c = CoreComponent("plant", block_interface("Plant"))
    c.initialize(0.0, 1.0)
    with pytest.raises(ValueError, match="routes must give each of its 2 inputs once"):
        c.bind(Binding(inputs=("u", "u_dist"), outputs=("x",), offset=0, routes=((0, 0, 1.0, 0.0),)),
               (ctypes.c_double * 1)())


def _initialized(c):
    c.instantiate()
    c.set_parameters({"x0": 0.25})
    c.initialize(0.0, 1.0)
    return c


def _steps(c, cur, n: int = 5) -> list[list[float]]:
    """The exchange row after each of ``n`` steps of ``c``: set its inputs, step, get its outputs."""
    rows = []
    for k in range(n):
        c.set_inputs()
        c.do_step(k * H, H)
        c.get_outputs()
        rows.append(list(cur))
    return rows


def test_the_core_verbs_set_the_routed_inputs_step_and_get_the_outputs_into_the_row():
    c = _initialized(CoreComponent("plant", block_interface("Plant")))
    cur = (ctypes.c_double * 4)(1.5, 0.0, 0.0, -7.0)
    c.bind(BINDING, cur)
    c.get_outputs()
    assert list(cur) == [1.5, 0.25, 0.0, -7.0]  # x0, at rest; the other component's column untouched
    c.set_inputs()
    assert c.core.u == 3.0
    rows = _steps(c, cur)
    assert rows[-1] == [1.5, c.core.x, c.core.v, -7.0] and c.core.v > 0.0
    assert all(a[1:3] != b[1:3] for a, b in zip(rows, rows[1:]))  # the plant moves at every step


def test_the_fmu_verbs_are_the_core_verbs(fmu_dir):
    core = _initialized(CoreComponent("plant", block_interface("Plant")))
    fmu = _initialized(FmuComponent("plant", read_interface(fmu_dir / "Plant.fmu"), FmiLogger(False)))
    try:
        rows = {}
        for c in (core, fmu):
            cur = (ctypes.c_double * 4)(1.5, 0.0, 0.0, -7.0)
            c.bind(BINDING, cur)
            c.get_outputs()
            assert list(cur) == [1.5, 0.25, 0.0, -7.0]
            rows[c] = _steps(c, cur)
        assert fmu.slave.getReal([fmu.interface.variables["u"].valueReference]) == [3.0]
        assert rows[fmu] == rows[core]  # bit for bit
    finally:
        fmu.terminate()
        fmu.free()


def test_a_failed_fmi_status_raises_naming_the_call_and_the_component(fmu_dir):
    c = _initialized(FmuComponent("plant", read_interface(fmu_dir / "Plant.fmu"), FmiLogger(False)))
    try:
        cur = (ctypes.c_double * 4)(math.nan, 0.0, 0.0, 0.0)
        c.bind(BINDING, cur)
        c.set_inputs()  # taken; the step refuses it (fmi2Discard), its state unchanged
        with pytest.raises(FMICallException, match=r"fmi2DoStep failed with status 2 \(discard\)") as err:
            c.do_step(0.0, H)
        assert (err.value.component, err.value.function, err.value.status) == ("plant", "fmi2DoStep", 2)
        cur[0] = 1.5  # the same step again, with a finite input: as if the refused one had not been tried
        core = _initialized(CoreComponent("plant", block_interface("Plant")))
        core_cur = (ctypes.c_double * 4)(1.5, 0.0, 0.0, 0.0)
        core.bind(BINDING, core_cur)
        assert _steps(c, cur, 1) == _steps(core, core_cur, 1)
    finally:
        c.terminate()
        c.free()


def test_the_core_backend_runs_without_any_fmu_file(tmp_path):
    scen = scenario.load("ch2-p2p-pid")
    cfg = RunConfig(stop_time=0.01, step_size=scen.step_size, signals=scen.signals, fmu_dir=tmp_path / "none",
                    backend="core")
    plan = build_plan(scen.system(), cfg, scen.parameters)
    assert all(i.path is None for i in plan.components.values())
    assert Master(scen.system(), cfg, scen.parameters).run().failure is None


def test_the_core_backend_refuses_a_component_that_is_not_ours(tmp_path):
    path = tmp_path / "s.ssd"
    src = (scenario.SCENARIO_DIR / "systems" / "p2p_loop.ssd").read_text()
    path.write_text(src.replace('source="resources/Plant.fmu"', 'source="resources/Motor.fmu"'))
    with pytest.raises(ConfigurationError, match="component 'plant': backend 'core' needs one of this project's "
                                                 r"FMUs \(Plant.fmu, .*\), not 'resources/Motor.fmu'"):
        build_plan(ssp.read(path), RunConfig(stop_time=0.01, backend="core"), {})
