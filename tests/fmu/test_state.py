"""The declared state of the cores (fmus.common.state) and its bytes (fmus.fmi.fmustate), without an FMU.

* every core, in configurations that reach its nested state (each law, each estimation method, the batch
  mass, the step-like replanning, the noise generators), restores to an object equal in every attribute
  and then steps bit-identically;
* a state value of the wrong type, out of range, non-finite where it must be finite, of another shape,
  unknown or missing is refused naming the field;
* the format refuses every damaged, cut, oversized or foreign blob before it allocates or builds anything.

The same states through the real FMUs (fmpy): tests/fmu/test_state_calls.py (reruns, crafted and
mutated states, an all-or-nothing set).
"""
from __future__ import annotations

import hashlib
import math
import random
import struct

import pytest

from fmus.common.state import Array, StateError
from fmus.fmi import fmustate as state
from fmus.fmi.phases import Phase
from fmus.registry import FMUS

H = 0.0004
N1, N2 = 220, 120
#: caches rebuilt on demand, so a restored core may lack entries: the plant's sub-step count per step
#: size, the RLS's index tuples per active set (the outputs after the restore show the same numbers)
# derived values that are not state: sub-step caches, and a law's pending sample (the intermediate values
# outputs() computed for advance(), recomputed from the state and inputs; see Controller.state_restored)
CACHES = {"_n_for_h", "_n_cv", "_frozen", "_pend", "_pend_b", "_switch_to"}

CONFIGS = [
    ("Plant", {}),
    ("Plant", {"friction_model": "lugre", "noise_std": 2e-6, "force_noise_std": 0.3, "noise_seed": 7}),
    ("Plant", {"noise_std": 1e-6, "encoder_resolution": 0.0, "noise_seed": 3}),
    ("Trajectory", {}),
    ("Trajectory", {"profile": "step"}),
    ("Trajectory", {"profile": "steplike", "start_time": 0.01}),
    ("Signal", {"schedule": "0:0.5 0.0008:1.5 0.002:-2"}),
    *[("Controller", {"law": law}) for law in ("pid", "sarc", "sdcarc", "darc", "sarc_um", "lugre_arc")],
    ("Controller", {"law": "darc", "darc.adapt_b": True, "velocity_source": "input"}),
    ("Controller", {"law": "lugre_arc", "lugre_arc.use_d0": True}),
    ("Controller", {"law": "pid", "pid.anti_windup": True}),
    ("Estimator", {}),
    ("Estimator", {"method": "diarc", "batch_mode": "auto", "auto_balance": 0.0}),
    ("Estimator", {"method": "gradient", "form": "vartheta", "gradient_source": "tracking"}),
    ("Estimator", {"method": "gradient", "batch_mode": "off", "gating": False}),
    ("Estimator", {"form": "vartheta", "N": 60}),
]
IDS = [f"{name}-{'-'.join(f'{k}={v}' for k, v in p.items()) or 'defaults'}" for name, p in CONFIGS]


def inputs(k: int) -> dict[str, float]:
    """Inputs that excite every branch: moving references beyond the gates, a mass estimate that becomes
    valid at sample 150 (stage switch, replanning), commands of a few volts."""
    t = k * H
    return {"u": 2.0 * math.sin(13.0 * t) + 0.3, "u_dist": 0.1 * math.sin(3.0 * t), "F_ext": 0.5,
            "x_meas": 0.02 * math.sin(9.0 * t) + 1e-4 * math.sin(0.7 * k), "x_d": 0.02 * math.sin(9.0 * t),
            "v_d": 0.5 * math.sin(20.0 * t) + 0.06, "a_d": 10.0 * math.cos(20.0 * t),
            "v_true": 0.18 * math.cos(9.0 * t),
            "z2": 1e-3 * math.sin(0.3 * k), "m_hat": 3.5, "m_star": 5.0, "m_star_valid": 1.0 if k >= 150 else 0.0,
            "B_hat": 40.0, "Fsc_hat": 6.0, "d0_hat": -1.0}


def drive(core, k0: int, n: int) -> list[tuple]:
    ins = [p.name for p in core.INPUTS]
    outs = [p.name for p in core.OUTPUTS]
    rows = []
    for k in range(k0, k0 + n):
        values = inputs(k)
        for name in ins:
            setattr(core, name, values[name])
        core.step(k * H, H)
        rows.append(tuple(float(getattr(core, name)).hex() for name in outs))
    return rows


def started(name: str, params: dict, steps: int = N1):
    core = FMUS[name].core_class()(**params)
    core.initialize(0.0)
    drive(core, 0, steps)
    return core


def fresh(name: str, params: dict):
    core = FMUS[name].core_class()(**params)
    core.initialize(0.0)
    return core


def deep(obj, skip=CACHES):
    """Every attribute, recursively, as comparable plain data (floats by their bits)."""
    if isinstance(obj, float):
        return obj.hex()
    if obj is None or isinstance(obj, (bool, int, str)):
        return obj
    if isinstance(obj, (list, tuple)):
        return [deep(x) for x in obj]
    if isinstance(obj, dict):
        return {k: deep(v) for k, v in obj.items()}
    if isinstance(obj, random.Random):
        return obj.getstate()
    if callable(obj):
        return getattr(obj, "__qualname__", repr(obj))
    if hasattr(obj, "__dict__"):
        return (type(obj).__name__, {k: deep(v) for k, v in vars(obj).items() if k not in skip})
    # a compiled (Cython) class: its public attributes
    return (type(obj).__name__, {n: deep(getattr(obj, n)) for n in dir(obj)
                                 if not n.startswith("__") and not callable(getattr(obj, n))})


# -- restore and rerun ------------------------------------------------------------------------------

@pytest.mark.parametrize("name,params", CONFIGS, ids=IDS)
def test_a_restored_core_equals_the_original_and_steps_bit_identically(name, params):
    a = started(name, params)
    b = fresh(name, params)
    b.set_state(a.get_state())
    assert deep(b) == deep(a)
    assert drive(b, N1, N2) == drive(a, N1, N2)
    assert deep(b, skip={"_frozen"}) == deep(a, skip={"_frozen"})  # the sub-step cache is the same again after a step
    assert deep(b.get_state()) == deep(a.get_state())


def test_the_configurations_reach_the_nested_state():
    # otherwise the test above would restore little more than defaults
    ctrl = started("Controller", {"law": "sarc_um"})
    assert ctrl.law.stage == 2 and ctrl.law.m_star is not None and len(ctrl.law.reports) == 2
    traj = started("Trajectory", {"profile": "steplike", "start_time": 0.01})
    assert traj.replanned_at is not None
    est = started("Estimator", {"form": "vartheta", "N": 60})
    assert est._batch.k == N1 and est._regressors is not None
    plant = started("Plant", {"noise_std": 1e-6, "encoder_resolution": 0.0, "noise_seed": 3})
    assert 0 < plant._zi < 256


def test_the_noise_generator_continues_exactly():
    a = started("Plant", {"noise_std": 1e-6, "force_noise_std": 0.3, "noise_seed": 11})
    a._rng.gauss(0.0, 1.0)  # leaves a cached second Gaussian (gauss_next) in the generator's state
    s = a.get_state()
    assert s["_rng.key"].integer and s["_rng.key"].shape == (625,) and s["_rng.gauss_next"] is not None
    b = fresh("Plant", {"noise_std": 1e-6, "force_noise_std": 0.3, "noise_seed": 11})
    b.set_state(s)
    assert [b._rng.random() for _ in range(1000)] == [a._rng.random() for _ in range(1000)]


def test_a_state_before_initialization_is_the_ports():
    core = FMUS["Plant"].core_class()()
    core.u = math.nan  # a host may set any input before a step refuses it
    s = core.get_state(initialized=False)
    assert set(s) == {p.name for p in core.INPUTS + core.OUTPUTS} and math.isnan(s["u"])
    other = FMUS["Plant"].core_class()()
    other.set_state(s, initialized=False)
    assert math.isnan(other.u)


# -- refused values -------------------------------------------------------------------------------

def refused(name: str, params: dict, change: dict, needle: str, finite: bool = True):
    s = {**started(name, params, 40).get_state(), **change}
    s = {k: v for k, v in s.items() if v is not _DROP}
    with pytest.raises(StateError) as err:
        fresh(name, params).set_state(s, finite=finite)
    assert needle in str(err.value), str(err.value)


_DROP = object()


@pytest.mark.parametrize("change,needle", [
    ({"x": "0.1"}, "field 'x': str '0.1': allowed a float64"),
    ({"_f_noise": math.nan}, "field '_f_noise': nan: allowed a finite number"),
    ({"_f_noise": math.inf}, "field '_f_noise': inf: allowed a finite number"),
    ({"_zi": 257}, "field '_zi': int 257: allowed an integer in [0, 256]"),
    ({"_zi": True}, "field '_zi': bool True: allowed an integer in [0, 256]"),
    ({"_zi": 3.0}, "field '_zi': float 3.0: allowed an integer"),
    ({"_zbuf": Array((255,), (0.0,) * 255)}, "field '_zbuf': a float64 array of shape (255,): allowed a float64 "
                                             "array of shape (256,)"),
    ({"_zbuf": Array((256,), (math.nan,) * 256)}, "field '_zbuf': non-finite entry"),
    ({"_rng.key": Array((625,), (2**32,) + (0,) * 624, integer=True)}, "a word outside [0, 2^32)"),
    ({"_rng.key": Array((625,), (0,) * 624 + (625,), integer=True)}, "position 625: allowed an integer in [0, 624]"),
    ({"_rng.key": Array((625,), (0.0,) * 625)}, "field '_rng.key': a float64 array of shape (625,): allowed an "
                                                "integer array"),
    ({"_rng.version": 2}, "field '_rng.version': int 2: allowed 3"),
    ({"__dict__": {}}, "field '__dict__': not a field of LinearMotor"),
    ({"_rng.__reduce__": "os.system"}, "field '_rng.__reduce__': not a field"),
    ({"_f_noise": _DROP}, "field '_f_noise': missing"),
])
def test_bad_plant_values_are_refused(change, needle):
    refused("Plant", {"noise_std": 1e-6}, change, needle)


def test_bad_nested_values_are_refused():
    refused("Controller", {"law": "sarc"}, {"law.th1": math.nan}, "field 'law.th1': nan: allowed a finite number")
    refused("Controller", {"law": "sarc"}, {"law.integral": 0.0}, "field 'law.integral': not a field")
    refused("Controller", {"law": "pid"}, {"_x_prev": "x"}, "field '_x_prev': str 'x': allowed a float64 or none")
    refused("Controller", {"law": "sarc_um"}, {"law.stage": 2, "law.m_star": None},
            "field 'law.m_star': None at stage 2")
    refused("Controller", {"law": "sarc_um"}, {"law.stage": 3},
            "field 'law.stage': int 3: allowed an integer in [1, 2]")
    refused("Estimator", {}, {"_h": -1.0}, "field '_h': -1.0: allowed none or a finite step > 0 s")
    refused("Estimator", {}, {"_rls.P": Array((3, 3), (1.0,) * 9)}, "allowed a float64 array of shape (4, 4)")
    refused("Estimator", {}, {"_regressors._filters.3.y": True}, "field '_regressors._filters.3.y': bool True")
    refused("Estimator", {}, {"_regressors._filters.4.y": 0.0}, "field '_regressors._filters.4.y': not a field")


def test_a_failed_instance_may_hold_non_finite_values():
    refused("Controller", {"law": "sarc"}, {"law.th1": math.nan}, "law.th1", finite=True)
    core = fresh("Controller", {"law": "sarc"})
    core.set_state({**started("Controller", {"law": "sarc"}, 40).get_state(), "law.th1": math.nan}, finite=False)
    assert math.isnan(core.law.th1)


def test_fields_that_may_be_non_finite_are_declared_so():
    s = started("Estimator", {}, 10).get_state()
    assert s["_t_moving"] == -math.inf or math.isfinite(s["_t_moving"])
    fresh("Estimator", {}).set_state({**s, "_t_moving": -math.inf, "_batch.m_running": math.nan})


# -- the bytes ------------------------------------------------------------------------------------

def plant_blob(phase=Phase.STEPPING, **overrides) -> bytes:
    cls = FMUS["Plant"].core_class()
    params = {p.name: p.default for p in cls.PARAMS}
    params["noise_std"] = 1e-6
    core = cls(**params)
    core.initialize(0.0)
    drive(core, 0, 30)
    return state.capture("Plant", cls, phase, True, 0.0, (0.0, H, 30), 0.0 + 30 * H, "", params, core)


def test_a_state_round_trips_through_its_bytes():
    blob = plant_blob()
    assert blob.startswith(state.MAGIC) and blob[-32:] == hashlib.sha256(blob[:-32]).digest()
    new = state.restore(blob, "Plant", FMUS["Plant"].core_class())
    assert new.phase is Phase.STEPPING and new.t_next == 30 * H and new.params["noise_std"] == 1e-6
    assert new.clock == (0.0, H, 30)
    assert state.capture("Plant", FMUS["Plant"].core_class(), new.phase, new.initialized, new.t0, new.clock,
                         new.t_next, new.failure, new.params, new.core) == blob


def test_every_flipped_bit_and_every_cut_is_refused():
    blob = plant_blob()
    for i in range(len(blob)):
        for bit in range(8):
            damaged = blob[:i] + bytes([blob[i] ^ (1 << bit)]) + blob[i + 1:]
            with pytest.raises(state.StateRefused):
                state.decode(damaged, "Plant", "LinearMotor")
    for n in range(len(blob)):
        with pytest.raises(state.StateRefused):
            state.decode(blob[:n], "Plant", "LinearMotor")


def _sealed(body: bytes) -> bytes:
    return body + hashlib.sha256(body).digest()


def _head(count: int, model="Plant", core="LinearMotor", version=state.FORMAT_VERSION) -> bytes:
    def text(s):
        return struct.pack("<H", len(s)) + s.encode()
    return state.MAGIC + struct.pack("<H", version) + text(model) + text(core) + struct.pack("<I", count)


@pytest.mark.parametrize("data,needle", [
    (b"", "(bad header)"),
    (b"SARC-FMU-STATE/1\nPlant\n\x80\x04N.", "format 1 (a pickle)"),
    (state.MAGIC + b"\x00" * 10, "SHA-256 checksum mismatch"),
    (_sealed(_head(0, version=3)), "format version 3"),
    (_sealed(_head(0, model="Controller")), "one of FMU 'Controller' (core LinearMotor), not 'Plant'"),
    (_sealed(_head(0, core="os.system")), "(core os.system), not 'Plant' (core LinearMotor)"),
    (_sealed(_head(2**32 - 1)), "declares 4294967295 fields, more than the limit of 4096"),
    (_sealed(_head(2)), "needs 2 bytes, 0 are left"),
    (_sealed(_head(1) + b"\xff\xff"), "a field name declares 65535 bytes, more than the limit of 256"),
    (_sealed(_head(1) + b"\x01\x00\xff\x01"), "a field name is not UTF-8"),
    (_sealed(_head(1) + b"\x01\x00x\x09"), "field 'x': unknown type tag 9"),
    (_sealed(_head(1) + b"\x01\x00x\x03\x02"), "field 'x': boolean byte 2: allowed 0 or 1"),
    (_sealed(_head(1) + b"\x01\x00x\x04" + struct.pack("<I", 2**31)), "declares 2147483648 bytes, more than"),
    (_sealed(_head(1) + b"\x01\x00x\x04" + struct.pack("<I", 100) + b"ab"), "needs 100 bytes, 2 are left"),
    (_sealed(_head(1) + b"\x01\x00x\x06\x03"), "field 'x': 3 dimensions: allowed 1 or 2"),
    (_sealed(_head(1) + b"\x01\x00x\x07\x01" + struct.pack("<I", 2**32 - 1)), "more than the limit of 65536"),
    (_sealed(_head(1) + b"\x01\x00x\x06\x01" + struct.pack("<I", 1000)), "the 1000 items of field 'x' needs 8000"),
    (_sealed(_head(2) + b"\x01\x00x\x05\x01\x00x\x05"), "field 'x' appears twice"),
    (_sealed(_head(1) + b"\x01\x00x\x05" + b"junk"), "4 bytes follow the 1 declared fields"),
    (b"SARCFMUS" + b"\x00" * (17 << 20), "more than the limit of 16777216"),
])
def test_malformed_bytes_are_refused_with_the_reason(data, needle):
    with pytest.raises(state.StateRefused, match=".") as err:
        state.decode(data, "Plant", "LinearMotor")
    assert needle in str(err.value)


@pytest.mark.parametrize("change,needle", [
    ({"fmu.t_next": math.nan}, "field 'fmu.t_next' = nan s: allowed a finite number"),
    ({"fmu.t0": -math.inf}, "field 'fmu.t0' = -inf s: allowed a finite number"),
    ({"fmu.t_next": 1}, "field 'fmu.t_next' = 1 (int): allowed a float64"),
    ({"fmu.phase": "os.system"}, "field 'fmu.phase' = 'os.system': allowed one of 'instantiated'"),
    ({"fmu.failure": None}, "field 'fmu.failure' = None (NoneType): allowed a string"),
    ({"fmu.initialized": 1}, "field 'fmu.initialized' = 1 (int): allowed a boolean"),
    ({"fmu.clock.n": 31}, "fields 'fmu.clock.n' = 31, 'fmu.t_next' = 0.012 s: allowed 0 <= n <= 2^53 and t_next = "
                          "t_base + n h = 0.012400000000000001 s"),
    ({"fmu.clock.n": -2**63}, "allowed 0 <= n <= 2^53"),
    ({"fmu.clock.h": -H}, "field 'fmu.clock.h' = -0.0004 s: allowed a finite step > 0 (or nan before the first"),
    ({"fmu.clock.h": math.nan}, "before a step size is known (h = nan) allowed n = 0 and t_next = t_base"),
    ({"fmu.clock.t_base": math.inf}, "field 'fmu.clock.t_base' = inf s: allowed a finite number"),
    ({"param.m": -1.0}, "parameter 'm' = -1.0 is invalid: allowed a finite number in (0, 10000] kg"),
    ({"param.noise_seed": 2.5}, "field 'param.noise_seed' = 2.5 (float): allowed an int64"),
    ({"param.friction_model": "pickle"}, "parameter 'friction_model' = 'pickle' is invalid"),
    ({"param.builtins.eval": 1.0}, "field 'param.builtins.eval' is not part of a state of FMU 'Plant'"),
    ({"core.x": "1"}, "core LinearMotor, field 'x': str '1': allowed a float64"),
    ({"core._f_noise": math.nan}, "core LinearMotor, field '_f_noise': nan: allowed a finite number"),
])
def test_bad_values_in_valid_bytes_are_refused(change, needle):
    cls = FMUS["Plant"].core_class()
    fields = {**state.decode(plant_blob(), "Plant", "LinearMotor"), **change}
    with pytest.raises(state.StateRefused) as err:
        state.restore(state.encode("Plant", "LinearMotor", fields), "Plant", cls)
    assert needle in str(err.value)


def test_parameters_before_initialization_are_kept_as_set():
    # checked at fmi2ExitInitializationMode, as on the live instance: a state taken before it keeps them
    cls = FMUS["Plant"].core_class()
    params = {p.name: p.default for p in cls.PARAMS} | {"m": -1.0}
    blob = state.capture("Plant", cls, Phase.INSTANTIATED, False, 0.0, (0.0, math.nan, 0), 0.0, "", params, cls())
    assert state.restore(blob, "Plant", cls).params["m"] == -1.0


def test_a_core_terminated_before_initialization_is_restored_as_such():
    cls = FMUS["Plant"].core_class()
    params = {p.name: p.default for p in cls.PARAMS}
    blob = state.capture("Plant", cls, Phase.TERMINATED, False, 0.0, (0.0, math.nan, 0), 0.0, "", params, cls())
    assert not state.restore(blob, "Plant", cls).initialized
    fields = state.decode(blob, "Plant", "LinearMotor")
    with pytest.raises(state.StateRefused, match="field 'fmu.initialized' = False contradicts phase 'stepping'"):
        state.restore(state.encode("Plant", "LinearMotor", {**fields, "fmu.phase": "stepping"}), "Plant", cls)


def estimator_blob(**params) -> bytes:
    cls = FMUS["Estimator"].core_class()
    values = {p.name: p.default for p in cls.PARAMS}
    values["batch_mode"] = "auto"
    core = cls(**values)
    core.initialize(0.0)
    drive(core, 0, 30)
    fields = state.decode(state.capture("Estimator", cls, Phase.STEPPING, True, 0.0, (0.0, H, 30), 30 * H, "",
                                        values, core), "Estimator", cls.__name__)
    return state.encode("Estimator", cls.__name__, {**fields, **{f"param.{k}": v for k, v in params.items()}})


@pytest.mark.parametrize("params,needle", [
    ({"auto_settle_window": 200_000_000, "auto_stride": 1},
     "parameter 'auto_settle_window' = 200000000 is invalid: allowed a finite integer in [1, 10000000]"),
    ({"auto_settle_window": 10_000_000, "auto_stride": 1},
     "parameter 'auto_stride' = 1 is invalid: allowed >= 2443 with auto_settle_window = 10000000: at most 4096 "
     "checkpoints of the running m per window (MAX_CHECKPOINTS)"),
])
def test_a_state_asking_for_a_huge_batch_window_is_refused_before_allocating(params, needle):
    """The checkpoints a settling window holds (window // stride + 1) are bounded by the parameters' own
    check, which runs before the core is built from the state: nothing sized by them is allocated."""
    import tracemalloc

    cls = FMUS["Estimator"].core_class()
    blob = estimator_blob(**params)
    tracemalloc.start()
    try:
        with pytest.raises(state.StateRefused) as err:
            state.restore(blob, "Estimator", cls)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert needle in str(err.value) and peak < 5e6, (str(err.value), peak)


def test_running_out_of_memory_while_restoring_says_so(monkeypatch):
    cls = FMUS["Estimator"].core_class()
    blob = estimator_blob()

    def exhausted(self, t0):
        raise MemoryError()

    monkeypatch.setattr(cls, "initialize", exhausted)
    with pytest.raises(state.StateRefused) as err:
        state.restore(blob, "Estimator", cls)
    assert "cannot take this state: the process ran out of memory building it from the state's parameters" \
        in str(err.value)
