"""Every capability flag of our model descriptions, and the test that proves it.

| flag (CoSimulation) | value | proof |
|---|---|---|
| needsExecutionTool | false with the bundled runtime | ``test_fmu_contents.py::test_needs_execution_tool_says_whether_a_python_installation_is_needed`` (the flag follows the runtime), ``test_native_host.py::test_every_fmu_alone_without_any_python_equals_fmpy`` (each FMU runs in a C host with an empty environment in a root holding no Python) |
| canHandleVariableCommunicationStepSize | true, Estimator false | :func:`test_variable_step_sizes_are_accepted_and_handled`, :func:`test_the_estimator_refuses_a_changed_step`, :func:`test_the_estimator_holds_over_a_short_last_step`; a host forming t += h that cuts its last step: :func:`test_a_host_accumulating_time_and_cutting_its_last_step_runs_every_fmu_unchanged` |
| canBeInstantiatedOnlyOncePerProcess | false | :func:`test_two_instances_at_once_in_one_process` |
| canGetAndSetFMUstate, canSerializeFMUstate | true | :func:`test_state_saved_mid_instant_restores_in_another_instance`, and ``test_state_calls.py::test_state_restore_serialization_and_reset_rerun_bit_identically`` |
| canNotUseMemoryManagementFunctions | true | :func:`test_no_memory_callback_is_used` |
| canInterpolateInputs | false | :func:`test_unclaimed_functions_are_refused` (fmi2SetRealInputDerivatives) |
| maxOutputDerivativeOrder | 0 (absent) | the same (fmi2GetRealOutputDerivatives) |
| providesDirectionalDerivative | false (absent) | the same (fmi2GetDirectionalDerivative) |
| canRunAsynchronuously | false (absent) | :func:`test_variable_step_sizes_are_accepted_and_handled` (fmi2DoStep returns fmi2OK, never fmi2Pending) and the same (fmi2GetStatus is refused) |
"""
from __future__ import annotations

import ctypes

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE)

from fmus.registry import FMUS, core_class

pytestmark = pytest.mark.fmu

H = 0.0004

#: per FMU: parameters and the inputs it is driven with, for two different configurations
CONFIGS = {
    "Plant": [({"x0": 0.01}, {"u": 1.0}), ({"friction_model": "lugre"}, {"u": -2.0})],
    "Trajectory": [({"distance": 0.1}, {}), ({"distance": 0.3, "v_max": 0.5}, {})],
    "Controller": [({"law": "sdcarc"}, {"x_meas": 1e-4, "x_d": 2e-4}), ({"law": "pid"}, {"x_meas": -1e-4})],
    "Estimator": [({}, {"u": 1.0, "x_meas": 1e-4, "a_d": 1.0}), ({"method": "gradient"}, {"u": -1.0, "v_d": 0.1})],
    "Signal": [({"schedule": "0:1 0.002:2"}, {}), ({"schedule": "0:-1 0.001:3"}, {})],
}


def _md(fmu_dir, name):
    return read_model_description(str(fmu_dir / f"{name}.fmu"))


class Run:
    """One instance, configured and initialized; ``step()`` sets the configuration's inputs and steps."""

    def __init__(self, fmu_dir, name, params, inputs, instance="a", callbacks=None):
        path = str(fmu_dir / f"{name}.fmu")
        self.md = md = read_model_description(path)
        self.vr = {v.name: v for v in md.modelVariables}
        self.s = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), instanceName=instance,
                           modelIdentifier=md.coSimulation.modelIdentifier)
        self.s.instantiate(callbacks=callbacks)
        self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        for k, v in params.items():
            var = self.vr[k]
            if var.type == "String":
                self.s.setString([var.valueReference], [v])
            elif var.type == "Integer":
                self.s.setInteger([var.valueReference], [int(v)])
            else:
                self.s.setReal([var.valueReference], [float(v)])
        self.s.exitInitializationMode()
        self.inputs = inputs
        self.out_vrs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        self.t = 0.0

    def outputs(self):
        return self.s.getReal(self.out_vrs)

    def step(self, h=H, scale=1.0):
        for k, v in self.inputs.items():
            self.s.setReal([self.vr[k].valueReference], [v * scale])
        # fmpy raises for a status above fmi2Warning (fmi2Pending too); the status itself is returned here
        status = self.s.fmi2DoStep(self.s.component, self.t, h, 1)
        self.t += h
        return status

    def free(self):
        self.s.terminate()
        self.s.freeInstance()


def test_the_flags_are_the_ones_proven_here(fmu_dir):
    assert set(CONFIGS) == set(FMUS)
    for name in FMUS:
        cs = _md(fmu_dir, name).coSimulation
        got = {k: getattr(cs, k) for k in ("canHandleVariableCommunicationStepSize", "canInterpolateInputs",
                                            "canBeInstantiatedOnlyOncePerProcess", "canGetAndSetFMUstate",
                                            "canSerializeFMUstate", "canNotUseMemoryManagementFunctions",
                                            "providesDirectionalDerivative", "maxOutputDerivativeOrder",
                                            "canRunAsynchronuously")}
        assert got == {"canHandleVariableCommunicationStepSize": core_class(name).VARIABLE_STEP,
                       "canInterpolateInputs": False, "canBeInstantiatedOnlyOncePerProcess": False,
                       "canGetAndSetFMUstate": True, "canSerializeFMUstate": True,
                       "canNotUseMemoryManagementFunctions": True, "providesDirectionalDerivative": False,
                       "maxOutputDerivativeOrder": 0, "canRunAsynchronuously": False}, name
    assert not core_class("Estimator").VARIABLE_STEP


def _trace(run, n, interleave=None):
    out = []
    for _ in range(n):
        run.step()
        out.append(run.outputs())
        if interleave is not None:
            interleave()
    return out


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_two_instances_at_once_in_one_process(fmu_dir, name):
    """Two instances of one FMU live at once with different parameters and inputs, stepped in turn: each
    gives exactly what it gives alone."""
    (pa, ia), (pb, ib) = CONFIGS[name]
    n = 60
    alone = []
    for params, inputs in ((pa, ia), (pb, ib)):
        r = Run(fmu_dir, name, params, inputs)
        alone.append(_trace(r, n))
        r.free()
    a = Run(fmu_dir, name, pa, ia, "a")
    b = Run(fmu_dir, name, pb, ib, "b")
    together_b = []
    together_a = _trace(a, n, interleave=lambda: together_b.append((b.step(), b.outputs())[1]))
    a.free()
    b.free()
    assert together_a == alone[0] and together_b == alone[1]
    assert alone[0] != alone[1]


#: per FMU with variable steps: steps whose sizes change every step (they add up to 24 standard steps)
VARIABLE = [0.0002, 0.0006, 0.0004, 0.0001, 0.0007, 0.0004] * 4


@pytest.mark.parametrize("name", sorted(n for n in FMUS if core_class(n).VARIABLE_STEP))
def test_variable_step_sizes_are_accepted_and_handled(fmu_dir, name):
    """Every step of changing size returns fmi2OK (synchronously: never fmi2Pending), and the outputs at
    the common instants agree with a constant-step run (a time function exactly; the plant's RK4 to
    integration error; the controller's velocity is the difference over the interval that really passed)."""
    params, inputs = CONFIGS[name][0]
    if name == "Plant":  # fine sub-steps in both runs: what is left of the difference is not RK4's error
        params = {**params, "substeps": 200}
    fixed = Run(fmu_dir, name, params, inputs, "fixed")
    var = Run(fmu_dir, name, params, inputs, "variable")
    ref = {}
    for k in range(24):
        assert fixed.step() == 0
        ref[round(fixed.t, 9)] = fixed.outputs()
    got = {}
    x_prev = None
    for h in VARIABLE:
        if name == "Controller":  # a measurement moving at 0.1 m/s
            var.inputs = {"x_meas": 0.1 * var.t}
        assert var.step(h) == 0
        got[round(var.t, 9)] = var.outputs()
        if name == "Controller" and x_prev is not None:
            v_meas = var.outputs()[[n for n in var.vr if var.vr[n].causality == "output"].index("v_meas")]
            assert v_meas == pytest.approx(0.1, rel=1e-9), "backward difference over the interval that passed"
        x_prev = var.t
    common = sorted(set(ref) & set(got))
    assert len(common) >= 6
    outs = [v.name for v in fixed.md.modelVariables if v.causality == "output"]
    for t in common:
        if name == "Controller":
            continue  # other inputs, checked above
        for o, a, b in zip(outs, ref[t], got[t]):
            assert b == pytest.approx(a, rel=1e-9, abs=1e-12), (name, t, o)
    fixed.free()
    var.free()


def test_the_estimator_refuses_a_changed_step(fmu_dir):
    params, inputs = CONFIGS["Estimator"][0]
    r = Run(fmu_dir, "Estimator", params, inputs)
    r.step()
    before = r.outputs()
    with pytest.raises(FMICallException):  # fmi2Discard: its filters were discretized for the first step
        r.s.doStep(r.t, 2 * H)
    assert r.outputs() == before
    r.free()


def _accumulating_host(stop, h):
    """The (communication point, step) pairs of a host that forms t += h and cuts its last step to land on
    ``stop`` (OMSimulator's fixed-step master: the step is the difference of its two time points)."""
    t = 0.0
    while t < stop:
        t_next = min(t + h, stop)
        yield t, t_next - t
        t = t_next


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_a_host_accumulating_time_and_cutting_its_last_step_runs_every_fmu_unchanged(fmu_dir, name):
    """Over 1 s of 0.4 ms steps such a host ends 4.5e-14 s short of the stop time and asks for that step
    last: every step returns fmi2OK, and every output after every step is bit for bit what a host forming
    t0 + k h gets (the FMU's own clock; the last step ends where the FMU already is)."""
    params, inputs = CONFIGS[name][0]
    steps = list(_accumulating_host(1.0, H))
    assert len(steps) == 2501 and 0.0 < steps[-1][1] < 1e-12  # the cut last step is there
    host = Run(fmu_dir, name, params, inputs, "host")
    ref = Run(fmu_dir, name, params, inputs, "ref")
    got, want = [], []
    for k, (t, h) in enumerate(steps):
        for key, v in inputs.items():
            host.s.setReal([host.vr[key].valueReference], [v])
        assert host.s.fmi2DoStep(host.s.component, t, h, 1) == 0, (name, k, t, h)
        got.append(host.outputs())
    for k in range(2500):
        for key, v in inputs.items():
            ref.s.setReal([ref.vr[key].valueReference], [v])
        assert ref.s.fmi2DoStep(ref.s.component, k * H, H, 1) == 0
        want.append(ref.outputs())
    assert got[:2500] == want
    assert got[2500] == want[-1]
    host.free()
    ref.free()


def test_the_estimator_holds_over_a_short_last_step(fmu_dir):
    """canHandleVariableCommunicationStepSize = false: a step shorter than its own is taken as the last one
    (a host cutting its last step to its stop time, which OMSimulator does not tell the FMU): the outputs
    hold over it; any step after it is refused, of either size, and a longer step is refused at once
    (:func:`test_the_estimator_refuses_a_changed_step`)."""
    params, inputs = CONFIGS["Estimator"][0]
    for after in (H, H / 2, H / 4):
        r = Run(fmu_dir, "Estimator", params, inputs)
        for _ in range(10):
            assert r.step() == 0
        before = r.outputs()
        assert r.step(H / 2) == 0
        assert r.outputs() == before
        with pytest.raises(FMICallException):
            r.s.doStep(r.t, after)
        assert r.outputs() == before
        r.free()


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_state_saved_mid_instant_restores_in_another_instance(fmu_dir, name):
    """A state saved after inputs were set at an instant (and read), serialized and restored into a fresh
    instance, continues bit for bit as the original does."""
    params, inputs = CONFIGS[name][0]
    a = Run(fmu_dir, name, params, inputs, "a")
    for _ in range(5):
        a.step()
    for k, v in inputs.items():
        a.s.setReal([a.vr[k].valueReference], [v * 1.5])
    states = []
    for read_first in (False, True):
        if read_first:
            a.outputs()
        st = a.s.getFMUstate()
        states.append(a.s.serializeFMUstate(st))
        a.s.freeFMUstate(st)
    t_saved = a.t
    cont = [a.outputs()] + _trace(a, 5)
    for data in states:
        b = Run(fmu_dir, name, params, inputs, "b")
        st = b.s.deSerializeFMUstate(data)
        b.s.setFMUstate(st)
        b.s.freeFMUstate(st)
        b.t = t_saved
        assert [b.outputs()] + _trace(b, 5) == cont
        b.free()
    a.free()


def test_no_memory_callback_is_used(fmu_dir):
    """canNotUseMemoryManagementFunctions: a whole run (states included) calls neither allocateMemory nor
    freeMemory; with both NULL it runs alike."""
    calls = []

    def alloc(n, size):
        calls.append("allocateMemory")
        return None

    def free(ptr):
        calls.append("freeMemory")

    def make(with_functions):
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(lambda *a: None)
        if with_functions:
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(alloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        else:
            cb.allocateMemory = ctypes.cast(None, fmi2CallbackAllocateMemoryTYPE)
            cb.freeMemory = ctypes.cast(None, fmi2CallbackFreeMemoryTYPE)
        return cb

    for name in sorted(CONFIGS):
        params, inputs = CONFIGS[name][0]
        traces = []
        for with_functions in (True, False):
            cb = make(with_functions)
            r = Run(fmu_dir, name, params, inputs, callbacks=cb)
            trace = _trace(r, 10)
            st = r.s.getFMUstate()
            r.s.deSerializeFMUstate(r.s.serializeFMUstate(st))
            r.s.freeFMUstate(st)
            traces.append(trace)
            r.free()
        assert traces[0] == traces[1], name
    assert calls == []


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_unclaimed_functions_are_refused(fmu_dir, name):
    """What the flags do not claim is refused with an error status, never half done."""
    params, inputs = CONFIGS[name][0]
    r = Run(fmu_dir, name, params, inputs)
    vr = r.out_vrs[:1]
    for call in (lambda: r.s.setRealInputDerivatives(vr, [1], [0.0]),
                 lambda: r.s.getRealOutputDerivatives(vr, [1]),
                 lambda: r.s.getDirectionalDerivative(vr, vr, [1.0]),
                 lambda: r.s.getStatus(0)):
        with pytest.raises(FMICallException):
            call()
    assert r.step() == 0
    r.free()
