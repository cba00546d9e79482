"""What a host reads from our FMUs at one instant.

* Initialization Mode: fmi2GetReal of any output, after any parameter or input set there, gives the
  output's value at t0 from the current parameters and inputs: what a get right after
  fmi2ExitInitializationMode gives, and what the core backend starts from.
* Direct feedthrough: the controller's outputs (declared dependent on its inputs) follow a set at once,
  without advancing the state; outputs declared independent of the inputs do not move on a set.
* Our master (Gauss–Seidel) and a plain fmpy script doing set inputs -> get outputs -> doStep per
  component in dependency order, with every input set twice per instant, give bit-identical traces.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)

from fmus.registry import FMUS, core_class
from orchestrate import scenario
from orchestrate.api import simulate
from orchestrate.cosim.plan import build_plan

pytestmark = pytest.mark.fmu

H = 0.0004


class Instance:
    """One FMU instance through fmpy, variables by name."""

    def __init__(self, path, name="x"):
        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(str(path)), instanceName=name,
                           modelIdentifier=self.md.coSimulation.modelIdentifier)
        self.messages = []
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(lambda env, inst, status, cat, msg: self.messages.append(msg.decode()))
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.callbacks = cb  # kept alive as long as the instance
        self.s.instantiate(callbacks=cb, loggingOn=True)
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]

    def set(self, **values):
        for k, v in values.items():
            var = self.vars[k]
            if var.type == "String":
                self.s.setString([var.valueReference], [str(v)])
            elif var.type == "Boolean":
                self.s.setBoolean([var.valueReference], [bool(v)])
            elif var.type in ("Integer", "Enumeration"):
                self.s.setInteger([var.valueReference], [int(v)])
            else:
                self.s.setReal([var.valueReference], [float(v)])

    def get(self, *names):
        names = names or tuple(self.outputs)
        return dict(zip(names, self.s.getReal([self.vars[n].valueReference for n in names])))

    def enter(self, t0=0.0):
        self.s.setupExperiment(startTime=t0)
        self.s.enterInitializationMode()

    def free(self):
        self.s.terminate()
        self.s.freeInstance()


@pytest.fixture
def fmu(fmu_dir):
    made = []

    def make(name, instance="x"):
        made.append(Instance(fmu_dir / f"{name}.fmu", instance))
        return made[-1]

    yield make
    for i in made:
        i.free()


def _core_outputs(name, params, inputs, t0=0.0):
    core = core_class(name)(**params)
    for k, v in inputs.items():
        setattr(core, k, v)
    core.initialize(t0)
    core.outputs()
    return {p.name: getattr(core, p.name) for p in core.OUTPUTS}


#: per FMU: parameters and inputs set in Initialization Mode (besides the defaults)
INIT_CASES = {
    "Plant": ({"x0": 0.01}, {"u": 2.0}),
    "Trajectory": ({"distance": 0.2}, {}),
    "Controller": ({"law": "sdcarc"}, {"x_meas": 0.01, "x_d": 0.002, "v_d": 0.1}),
    "Estimator": ({"m_0": 5.0, "m_l": 3.2}, {"u": 1.0, "x_meas": 0.01}),
    "Signal": ({"schedule": "0:1.5 0.1:2"}, {}),
}


def test_every_fmu_has_an_init_case():
    assert set(INIT_CASES) == set(FMUS)


@pytest.mark.parametrize("name", sorted(INIT_CASES))
def test_init_mode_outputs_are_the_values_at_t0(fmu, name):
    params, inputs = INIT_CASES[name]
    f = fmu(name)
    f.enter(t0=0.5)
    defaults = f.get()
    assert defaults == {**_core_outputs(name, {}, {}, 0.5)}, "before any set: the defaults' values at t0"
    f.set(**params, **inputs)
    during = f.get()
    again = f.get()
    f.s.exitInitializationMode()
    after = f.get()
    core = _core_outputs(name, params, inputs, 0.5)
    assert during == again == after == core
    assert all(math.isfinite(v) for v in during.values())


def test_init_mode_values_follow_the_parameters_and_inputs_set(fmu):
    plant = fmu("Plant")
    plant.enter()
    plant.set(x0=0.01)
    got = plant.get("x_meas", "x", "a")
    assert got["x_meas"] == got["x"] == 0.01
    assert got["a"] == pytest.approx(-1.536 / 3.34, rel=1e-12)  # d0/m: no command has acted yet
    plant.set(x0=0.02)
    assert plant.get("x")["x"] == 0.02, "a later set is seen by the next get"

    est = fmu("Estimator")
    est.enter()
    assert est.get("m_hat", "m_star") == {"m_hat": 7.8, "m_star": 12.4}

    ctl = fmu("Controller")
    ctl.enter()
    assert ctl.get("m_used")["m_used"] == 3.34
    ctl.set(law="sarc_um", m_hat=3.5)
    assert ctl.get("m_used")["m_used"] == 3.5, "sarc_um's mass in use follows the m_hat input at t0"


def test_a_refused_parameter_is_named_by_the_get_in_init_mode(fmu):
    f = fmu("Plant")
    f.enter()
    f.set(m=-1.0)
    assert f.get("m") == {"m": -1.0}, "reading a parameter back computes no output"
    with pytest.raises(Exception, match="fmi2GetReal"):
        f.get("x")
    assert any("parameter 'm' = -1.0 is invalid: allowed a finite number in (0, 10000] kg" in m for m in f.messages)


def _declares_feedthrough(inst) -> set[str]:
    return {u.variable.name for u in inst.md.outputs if u.dependencies}


def test_controller_outputs_follow_a_set_without_advancing_the_state(fmu):
    a, b = fmu("Controller", "a"), fmu("Controller", "b")
    for f in (a, b):
        f.enter()
        f.set(law="sdcarc")
        f.s.exitInitializationMode()
    assert _declares_feedthrough(a) == set(a.outputs)
    sample = {"x_meas": 0.001, "x_d": 0.0012, "v_d": 0.05, "a_d": 1.0}
    # a: set, get, set something else, get, set back, get (twice): the first sample's outputs again
    a.set(**sample)
    first = a.get()
    a.set(x_meas=0.002)
    other = a.get()
    assert other["u"] != first["u"] and other["z1"] == pytest.approx(0.002 - 0.0012, abs=1e-18)
    a.set(**sample)
    assert a.get() == first and a.get() == first
    # b: only the sample, straight to doStep
    b.set(**sample)
    for f in (a, b):
        f.s.doStep(0.0, H)
    assert a.get() == b.get() == first, "after doStep (no set yet) the outputs are the step's: held over it"
    # the next sample shows the same state in both
    nxt = {"x_meas": 0.0011, "x_d": 0.0013, "v_d": 0.06, "a_d": 1.1}
    for f in (a, b):
        f.set(**nxt)
    ga, gb = a.get(), b.get()
    assert ga == gb and ga["v_meas"] == pytest.approx((0.0011 - 0.001) / H, rel=1e-12)
    for f in (a, b):
        f.s.doStep(H, H)
        f.set(**sample)
    assert a.get() == b.get()


@pytest.mark.parametrize("name", ["Plant", "Trajectory", "Estimator"])
def test_outputs_declared_independent_of_the_inputs_do_not_move_on_a_set(fmu, name):
    f = fmu(name)
    f.enter()
    f.s.exitInitializationMode()
    assert not _declares_feedthrough(f)
    before = f.get()
    f.set(**{n: 0.3 for n in f.inputs})
    assert f.get() == before


# -- our master against set -> get -> doStep ----------------------------------------------------------
def _set_get_step(prep, fmu_dir, n):
    """The loop as a Simulink-like host drives it, through fmpy alone.

    At each t_k, outputs first: every component in dependency order (those whose outputs depend on no
    input, then the feed-through ones, each after the components it reads) gets its inputs set from the
    current outputs and its outputs read; then every component's inputs are set again from the final
    values and it steps. The feed-through components' second set repeats the first (same values); the
    plant's brings the command of t_k.
    """
    plan = build_plan(prep.system, prep.run_config(), prep.parameters)
    inst, ft = {}, set()
    for name, iface in plan.components.items():
        f = inst[name] = Instance(iface.path, name)
        f.enter(plan.start_time)
        f.set(**plan.parameters[name])
        if _declares_feedthrough(f):
            ft.add(name)
    conns = [(k.start_element, k.start_connector, k.end_element, k.end_connector, k.factor, k.offset)
             for k in prep.system.connections]
    order = [n for n in inst if n not in ft]
    todo = [n for n in inst if n in ft]
    while todo:  # each feed-through component after the feed-through components it reads
        ready = [n for n in todo if not any(e == n and s in todo and s != n for s, _, e, _, _, _ in conns)]
        assert ready, "algebraic loop"
        order += ready
        todo = [n for n in todo if n not in ready]
    values = {}

    def set_inputs(name):
        for s, sc, e, ec, fac, off in conns:
            if e == name:
                inst[name].set(**{ec: values[f"{s}.{sc}"] * fac + off})

    for f in inst.values():
        f.s.exitInitializationMode()
    for name, f in inst.items():
        values.update({f"{name}.{k}": v for k, v in f.get().items()})
    rows = []
    for k in range(n):
        t = plan.start_time + k * H
        for name in order:
            set_inputs(name)
            values.update({f"{name}.{o}": v for o, v in inst[name].get().items()})
        rows.append(dict(values))
        for name in order:
            set_inputs(name)
            inst[name].s.doStep(t, H)
    for f in inst.values():
        f.free()
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ch2-p2p-sdcarc", "ch3-p2p-mass-a"])
def test_master_equals_set_get_dostep_host(fmu_dir, name):
    scen = scenario.load(name)
    stop = 1.2  # ch3: the batch m* arrives at 1.0 s (N = 2500) and the gains switch
    n = round(stop / H)
    ours = simulate(scen, stop_time=stop, fmu_dir=fmu_dir, record_all=True, plot=False)
    assert ours.ok and not scen.signals
    prep = scenario.prepare(scen, scenario.RunOptions(stop_time=stop, fmu_dir=fmu_dir))
    rows = _set_get_step(prep, fmu_dir, n)
    cols = [c for c in ours.columns if c in rows[0]]
    assert len(cols) == len(ours.columns) > 20
    theirs = np.array([[r[c] for c in cols] for r in rows])
    mine = np.column_stack([ours[c][:n] for c in cols])
    differ = [c for i, c in enumerate(cols) if not np.array_equal(mine[:, i], theirs[:, i])]
    assert not differ, f"columns that differ: {differ}"
    if name.startswith("ch3"):
        assert ours["controller.stage"][n - 1] == 2.0


@pytest.mark.parametrize("name", sorted(FMUS))
def test_initial_unknowns_list_what_initialization_uses(fmu_dir, name):
    """Each output at t0 depends on every parameter, and on every input only where the block is feed-through;
    written out (an absent ``dependencies`` means every known, inputs included: an initialization loop
    through every state block for a tool that orders initialization by them)."""
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    params = {v.name for v in md.modelVariables if v.causality == "parameter"}
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    want = params | (inputs if core_class(name).FEEDTHROUGH else set())
    unknowns = md.initialUnknowns
    assert {u.variable.name for u in unknowns} == {v.name for v in md.modelVariables if v.causality == "output"}
    for u in unknowns:
        assert {d.name for d in u.dependencies} == want, (name, u.variable.name)
    assert core_class("Plant").FEEDTHROUGH is False and core_class("Controller").FEEDTHROUGH is True
