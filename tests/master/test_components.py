"""The backends' shared parts: routed inputs, the checked FMI call, the core backend without any FMU file."""
from __future__ import annotations

import ctypes
import math

import pytest
from fmpy.fmi1 import FMICallException

from orchestrate import scenario, ssp
from orchestrate.cosim import Binding, ConfigurationError, CoreComponent, Master, RunConfig, block_interface, \
    build_plan
from orchestrate.cosim.components import checked, routed


def test_routed_values_are_the_sources_with_their_conversions():
    cur = (ctypes.c_double * 4)(-0.0, 2.0, 3.0, 5.0)
    assert list(routed(((0, 3, 1.0, 0.0), (1, 0, 1.0, 0.0)), cur)()) == [5.0, -0.0]
    assert math.copysign(1.0, routed(((0, 0, 1.0, 0.0),), cur)()[0]) == -1.0  # one route, the value itself
    # a conversion only where one is declared: an unconverted -0.0 stays -0.0 next to a converted input
    values = routed(((1, 0, 1.0, 0.0), (0, 2, 2.0, -1.0)), cur)()
    assert values == [5.0, -0.0] and math.copysign(1.0, values[1]) == -1.0
    cur[2] = 4.0  # read as the row is when called
    assert values != routed(((1, 0, 1.0, 0.0), (0, 2, 2.0, -1.0)), cur)()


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


def test_the_core_verbs_set_step_and_get(tmp_path):
    c = CoreComponent("plant", block_interface("Plant"))
    c.set_parameters({"x0": 0.25})
    c.initialize(0.0, 1.0)
    cur = (ctypes.c_double * 3)(1.5, 0.0, 0.0)  # the command, then the plant's x and v
    c.bind(Binding(inputs=("u",), outputs=("x", "v"), offset=1, routes=((0, 0, 2.0, 0.0),)), cur)
    c.set_inputs()
    assert c.core.u == 3.0
    c.get_outputs()
    assert list(cur) == [1.5, 0.25, 0.0]
    c.do_step(0.0, 0.01)
    c.get_outputs()
    assert cur[1] == c.core.x and cur[2] == c.core.v > 0.0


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
