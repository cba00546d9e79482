"""The FMU adapter (``fmus.fmi.slave``) as a host tool sees it: bad parameters and inputs refused with
their names and allowed ranges, call sequences refused by one table, the FMU's own clock, the cached
get/set requests, and clean process exits after refusals.

Every FMU of ``fmus.registry.FMUS`` is covered. The FMI calls run in a separate host process
(the ``fmi_host`` fixture, ``fmi_host.Host``): a crash of the host fails the test instead of killing pytest.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy import read_model_description

from fmus.registry import FMUS
from helpers import DISCARD, ERROR, FATAL, H, OK, messages

pytestmark = pytest.mark.fmu
HOST = Path(__file__).resolve().parents[1].joinpath("fmi_host.py")


def variables(fmu_dir, name):
    return {v.name: v for v in read_model_description(str(fmu_dir / f"{name}.fmu")).modelVariables}


# -- bad parameters and inputs ------------------------------------------------------------------

def bad_parameter_cases(vs):
    """(name, value, fragment of the allowed range) for every kind of bad value the FMU declares."""
    cases = []
    reals = [v for v in vs.values() if v.causality == "parameter" and v.type == "Real"]
    if reals:
        cases.append((reals[0].name, math.nan, "a finite number"))
        cases.append((reals[-1].name, math.inf, "a finite number"))
    bounded = [v for v in reals if v.max is not None]
    if bounded:
        v = bounded[0]
        cases.append((v.name, float(v.max) * 10 + 1, "a finite number in"))
    lower = [v for v in reals if v.min is not None]
    if lower:
        v = lower[-1]
        cases.append((v.name, float(v.min) - 1.0, "a finite number in"))
    strings = [v for v in vs.values() if v.causality == "parameter" and v.type == "String"]
    if strings and "schedule" not in vs:
        cases.append((strings[0].name, "no-such-choice", "one of"))
    if "schedule" in vs:  # the Signal FMU's only parameter: a free-form string with a grammar
        cases.append(("schedule", "3 then 1", "'time:value ...' pairs"))
    assert cases, "no bad-parameter case for this FMU"
    return cases


@pytest.mark.parametrize("name", list(FMUS))
def test_bad_parameter_is_refused_at_initialization_with_its_name(fmi_host, fmu_dir, name):
    for pname, value, allowed in bad_parameter_cases(variables(fmu_dir, name)):
        r = fmi_host.run(name, [["set", pname, value], ["init"], ["step", 0.0, H], ["gc"], ["reset"], ["init"],
                            ["step", 0.0, H]])
        assert [x["status"] for x in r] == [OK, FATAL, DISCARD, OK, OK, OK, OK], (pname, value)
        refusal = messages(r[1], ERROR)
        assert len(refusal) == 1 and f"parameter '{pname}' = {value!r}" in refusal[0] \
            and f"is invalid: allowed {allowed}" in refusal[0], refusal
        assert any("Fatal py exception" in m for m in messages(r[1], FATAL))  # pythonfmu's own line follows
        assert "not initialized" in messages(r[2], ERROR)[0]


def test_inconsistent_parameters_are_refused_naming_one(fmi_host):
    # LuGre bristle deflection beyond its bound alpha0 + alpha1 (spec §1.6)
    r = fmi_host.run("Plant", [["set", "friction_model", "lugre"], ["set", "z0", 1e-3], ["init"]])
    assert r[-1]["status"] == FATAL
    assert "parameter 'z0' = 0.001 is invalid: allowed |z0| <= alpha0 + alpha1" in messages(r[-1], ERROR)[0]


@pytest.mark.parametrize("name", [n for n in FMUS if n not in ("Trajectory", "Signal")])  # no inputs
def test_nonfinite_input_is_refused_and_leaves_the_state_alone(fmi_host, fmu_dir, name):
    vs = variables(fmu_dir, name)
    inp = next(v.name for v in vs.values() if v.causality == "input")
    outs = [v.name for v in vs.values() if v.causality == "output"]
    good = fmi_host.run(name, [["init"], ["drive", 0.0, H, 5, 1], ["drive", 5 * H, H, 5, 1]])
    bad = fmi_host.run(name, [["init"], ["drive", 0.0, H, 5, 1], ["set", inp, math.nan], ["step", 5 * H, H],
                          ["set", inp, -math.inf], ["step", 5 * H, H], ["drive", 5 * H, H, 5, 1]]
                   + [["get", o] for o in outs])
    assert [x["status"] for x in bad[:7]] == [OK, OK, OK, DISCARD, OK, DISCARD, OK]
    assert f"input '{inp}' = nan is not finite (state unchanged)" in messages(bad[3], ERROR)[0]
    assert f"input '{inp}' = -inf is not finite" in messages(bad[5], ERROR)[0]
    assert bad[6]["value"] == good[2]["value"]  # bit-identical: the refused steps changed nothing


def test_tunable_parameter_is_checked_and_applied_during_the_run():
    # no FMU has a tunable parameter yet: the adapter path, in-process, on a plant whose d0 is tunable
    import dataclasses

    from fmus.fmi.slave import BlockSlave
    from fmus.common.contract import ParameterError
    from fmus.plant.model import LinearMotor

    class TunableMotor(LinearMotor):
        PARAMS = tuple(dataclasses.replace(p, tunable=True) if p.name == "d0" else p for p in LinearMotor.PARAMS)

    class Slave(BlockSlave):
        CORE = TunableMotor

    s = Slave(instance_name="t")
    vr = {v.name: v.value_reference for v in s.vars.values()}
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    s.set_real([vr["d0"]], [2.5])
    assert s.core.cfg.d0 == 2.5 and s.get_real([vr["d0"]]) == [2.5]
    with pytest.raises(ParameterError, match=r"parameter 'd0' = 1e\+300 is invalid"):
        s.set_real([vr["d0"]], [1e300])
    with pytest.raises(ParameterError, match="parameter 'm' = 1.0 is invalid: allowed no change"):
        s.set_real([vr["m"]], [1.0])
    assert s.core.cfg.d0 == 2.5 and s.core.cfg.m == LinearMotor.param("m").default  # old values kept
    assert "t: parameter 'd0' = 1e+300 is invalid: allowed a finite number in [-100000, 100000] N" in \
        [m.msg for m in s.log_queue]
    assert s.do_step(0.0, H)


# -- call sequences ------------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(FMUS))
def test_call_sequence_errors_are_named_and_never_crash_the_host(fmi_host, fmu_dir, name):
    vs = variables(fmu_dir, name)
    fixed = next((v for v in vs.values() if v.causality == "parameter" and v.type == "Real"
                  and v.variability == "fixed"),
                 next(v for v in vs.values() if v.causality == "parameter" and v.variability == "fixed"))
    fixed_value = 1.0 if fixed.type == "Real" else "0:1"
    out = next(v.name for v in vs.values() if v.causality == "output")
    settable = next((v for v in vs.values() if v.causality == "input"), fixed)
    settable_value = 0.0 if settable.type == "Real" else "0:2"
    n_vars = len(vs)
    seq = [
        ["step", 0.0, H],                       # 0 before initialization
        ["exit"],                               # 1 exit without enter
        ["setup", 0.0], ["enter"], ["enter"],   # 4 enter twice
        ["exit"],                               # 5 ok
        ["exit"],                               # 6 exit twice
        ["step", 0.0, -H],                      # 7 negative step
        ["step", 0.0, 0.0],                     # 8 zero step
        ["step", 0.0, math.nan],                # 9 NaN step
        ["step", 0.5, H],                       # 10 not the expected communication point
        ["step", 0.0, H],                       # 11 ok
        ["step", 0.0, H],                       # 12 repeated point
        ["step", H * (1 + 1e-12), H],           # 13 ok: rounding of t0 + k h is tolerated
        ["set", fixed.name, fixed_value],       # 14 fixed parameter after initialization
        ["setvr", "Real", n_vars + 100, 1.0],   # 15 unknown value reference
        ["set", out, 1.0],                      # 16 output
        ["getvr", "Boolean", vs[out].valueReference],  # 17 wrong type
        ["gc"],                                 # 18 the host's garbage collector after 8 exceptions
        ["terminate"],                          # 19
        ["get", out],                           # 20 allowed after terminate (FMI 2.0)
        ["set", settable.name, settable_value],  # 21 set after terminate
        ["step", 2 * H, H],                     # 22 step after terminate
        ["gc"], ["reset"], ["init"], ["step", 0.0, H], ["terminate"],
    ]
    r = fmi_host.run(name, seq)
    status = [x["status"] for x in r]
    want = {0: DISCARD, 1: FATAL, 4: FATAL, 5: OK, 6: FATAL, 7: DISCARD, 8: DISCARD, 9: DISCARD, 10: DISCARD,
            11: OK, 12: DISCARD, 13: OK, 14: FATAL, 15: FATAL, 16: FATAL, 17: FATAL, 19: OK, 20: OK, 21: FATAL,
            22: DISCARD, 24: OK, 25: OK, 26: OK, 27: OK}
    assert {i: status[i] for i in want} == want, status
    needles = {
        0: "the instance is not initialized",
        1: "fmi2ExitInitializationMode is not allowed in state 'instantiated'",
        4: "fmi2EnterInitializationMode is not allowed in state 'initialization mode'",
        6: "fmi2ExitInitializationMode is not allowed in state 'stepping'",
        7: f"communicationStepSize = {-H!r} s: allowed a finite number > 0",
        8: "communicationStepSize = 0.0 s",
        9: "communicationStepSize = nan s",
        10: "doStep at t = 0.5 s refused: the expected communication point is t = 0.0 s",
        12: f"the expected communication point is t = {H!r} s",
        14: f"parameter '{fixed.name}' = {fixed_value!r} is invalid: allowed no change after initialization",
        15: f"no variable with value reference {n_vars + 100}",
        16: f"variable '{out}' is an output and cannot be set",
        17: f"variable '{out}' (value reference {vs[out].valueReference}) is not of type Boolean",
        21: f"fmi2Set{settable.type} is not allowed in state 'terminated'",
        22: "the instance is terminated",
    }
    for i, needle in needles.items():
        errs = messages(r[i], ERROR)
        assert errs and needle in errs[0], (i, r[i]["call"], errs)


def test_messages_need_logging_on_or_set_debug_logging(fmi_host):
    quiet = fmi_host.run("Plant", [["set", "m", -1.0], ["init"]], logging=False)
    assert quiet[1]["status"] == FATAL and quiet[1]["log"] == []
    switched = fmi_host.run("Plant", [["debuglog", 1], ["set", "m", -1.0], ["init"]], logging=False)
    assert switched[2]["status"] == FATAL
    assert "parameter 'm' = -1.0 is invalid" in messages(switched[2], ERROR)[0]


def test_step_exception_fails_the_instance_until_restored(fmi_host):
    # a 1e6 s step needs more RK4 sub-steps than the plant accepts: the core raises, the host gets Discard
    r = fmi_host.run("Plant", [["init"], ["getstate", "s"], ["step", 0.0, 1e6], ["step", 1e6, H], ["setstate", "s"],
                           ["step", 0.0, H]])
    assert [x["status"] for x in r] == [OK, OK, DISCARD, DISCARD, OK, OK]
    assert "failed" in messages(r[2], ERROR)[0] and "sub-steps" in messages(r[2], ERROR)[0]
    assert "the instance failed earlier" in messages(r[3], ERROR)[0]


def test_the_fmu_keeps_its_own_clock_whatever_time_the_host_forms(fmi_host):
    """Hosts form the communication point three ways: t0 + k h (our master), t += h (ecos) and integer
    nanoseconds converted at both ends of each step (libcosim). The FMU steps on its own t0 + n h, so all
    three give the same bits; before, the trajectory's x_d differed in its last bits from step 8 on, and over
    2 s of ch2-p2p-sdcarc that became one encoder count (1.6e-6 m of plant.x) from t = 1.2656 s."""
    n = 1500
    exact = [(k * H, H) for k in range(n)]
    acc, t = [], 0.0
    for _ in range(n):
        acc.append((t, H))
        t += H
    ns = [(k * 400_000 / 1e9, (k + 1) * 400_000 / 1e9 - k * 400_000 / 1e9) for k in range(n)]
    assert any(a != e for a, e in zip(acc, exact)) and any(s != e for s, e in zip(ns, exact))

    def trace(points):
        calls = [["init"]]
        for t, h in points:
            calls += [["step", t, h], ["get", "x_d"], ["get", "v_d"], ["get", "a_d"]]
        r = fmi_host.run("Trajectory", calls)
        assert all(x["status"] == OK for x in r), next(x for x in r if x["status"] != OK)
        return [x["value"] for x in r if x["call"][0] == "get"]

    reference = trace(exact)
    assert any(v != 0.0 for v in reference)
    assert trace(acc) == reference
    assert trace(ns) == reference


def test_a_new_step_size_restarts_the_count_and_a_real_gap_is_refused(fmi_host):
    h2 = 2 * H
    r = fmi_host.run("Trajectory", [["init"]] + [["step", k * H, H] for k in range(10)] + [
        ["step", 10 * H, h2], ["step", 10 * H + h2, h2],      # 11, 12: a new step size from t = 10 H
        ["step", 10 * H + 2 * h2 + 0.005 * h2, h2],             # 13: 0.5 % of a step off: rounding, accepted
        ["step", 10 * H + 3 * h2 + 0.02 * h2, h2],              # 14: 2 % off: a gap, refused
        ["step", 10 * H + 3 * h2, h2]])                         # 15: the expected point
    assert [x["status"] for x in r] == [OK] * 14 + [DISCARD, OK]
    assert f"the expected communication point is t = {10 * H + 3 * h2!r} s" in messages(r[14], ERROR)[0]


def test_call_sequence_rules_are_one_table():
    from fmus.fmi.phases import RULES, Phase, refusal, step_refusal

    assert refusal("fmi2SetReal", Phase.TERMINATED) == (
        "fmi2SetReal is not allowed in state 'terminated'; after fmi2Terminate only fmi2Get*, fmi2Reset "
        "and fmi2FreeInstance are")
    assert all(refusal(call, p) is None for call in RULES if call.startswith("fmi2Get") for p in Phase)
    assert [p for p in Phase if refusal("fmi2EnterInitializationMode", p) is None] == [Phase.INSTANTIATED]
    assert [p for p in Phase if refusal("fmi2SetupExperiment", p) is None] == [Phase.INSTANTIATED,
                                                                              Phase.INIT_MODE]
    assert step_refusal(Phase.STEPPING, "") is None
    assert step_refusal(Phase.FAILED, "step from t = 0.0 s failed: ValueError: x") == (
        "the instance failed earlier (step from t = 0.0 s failed: ValueError: x); restore a state with "
        "fmi2SetFMUstate or call fmi2Reset")


def test_noise_seed_makes_runs_repeatable_and_distinct(fmi_host):
    def trace(seed):
        r = fmi_host.run("Plant", [["set", "noise_std", 1e-6], ["set", "force_noise_std", 0.5],
                               ["set", "noise_seed", seed], ["init"], ["drive", 0.0, H, 50, 0]])
        return r[-1]["value"]

    assert trace(1) == trace(1)
    assert trace(1) != trace(2)



@pytest.mark.parametrize("name", list(FMUS))
def test_a_step_that_does_not_advance_time_is_refused(fmi_host, name):
    # 1e300 + 4e-4 == 1e300: accepted, the step would leave time where it is
    r = fmi_host.run(name, [["setup", 1e300], ["enter"], ["exit"], ["step", 1e300, H], ["step", 1e300, H]])
    assert [x["status"] for x in r] == [OK, OK, OK, DISCARD, DISCARD]
    msg = messages(r[3], ERROR)[0]
    assert ("doStep at t = 1e+300 s refused: currentCommunicationPoint = 1e+300 s plus communicationStepSize = "
            "0.0004 s is 1e+300 s again") in msg and "allowed a step that advances time" in msg



def test_port_requests_are_cached_and_a_nonfinite_input_still_refuses_the_step():
    """The adapter's cached get/set requests behave like pythonfmu's: any mix of ports, in any order, any
    number of distinct requests; a NaN arriving through the cached path makes the next doStep a Discard."""
    import itertools

    from fmubuild.build import slave_class

    s = slave_class("Controller")(instance_name="c")
    vr = {v.name: v.value_reference for v in s.vars.values()}
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    ins = [p.name for p in s.CORE.INPUTS]
    outs = [p.name for p in s.CORE.OUTPUTS]
    for k, names in enumerate(itertools.islice(itertools.permutations(ins, 3), 100)):  # > the cache size
        s.set_real([vr[n] for n in names], [1e-6 * (k + i) for i in range(3)])
        assert [getattr(s.core, n) for n in names] == [1e-6 * (k + i) for i in range(3)]
    assert s.do_step(0.0, H)
    got = s.get_real([vr[n] for n in reversed(outs)])
    assert got == [getattr(s.core, n) for n in reversed(outs)]
    assert s.get_real([vr["m"], vr["u"]]) == [s.core.cfg.m, s.core.u]  # parameter + port: generic path
    s.set_real([vr["x_meas"]], [math.nan])
    assert not s.do_step(H, H)  # Discard, state unchanged
    assert any("input 'x_meas' = nan is not finite" in m.msg for m in s.log_queue)
    s.set_real([vr["x_meas"]], [0.0])
    assert s.do_step(H, H)



# -- process exit after refusals ----------------------------------------------------------------------
# pythonfmu 0.7.0 over-releases the slave, its class and its log queue after every refused call, keeps
# every logged message text, and destroys its static PyState twice when its library goes away; the
# launcher compensates for each. A fault there corrupts the heap at interpreter exit or leaks memory per
# refusal, which these tests see.

def _refusal_run(fmu_dir, name: str, n: int, instances: int) -> dict:
    p = subprocess.run([sys.executable, str(HOST), str(fmu_dir), "--refusals", name, str(n), str(instances)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, (name, p.returncode, p.stderr[-2000:])
    marks = json.loads(p.stdout.strip().splitlines()[-1])
    assert marks["refused"] == n * instances and marks["messages"] == {"error": n * instances,
                                                                        "fatal": n * instances}, marks
    assert marks["alive_after_free"] == 0, marks  # fmi2FreeInstance frees an instance that refused calls
    return marks


@pytest.mark.parametrize("name", [n for n in FMUS if n != "Signal"])  # Signal: no fixed Real parameter
def test_processes_exit_cleanly_after_refused_calls(fmu_dir, name):
    for _ in range(4 if name == "Plant" else 1):
        _refusal_run(fmu_dir, name, 3, 2)


@pytest.mark.slow
def test_many_refusals_keep_memory_flat_and_exit_cleanly(fmu_dir):
    for _ in range(5):
        marks = _refusal_run(fmu_dir, "Plant", 100_000, 1)
        print(marks)
        assert marks["growth_mb"] < 3.0, marks  # a leak of 190 B per refusal would be 19 MB
