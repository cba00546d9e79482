"""What a host tool sees for bad parameters, bad inputs and bad call sequences; FMU state and resets.

Every FMU of ``fmus.registry.FMUS`` is covered. The FMI calls run in a separate host process
(``fmi_host.Host``): a crash of the host fails the test instead of killing pytest.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import random
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from fmpy import read_model_description

from fmi_host import Host
from fmus.fmi import fmustate as state
from fmus.registry import FMUS
from orchestrate import cosim as master_mod
from orchestrate import scenario, ssp
from orchestrate.api import SimulationError, simulate
from orchestrate.cosim import ConfigurationError, Master, RunConfig

pytestmark = pytest.mark.fmu
HOST = Path(__file__).resolve().parents[1].joinpath("fmi_host.py")
H = 0.0004
OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4
#: parameters that exercise more of the internal state (random generators, extra state variables)
RICH = {
    "Plant": {"friction_model": "lugre", "noise_std": 2e-6, "force_noise_std": 0.3, "noise_seed": 7},
    "Signal": {"schedule": "0:0.5 0.0008:1.5 0.002:-2"},
    "Controller": {"law": "sdcarc"},
    "Estimator": {"method": "diarc"},
    "Trajectory": {"profile": "steplike"},
}


@pytest.fixture(scope="module")
def host(fmu_dir):
    h = Host(fmu_dir)
    yield h
    h.close()


def variables(fmu_dir, name):
    return {v.name: v for v in read_model_description(str(fmu_dir / f"{name}.fmu")).modelVariables}


def messages(result, status=None):
    return [m[2] for m in result["log"] if status is None or m[0] == status]


def rich_calls(name):
    return [["set", k, v] for k, v in RICH.get(name, {}).items()]


# -- 1. bad parameters and inputs ------------------------------------------------------------------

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
def test_bad_parameter_is_refused_at_initialization_with_its_name(host, fmu_dir, name):
    for pname, value, allowed in bad_parameter_cases(variables(fmu_dir, name)):
        r = host.run(name, [["set", pname, value], ["init"], ["step", 0.0, H], ["gc"], ["reset"], ["init"],
                            ["step", 0.0, H]])
        assert [x["status"] for x in r] == [OK, FATAL, DISCARD, OK, OK, OK, OK], (pname, value)
        refusal = messages(r[1], ERROR)
        assert len(refusal) == 1 and f"parameter '{pname}' = {value!r}" in refusal[0] \
            and f"is invalid: allowed {allowed}" in refusal[0], refusal
        assert any("Fatal py exception" in m for m in messages(r[1], FATAL))  # pythonfmu's own line follows
        assert "not initialized" in messages(r[2], ERROR)[0]


def test_inconsistent_parameters_are_refused_naming_one(host):
    # LuGre bristle deflection beyond its bound alpha0 + alpha1 (spec §1.6)
    r = host.run("Plant", [["set", "friction_model", "lugre"], ["set", "z0", 1e-3], ["init"]])
    assert r[-1]["status"] == FATAL
    assert "parameter 'z0' = 0.001 is invalid: allowed |z0| <= alpha0 + alpha1" in messages(r[-1], ERROR)[0]


@pytest.mark.parametrize("name", [n for n in FMUS if n not in ("Trajectory", "Signal")])  # no inputs
def test_nonfinite_input_is_refused_and_leaves_the_state_alone(host, fmu_dir, name):
    vs = variables(fmu_dir, name)
    inp = next(v.name for v in vs.values() if v.causality == "input")
    outs = [v.name for v in vs.values() if v.causality == "output"]
    good = host.run(name, [["init"], ["drive", 0.0, H, 5, 1], ["drive", 5 * H, H, 5, 1]])
    bad = host.run(name, [["init"], ["drive", 0.0, H, 5, 1], ["set", inp, math.nan], ["step", 5 * H, H],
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


# -- 2. call sequences ------------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(FMUS))
def test_call_sequence_errors_are_named_and_never_crash_the_host(host, fmu_dir, name):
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
    r = host.run(name, seq)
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


def test_messages_need_logging_on_or_set_debug_logging(host):
    quiet = host.run("Plant", [["set", "m", -1.0], ["init"]], logging=False)
    assert quiet[1]["status"] == FATAL and quiet[1]["log"] == []
    switched = host.run("Plant", [["debuglog", 1], ["set", "m", -1.0], ["init"]], logging=False)
    assert switched[2]["status"] == FATAL
    assert "parameter 'm' = -1.0 is invalid" in messages(switched[2], ERROR)[0]


def test_step_exception_fails_the_instance_until_restored(host):
    # a 1e6 s step needs more RK4 sub-steps than the plant accepts: the core raises, the host gets Discard
    r = host.run("Plant", [["init"], ["getstate", "s"], ["step", 0.0, 1e6], ["step", 1e6, H], ["setstate", "s"],
                           ["step", 0.0, H]])
    assert [x["status"] for x in r] == [OK, OK, DISCARD, DISCARD, OK, OK]
    assert "failed" in messages(r[2], ERROR)[0] and "sub-steps" in messages(r[2], ERROR)[0]
    assert "the instance failed earlier" in messages(r[3], ERROR)[0]


def test_the_fmu_keeps_its_own_clock_whatever_time_the_host_forms(host):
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
        r = host.run("Trajectory", calls)
        assert all(x["status"] == OK for x in r), next(x for x in r if x["status"] != OK)
        return [x["value"] for x in r if x["call"][0] == "get"]

    reference = trace(exact)
    assert any(v != 0.0 for v in reference)
    assert trace(acc) == reference
    assert trace(ns) == reference


def test_a_new_step_size_restarts_the_count_and_a_real_gap_is_refused(host):
    h2 = 2 * H
    r = host.run("Trajectory", [["init"]] + [["step", k * H, H] for k in range(10)] + [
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


# -- 3. state -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(FMUS))
def test_state_restore_serialization_and_reset_rerun_bit_identically(host, name):
    n1, n2 = 40, 60
    r = host.run(name, rich_calls(name) + [
        ["init"], ["drive", 0.0, H, n1, 3], ["getstate", "s1"], ["serialize", "s1"],
        ["drive", n1 * H, H, n2, 3],                      # -> A
        ["setstate", "s1"], ["drive", n1 * H, H, n2, 3],  # -> B
        ["setstate", "s1"], ["drive", n1 * H, H, n2, 3],  # -> B again: a state can be restored twice
        ["freestate", "s1"],
        ["reset"], ["init"], ["drive", 0.0, H, 5, 9],     # another instance history, defaults
        ["deserialize", "d", "s1.bytes"], ["setstate", "d"], ["drive", n1 * H, H, n2, 3],  # -> C
        ["reset"]] + rich_calls(name) + [["init"], ["drive", 0.0, H, n1 + n2, 3]],          # -> full rerun
    )
    assert all(x["status"] == OK for x in r), [(x["call"][:2], x["status"], x["log"]) for x in r if x["status"]]
    drives = [x["value"] for x in r if x["call"][0] == "drive"]
    first, a, b, b2, _, c, rerun = drives
    assert a == b == b2 == c
    assert rerun == first + a
    assert any(v != 0.0 for row in a for v in row)  # the trace is not trivially constant


def test_noise_seed_makes_runs_repeatable_and_distinct(host):
    def trace(seed):
        r = host.run("Plant", [["set", "noise_std", 1e-6], ["set", "force_noise_std", 0.5],
                               ["set", "noise_seed", seed], ["init"], ["drive", 0.0, H, 50, 0]])
        return r[-1]["value"]

    assert trace(1) == trace(1)
    assert trace(1) != trace(2)


def test_damaged_or_foreign_state_is_refused_by_deserialize(host):
    r = host.run("Trajectory", [["init"], ["getstate", "s"], ["serialize", "s"],
                                ["deserialize", "bad", "00ff"], ["gc"], ["deserialize", "cut", "53415243"],
                                ["step", 0.0, H]])
    assert [x["status"] for x in r] == [OK, OK, OK, ERROR, OK, ERROR, OK]
    assert "fmi2DeSerializeFMUstate: the 2 bytes are not a serialized state of FMU 'Trajectory' (bad header)" \
        in messages(r[3], ERROR)[0]


def _sealed(body: bytes) -> bytes:
    return body + hashlib.sha256(body).digest()


def _header(model: str, core: str, count: int) -> bytes:
    def text(s):
        return struct.pack("<H", len(s)) + s.encode()
    return state.MAGIC + struct.pack("<H", state.FORMAT_VERSION) + text(model) + text(core) + struct.pack("<I", count)


def legacy_exploit(model: str, marker: Path) -> bytes:
    """A blob of format 1's header, then a pickle whose STACK_GLOBAL names a module of
    the package and the dotted ``os.system``, called with a shell command that creates ``marker``."""
    cmd = f"touch {marker}".encode()
    body = (b"\x80\x04" + b"\x8c\x0bfmus.native" + b"\x8c\x09os.system" + b"\x93"
            + b"\x8c" + bytes([len(cmd)]) + cmd + b"\x85" + b"R" + b".")
    return b"SARC-FMU-STATE/1\n" + model.encode() + b"\n" + body


def hostile_states(name: str, blob: bytes, foreign: bytes, marker: Path) -> list[tuple[str, bytes, str]]:
    """(case, bytes, fragment of the refusal) for every kind of crafted state, from a valid ``blob``."""
    core = FMUS[name].core_class().__name__
    fields = state.decode(blob, name, core)
    some_real = next(k for k, v in fields.items() if k.startswith("core.") and type(v) is float)
    pos = len(blob) // 2
    flipped = blob[:pos] + bytes([blob[pos] ^ 0x10]) + blob[pos + 1:]
    head = _header(name, core, 1)
    rng = random.Random(15)

    def edited(changes):
        out = {k: v for k, v in {**fields, **changes}.items() if v is not _DROP}
        return state.encode(name, core, out)

    return [
        ("old pickle exploit", legacy_exploit(name, marker), "format 1 (a pickle), which this FMU no longer reads"),
        ("bare pickle", pickle.dumps({"t_next": 0.0}), "(bad header)"),
        ("random bytes", rng.randbytes(len(blob)), "(bad header)"),
        ("random bytes after the magic", state.MAGIC + rng.randbytes(len(blob)), "SHA-256 checksum mismatch"),
        ("a flipped bit", flipped, "SHA-256 checksum mismatch"),
        ("truncated", blob[:-1], "SHA-256 checksum mismatch"),
        ("half of it", blob[:len(blob) // 2], "SHA-256 checksum mismatch"),
        ("t_next = NaN", edited({"fmu.t_next": math.nan}), "field 'fmu.t_next' = nan s: allowed a finite number"),
        ("t_next a string", edited({"fmu.t_next": "0.1"}), "field 'fmu.t_next' = '0.1' (str): allowed a float64"),
        ("a core value a string", edited({some_real: "abc"}),
         f"field '{some_real[5:]}': str 'abc': allowed a float64"),
        ("an unknown phase", edited({"fmu.phase": "stepping; rm -rf /"}), "field 'fmu.phase' = "),
        ("a name of a callable", edited({"core.__class__": "os.system"}), "field '__class__': not a field"),
        ("a field missing", edited({some_real: _DROP}), f"field '{some_real[5:]}': missing"),
        ("4294967295 fields", _sealed(_header(name, core, 2**32 - 1)), "more than the limit of 4096"),
        ("a 65535 x 65535 array", _sealed(head + b"\x06\x00core.x" + b"\x06\x02" + struct.pack("<2I", 65535, 65535)),
         "has 4294836225 items, more than the limit of 65536"),
        ("a 4 GiB string", _sealed(head + b"\x0b\x00fmu.failure" + b"\x04" + struct.pack("<I", 2**32 - 1)),
         "declares 4294967295 bytes, more than the limit"),
        ("another format version", _sealed(state.MAGIC + struct.pack("<H", 1) + blob[len(state.MAGIC) + 2:-32]),
         "format version 1"),
        ("another model's state", foreign, f"not {name!r}"),
    ]


_DROP = object()


@pytest.mark.parametrize("name", list(FMUS))
def test_crafted_states_are_refused_and_change_nothing(host, name, tmp_path):
    """Every crafted state is refused with its reason, and the instance then steps exactly as one that
    never saw them: bytes that are no state of this FMU (header, size, checksum, encoding) by
    fmi2DeSerializeFMUstate, well-formed ones with a bad value by fmi2SetFMUstate (all or nothing)."""
    n1, n2 = 30, 40
    other = "Trajectory" if name != "Trajectory" else "Plant"
    take = [["init"], ["drive", 0.0, H, n1, 3], ["getstate", "s"], ["serialize", "s"], ["hex", "s.bytes"]]
    blob = bytes.fromhex(host.run(name, rich_calls(name) + take)[-1]["value"])
    foreign = bytes.fromhex(host.run(other, take)[-1]["value"])
    marker = tmp_path / "exploited"
    cases = hostile_states(name, blob, foreign, marker)
    core = FMUS[name].core_class().__name__

    def well_formed(data):  # what the FMU's fmi2DeSerializeFMUstate accepts
        try:
            state.decode(data, name, core)
        except state.StateRefused:
            return False
        return True

    early = [not well_formed(data) for _, data, _ in cases]
    assert sum(early) >= 10 and not all(early)  # both kinds of refusal are exercised
    attempts = [call for i, (_, data, _) in enumerate(cases)
                for call in [["deserialize", f"v{i}", data.hex()]] + ([] if early[i] else [["setstate", f"v{i}"]])]
    r = host.run(name, rich_calls(name) + [["init"], ["drive", 0.0, H, n1, 3]] + attempts
                 + [["drive", n1 * H, H, n2, 3]])
    clean = host.run(name, rich_calls(name) + [["init"], ["drive", 0.0, H, n1, 3], ["drive", n1 * H, H, n2, 3]])
    deser = iter(x for x in r if x["call"][0] == "deserialize")
    sets = iter(x for x in r if x["call"][0] == "setstate")
    for (case, _, needle), at_deserialize in zip(cases, early):
        x = next(deser)
        if at_deserialize:
            assert x["status"] == ERROR, case
            errs, where = messages(x, ERROR), "fmi2DeSerializeFMUstate: "
        else:
            assert x["status"] == OK, case
            x = next(sets)
            assert x["status"] == FATAL, case
            errs, where = messages(x, ERROR), "fmi2SetFMUstate: "
        assert errs and where in errs[0] and needle in errs[0], (case, errs)
    assert r[-1]["status"] == OK and r[-1]["value"] == clean[-1]["value"]
    assert not marker.exists()


@pytest.mark.parametrize("name", list(FMUS))
def test_a_step_that_does_not_advance_time_is_refused(host, name):
    # 1e300 + 4e-4 == 1e300: accepted, the step would leave time where it is
    r = host.run(name, [["setup", 1e300], ["enter"], ["exit"], ["step", 1e300, H], ["step", 1e300, H]])
    assert [x["status"] for x in r] == [OK, OK, OK, DISCARD, DISCARD]
    msg = messages(r[3], ERROR)[0]
    assert ("doStep at t = 1e+300 s refused: currentCommunicationPoint = 1e+300 s plus communicationStepSize = "
            "0.0004 s is 1e+300 s again") in msg and "allowed a step that advances time" in msg


# -- 4. master faults ----------------------------------------------------------------------------------

def test_fatal_mid_run_writes_partial_results_and_failure(fmu_dir, tmp_path, monkeypatch):
    from fmpy.fmi1 import FMICallException

    bind = master_mod.FmuComponent.bind

    def failing_bind(self, *args, **kwargs):
        bind(self, *args, **kwargs)
        if self.name == "controller":
            do_step = self.do_step

            def step_then_fail(t, h):
                if t >= 0.02 - 1e-12:
                    raise FMICallException("fmi2DoStep", 4)
                return do_step(t, h)
            self.do_step = step_then_fail

    monkeypatch.setattr(master_mod.FmuComponent, "bind", failing_bind)
    with pytest.raises(SimulationError) as err:
        simulate("ch2-p2p-pid", stop_time=0.1, fmu_dir=fmu_dir, out=tmp_path, plot=False)
    assert not err.value.result.ok and err.value.component == "controller"
    f = json.loads((tmp_path / "failure.json").read_text())
    assert f["component"] == "controller" and f["call"] == "fmi2DoStep"
    assert f["time_s"] == pytest.approx(0.02)
    assert any("initialized Controller" in m for m in f["last_log_messages"])
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 1 + 50


def test_every_configuration_problem_is_listed_before_anything_runs(fmu_dir, tmp_path):
    src = (scenario.SCENARIO_DIR / "systems" / "p2p_loop.ssd").read_text()
    bad = (src.replace('source="resources/Plant.fmu"', 'source="resources/Missing.fmu"')
              .replace('<ssd:Connector name="v_d" kind="output"><ssc:Real unit="m/s"/>',
                       '<ssd:Connector name="v_d" kind="input"><ssc:Integer/>')
              .replace('endConnector="a_d"', 'endConnector="a_dd"', 1))
    path = tmp_path / "bad.ssd"
    path.write_text(bad)
    system = ssp.read(path)
    cfg = RunConfig(stop_time=0.1, fmu_dir=fmu_dir)
    params = {"controller": {"Kf": "abc", "law": 3}, "trajectory": {"dwell": True}}
    with pytest.raises(ConfigurationError) as e:
        Master(system, cfg, params).run()
    text = str(e.value)
    for needle in ("component 'plant': FMU 'resources/Missing.fmu' not found",
                   "connector 'v_d' is declared input in the .ssd but is an output of Trajectory",
                   "connector 'v_d' is declared Integer in the .ssd but is of type Real",
                   "has no variable 'a_dd'",
                   "parameter 'Kf' = 'abc' is not a Real value",
                   "parameter 'law' = 3 is not a String value",
                   "parameter 'dwell' = True is not a Real value"):
        assert needle in text, text
    assert len(e.value.problems) >= 7


def test_malformed_ssd_is_one_message(tmp_path):
    path = tmp_path / "broken.ssd"
    path.write_text("<ssd:SystemStructureDescription")
    with pytest.raises(ssp.SSPError, match="not well-formed XML"):
        ssp.read(path)
    src = (scenario.SCENARIO_DIR / "systems" / "p2p_loop.ssd").read_text()
    path.write_text(src.replace('kind="output"', 'kind="sideways"', 2))
    with pytest.raises(ssp.SSPError) as e:
        ssp.read(path)
    assert len(e.value.problems) == 2 and all("sideways" in p for p in e.value.problems)


def test_unit_mismatch_is_a_configuration_error(fmu_dir):
    with pytest.raises(ConfigurationError, match=r"unit mismatch, m/s into m"):
        simulate(scenario.load("ch2-p2p-pid").connect("plant.v", "controller.x_meas"), stop_time=0.1,
                 fmu_dir=fmu_dir)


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


# -- 5. process exit after refusals ----------------------------------------------------------------
# pythonfmu 0.7.0 over-releases the slave, its class and its log queue after every refused call, keeps
# every logged message text, and destroys its static PyState twice when its library goes away.
# Uncompensated, or compensated by a Python list, this corrupted the heap at interpreter exit (a few
# refusals then exit crashed 6 processes in 8) and memory grew by ~190 B per refusal.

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
        assert marks["growth_mb"] < 3.0, marks  # it was ~18 MB per 10^5 refusals


# -- the launcher's fmi2Instantiate arguments and string values ----

#: extraction folders that a URI must encode (RFC 3986 reserved or not ASCII) or that pythonfmu's own
#: parsing of the location misread; the last is not UTF-8 (the OS allows any byte but '/' and NUL)
AWKWARD_FOLDERS = ["Plant (1)", "ü", "模型", "a%b", "a#b", "a?b", "a;b", "a+b", "a'b", "a[b]", "a&b", "sp ace",
                   "a%20b", b"x\xffy"]


def _unzipped(fmu_dir, name, folder):
    """FMU ``name`` extracted into ``folder`` (bytes or str); its model description."""
    import zipfile

    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
        z.extractall(os.fsdecode(folder))
    return read_model_description(str(fmu_dir / f"{name}.fmu"))


def _no_signal(p):
    assert p.returncode >= 0, f"killed by signal {-p.returncode}: {p.stderr[-2000:]}"
    return p


def _run_args_host(args_host, binary, *args, env=None):
    return _no_signal(subprocess.run([str(args_host), binary, *args], capture_output=True, text=True, timeout=120,
                                     env=env if env is not None else {}))


#: fmpy in a fresh process: fmi2Instantiate called with the arguments of argv (JSON; null for NULL), then
#: the calls listed, through fmpy's ctypes prototypes (``s.dll``: its wrappers raise on a non-OK status);
#: prints one JSON line: whether there was an instance, the statuses, the log lines
_FMPY_CALLS = r"""
import ctypes, json, pathlib, sys
from fmpy import read_model_description
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2String)
from fmpy.logging import addLoggerProxy
folder, fmu, spec = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
md = read_model_description(fmu)
log = []
def logger(env, inst, status, category, message):
    log.append([int(status), category.decode() if category else "", message.decode("utf-8", "replace")])
cb = fmi2CallbackFunctions()
cb.logger = fmi2CallbackLoggerTYPE(logger)
cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
addLoggerProxy(ctypes.byref(cb))
s = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier)
enc = lambda v: None if v is None else v.encode("utf-8", "surrogateescape")
a = {"name": "inst", "type": 1, "guid": md.guid, "uri": pathlib.Path(folder, "resources").as_uri(),
     **spec.get("instantiate", {})}
c = s.dll.fmi2Instantiate(enc(a["name"]), a["type"], enc(a["guid"]), enc(a["uri"]), ctypes.byref(cb), 0, 0)
out = {"instance": bool(c), "statuses": [], "log": log}
if c:
    for call in spec.get("calls", []):
        if call[0] == "setstring":
            vr = (ctypes.c_uint * 1)(call[1])
            value = (fmi2String * 1)(None if call[2] is None else bytes.fromhex(call[2]))
            out["statuses"].append(s.dll.fmi2SetString(c, vr, 1, value))
        elif call[0] == "getstring":
            vr, value = (ctypes.c_uint * 1)(call[1]), (fmi2String * 1)()
            out["statuses"].append(s.dll.fmi2GetString(c, vr, 1, value))
            out["string"] = value[0].decode()
        elif call[0] == "steps":  # steps N OUT_VR IN_VR IN_VALUE, as native/host.c runs them
            s.dll.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0)
            s.dll.fmi2EnterInitializationMode(c)
            s.dll.fmi2SetReal(c, (ctypes.c_uint * 1)(call[3]), 1, (ctypes.c_double * 1)(call[4]))
            s.dll.fmi2ExitInitializationMode(c)
            vr, value = (ctypes.c_uint * 1)(call[2]), (ctypes.c_double * 1)()
            for k in range(call[1]):
                out["statuses"].append(s.dll.fmi2DoStep(c, k * 0.0004, 0.0004, 1))
            s.dll.fmi2GetReal(c, vr, 1, value)
            out["real"] = value[0]
    s.dll.fmi2FreeInstance(c)
print(json.dumps(out))
"""


def _run_fmpy(folder, fmu, spec):
    """``_FMPY_CALLS`` in a fresh process; its JSON answer."""
    p = _no_signal(subprocess.run([sys.executable, "-c", _FMPY_CALLS, os.fsdecode(folder), str(fmu), json.dumps(spec)],
                                  capture_output=True, text=True, timeout=120))
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.splitlines()[-1])


def _plant_x_after(host, fmu_dir, folder, steps=25):
    """Plant's x after ``steps`` steps at 1 V, run from ``folder`` by fmpy and by the C host ``host``
    (``native/host.c``) given the URI as fmpy and libcosim write it (percent-encoded), as some hosts write
    it (unencoded), and a plain path: the four values."""
    from urllib.parse import quote

    md = _unzipped(fmu_dir, "Plant", folder)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    via_fmpy = _run_fmpy(folder, fmu_dir / "Plant.fmu",
                         {"calls": [["steps", steps, vr["x"], vr["u"], 1.0]]})
    assert via_fmpy["instance"] and set(via_fmpy["statuses"]) == {OK}, via_fmpy
    resources = os.fsencode(folder) + b"/resources"
    encoded = "file://" + quote(resources, safe="/")
    native = []
    for uri in (encoded.encode(), b"file://" + resources, resources):  # the last: a plain path, not a URI
        p = _no_signal(subprocess.run([str(host), repr(H), str(steps), "fmu", "Plant",
                                       os.fsencode(folder) + b"/binaries/linux64/Plant.so", uri, md.guid,
                                       "set", "Plant", str(vr["u"]), "1.0", "step", "Plant", "print",
                                       "out", "Plant", str(vr["x"])], capture_output=True, timeout=120, env={}))
        assert p.returncode == 0, p.stderr.decode("utf-8", "replace")[-2000:]
        native.append(float(p.stdout.split()[-1]))
    return [via_fmpy["real"], *native]


@pytest.fixture(scope="module")
def cosim_host(tmp_path_factory):
    """``native/host.c``, the fixed-step C host of tests/launcher/test_native_host.py."""
    from fmubuild.launcher import SOURCE

    exe = tmp_path_factory.mktemp("cosim_host") / "host"
    subprocess.run(["gcc", "-O1", "-Wall", "-Werror", f"-I{SOURCE.parent / 'fmi2'}", "-o", str(exe),
                    str(Path(__file__).resolve().parents[1].joinpath("native") / "host.c"), "-ldl"], check=True)
    return exe


@pytest.mark.parametrize("folder", AWKWARD_FOLDERS, ids=lambda f: os.fsdecode(f))
def test_an_fmu_runs_from_any_folder_the_os_allows(fmu_dir, tmp_path, cosim_host, folder):
    plain = _plant_x_after(cosim_host, fmu_dir, tmp_path / "plain")
    assert plain[0] > 0 and plain == [plain[0]] * 4  # fmpy and the C host agree bit for bit
    assert _plant_x_after(cosim_host, fmu_dir, os.fsencode(tmp_path) + b"/" + os.fsencode(folder)) == plain
    assert not list(Path("/tmp").glob("sarc_fmu_*")), "the private link is removed with its instance"


def test_a_run_from_a_downloaded_copy_under_a_non_ascii_tmpdir(fmu_dir, tmp_path):
    """The issue's cases together: ``Plant (1).fmu`` given to ``--replace``, extracted under a TMPDIR
    with ``ü`` and spaces."""
    import shutil

    scratch = tmp_path / "tmp ü (1)"
    scratch.mkdir()
    shutil.copy2(fmu_dir / "Plant.fmu", tmp_path / "Plant (1).fmu")
    p = _no_signal(subprocess.run([sys.executable, "-m", "orchestrate.cli", "run", "ch2-p2p-pid", "--stop-time",
                                   "0.02", "--backend", "fmu", "--replace", f"plant={tmp_path / 'Plant (1).fmu'}",
                                   "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=300,
                                  env={**os.environ, "TMPDIR": str(scratch), "SARC_FMU_DIR": str(fmu_dir)}))
    assert p.returncode == 0, p.stderr[-2000:]
    assert len((tmp_path / "o" / "results.csv").read_text().splitlines()) == 1 + 50 + 1


#: (case, fmi2Instantiate arguments changed from the valid ones, fragment of the one fatal line)
BAD_INSTANTIATE = [
    ("nonexistent folder", {"uri": "file:///nonexistent"}, "names the folder /nonexistent, which does not exist"),
    ("http location", {"uri": "http://example.com/Plant/resources"},
     "has the scheme 'http': only a local file: URI"),
    ("relative path", {"uri": "resources"}, "is a relative path, not a URI"),
    ("relative file URI", {"uri": "file:resources"}, "holds no absolute path"),
    ("remote host", {"uri": "file://server/tmp/resources"}, "names the host 'server': only local files"),
    ("not a resources folder", {"uri": "file:///tmp"}, "has no slavemodule.txt"),
    ("nonexistent plain path", {"uri": "/nonexistent"},
     "'/nonexistent' (a plain path, taken as written) does not exist"),
    ("bad percent-encoding", {"uri": "file:///tmp/a%zz"}, "cannot be decoded (RFC 3986"),
    ("NULL location", {"uri": None}, "fmuResourceLocation is NULL"),
    ("NULL instanceName", {"name": None}, "instanceName is NULL or empty"),
    ("empty instanceName", {"name": ""}, "instanceName is NULL or empty"),
    ("wrong GUID", {"guid": "{00000000-0000-0000-0000-000000000000}"},
     "fmuGUID '{00000000-0000-0000-0000-000000000000}' does not match this FMU's GUID"),
    ("NULL GUID", {"guid": None}, "fmuGUID is NULL and does not match this FMU's GUID"),
    ("Model Exchange", {"type": 0}, "fmuType = 0 (fmi2ModelExchange) is not provided: this FMU implements "
                                    "Co-Simulation only"),
]


@pytest.mark.parametrize("case,changed,fragment", BAD_INSTANTIATE, ids=[c[0] for c in BAD_INSTANTIATE])
def test_bad_instantiate_arguments_give_null_and_one_fatal_line(fmu_dir, tmp_path, args_host, case, changed,
                                                                fragment):
    md = _unzipped(fmu_dir, "Plant", tmp_path / "Plant")
    via_fmpy = _run_fmpy(tmp_path / "Plant", fmu_dir / "Plant.fmu", {"instantiate": changed})
    assert not via_fmpy["instance"] and len(via_fmpy["log"]) == 1, via_fmpy
    status, category, message = via_fmpy["log"][0]
    assert (status, category) == (FATAL, "logStatusFatal") and fragment in message, message
    a = {"name": "inst", "type": 1, "guid": md.guid, "uri": (tmp_path / "Plant" / "resources").as_uri(), **changed}
    args = ["@null" if a[k] is None else str(a[k]) for k in ("name", "type", "guid", "uri")]
    args[1] = "me" if a["type"] == 0 else "cs"
    binary = str(tmp_path / "Plant" / "binaries" / "linux64" / "Plant.so")
    for callbacks in ("logger", "nologger", "null"):  # a host without a logger: the line goes to stderr
        p = _run_args_host(args_host, binary, *args, callbacks)
        assert p.returncode == 0 and p.stdout.splitlines() == ["instance NULL", "end"], p.stderr
        lines = p.stderr.splitlines()
        assert len(lines) == 1 and "logStatusFatal" in lines[0] and fragment in lines[0], p.stderr


def test_set_string_refuses_null_and_invalid_utf8_naming_the_value_reference(fmu_dir, tmp_path, args_host):
    md = _unzipped(fmu_dir, "Signal", tmp_path / "Signal")
    (schedule,) = [v for v in md.modelVariables if v.type == "String"]
    vr, start = schedule.valueReference, schedule.start
    null = f"fmi2SetString: the value of value reference {vr} (element 0) is a NULL char*"
    invalid = f"fmi2SetString: the value of value reference {vr} (element 0) is not valid UTF-8 (byte 0xFF at offset 1)"
    for value, fragment in ((None, null), ("30ff3a31", invalid), ("c0af", invalid.replace("0xFF at offset 1",
                                                                                          "0xC0 at offset 0"))):
        via_fmpy = _run_fmpy(tmp_path / "Signal", fmu_dir / "Signal.fmu",
                             {"calls": [["setstring", vr, value], ["getstring", vr]]})
        assert via_fmpy["statuses"] == [ERROR, OK] and via_fmpy["string"] == start  # nothing applied
        assert [m[:2] for m in via_fmpy["log"]] == [[ERROR, "logStatusError"]] and fragment in via_fmpy["log"][0][2]
        p = _run_args_host(args_host, str(tmp_path / "Signal" / "binaries" / "linux64" / "Signal.so"), "inst", "cs",
                           md.guid, (tmp_path / "Signal" / "resources").as_uri(), "logger", "setstring", str(vr),
                           "@null" if value is None else f"@hex:{value}", "getstring", str(vr))
        assert p.stdout.splitlines() == ["instance OK", "fmi2SetString 3", "fmi2GetString 0", f"string {vr} {start}",
                                         "end"], p.stdout + p.stderr
        assert fragment in p.stderr
    ok = _run_fmpy(tmp_path / "Signal", fmu_dir / "Signal.fmu",
                   {"calls": [["setstring", vr, "0:1 0.5:2".encode().hex()], ["getstring", vr]]})
    assert ok["statuses"] == [OK, OK] and ok["string"] == "0:1 0.5:2"


def test_null_arrays_and_null_components_are_refused_not_dereferenced(fmu_dir, tmp_path, args_host):
    md = _unzipped(fmu_dir, "Plant", tmp_path / "Plant")
    p = _run_args_host(args_host, str(tmp_path / "Plant" / "binaries" / "linux64" / "Plant.so"), "inst", "cs",
                       md.guid, (tmp_path / "Plant" / "resources").as_uri(), "logger", "nullarrays", "nullcomponent")
    assert p.stdout.splitlines() == ["instance OK", "fmi2GetReal 3", "fmi2SetReal 3", "fmi2GetString 3",
                                     "fmi2SetString 3", "fmi2DoStep 3", "fmi2GetReal 3", "end"], p.stderr
    assert "fmi2GetReal: the value reference array vr[] is NULL with n = 1" in p.stderr
    assert "fmi2SetReal: the value array is NULL with n = 1" in p.stderr
    assert "fmi2DoStep: NULL component, not an instance made by fmi2Instantiate" in p.stderr
