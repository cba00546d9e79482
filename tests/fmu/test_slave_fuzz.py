"""Property-based fuzzing of every FMU through fmpy, in a crash-isolated host process, and of the resource
location given to the launcher, in a C host.

Properties: the host never crashes; every refusal of a configuration names one of the FMU's parameters;
every accepted configuration steps without producing a non-finite output; under random FMI call
sequences every non-OK status comes with a message and an OK step never yields NaN; a mutated FMU state
(damaged bytes, or well-formed bytes with any field changed, dropped or added) is either refused with a
reason, leaving the instance exactly as it was, or a state whose steps are refused with a reason.

Runs derandomized (the same examples every time, so CI is deterministic); set SARC_FUZZ_RANDOM=1 and
SARC_FUZZ_EXAMPLES=N to explore further.
"""
from __future__ import annotations

import math
import os
import re
import subprocess
import zipfile
from urllib.parse import quote

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from fmi_host import Host
from fmus.common.state import Array
from fmus.fmi import fmustate as state
from fmus.registry import FMUS

pytestmark = pytest.mark.fmu
H = 0.0004
OK, DISCARD, ERROR, FATAL = 0, 2, 3, 4
EXAMPLES = int(os.environ.get("SARC_FUZZ_EXAMPLES", "150"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=not os.environ.get("SARC_FUZZ_RANDOM"),
                    database=None, suppress_health_check=[HealthCheck.too_slow])
REFUSAL = re.compile(r"parameter '([^']+)' = ")


def core_of(name: str):
    return FMUS[name].core_class()


_HOST: Host | None = None


@pytest.fixture(scope="module", autouse=True)
def host(fmu_dir):
    global _HOST
    _HOST = Host(fmu_dir)
    yield _HOST
    _HOST.close()


def value_strategy(p):
    """Values a user might type: inside the range, on and beyond its edges, non-finite, wrong kind."""
    kind = p.kind
    if kind == "string":
        return st.sampled_from(list(p.choices or ()) + ["", "nonsense"])
    if kind == "boolean":
        return st.booleans()
    lo = p.min if p.min is not None else -1e6
    hi = p.max if p.max is not None else 1e6
    edges = [lo, hi, lo - 1.0, hi + 1.0, 0.0, -0.0, 1e-300, -1e-300]
    if kind == "integer":
        return st.one_of(st.integers(int(lo), int(hi)), st.sampled_from([int(e) for e in edges[:4]]))
    return st.one_of(st.floats(lo, hi, allow_nan=False), st.sampled_from(edges),
                     st.sampled_from([math.nan, math.inf, -math.inf]),
                     st.floats(allow_nan=False, allow_infinity=False))


def configurations(core):
    params = {p.name: p for p in core.PARAMS}
    return st.lists(st.sampled_from(sorted(params)), min_size=1, max_size=5, unique=True).flatmap(
        lambda names: st.fixed_dictionaries({n: value_strategy(params[n]) for n in names}))


def errors(result):
    return [m[2] for m in result["log"] if m[0] >= ERROR]


@pytest.mark.parametrize("name", list(FMUS))
def test_parameter_fuzz(name):
    core = core_of(name)
    names = {p.name for p in core.PARAMS}

    @SETTINGS
    @given(cfg=configurations(core))
    def check(cfg):
        calls = [["set", k, v] for k, v in cfg.items()] + [["init"], ["drive", 0.0, H, 25, 1]]
        r = _HOST.run(name, calls)
        assert all(x["status"] == OK for x in r[:len(cfg)]), r  # values are checked at initialization
        init, drive = r[-2], r[-1]
        if init["status"] != OK:
            assert init["status"] == FATAL
            named = REFUSAL.findall(" ".join(errors(init)))
            assert named and named[0] in names, (cfg, errors(init))
            assert drive["status"] == DISCARD
            return
        if drive["status"] != OK:  # a step the core cannot take: refused with a reason, never NaN
            assert drive["status"] == DISCARD and errors(drive), (cfg, drive)
            return
        bad = [row for row in drive["value"] if not all(math.isfinite(v) for v in row)]
        assert not bad, (cfg, bad[:1])

    check()


CALLS = st.one_of(
    st.just(["setup", 0.0]), st.just(["enter"]), st.just(["exit"]), st.just(["init"]),
    st.tuples(st.just("step"), st.sampled_from([0.0, H, 2 * H, 0.5, -H, math.nan]),
              st.sampled_from([H, H, 0.0, -H, math.nan, math.inf, 0.1])).map(list),
    st.just(["terminate"]), st.just(["reset"]), st.just(["gc"]),
    st.just(["getstate", "a"]), st.just(["setstate", "a"]), st.just(["serialize", "a"]),
    st.just(["deserialize", "b", "a.bytes"]), st.just(["setstate", "b"]), st.just(["drive", 0.0, H, 3, 2]),
)


def call_sequences(name, core):
    ins = [p.name for p in core.INPUTS]
    outs = [p.name for p in core.OUTPUTS]
    real_params = [p.name for p in core.PARAMS if p.kind == "real"]
    extra = [st.tuples(st.just("get"), st.sampled_from(outs)).map(list)]
    if real_params:  # the Signal FMU has a string parameter only
        extra.append(st.tuples(st.just("set"), st.sampled_from(real_params),
                               st.sampled_from([math.nan, -1e30, 1e30, 1.0])).map(list))
    if ins:
        extra.append(st.tuples(st.just("set"), st.sampled_from(ins),
                               st.sampled_from([0.0, 0.5, math.nan, math.inf])).map(list))
    return st.lists(st.one_of(CALLS, *extra), min_size=1, max_size=25)


@pytest.mark.parametrize("name", list(FMUS))
def test_call_sequence_fuzz(name):
    core = core_of(name)

    @SETTINGS
    @given(calls=call_sequences(name, core))
    def check(calls):
        # slots must exist before use: an unknown slot is the test host's KeyError, not the FMU's answer
        kept: list = []
        for c in calls:
            if not _uses_missing_slot(c, kept):
                kept.append(c)
        calls = kept
        r = _HOST.run(name, calls)
        flagged = False  # a Discard said a step gave a non-finite output: reading it back is no surprise
        for x in r:
            if x["status"] != OK:
                assert errors(x), x  # every refusal comes with a message (logging is on)
                flagged |= any("gave output" in m for m in errors(x))
            if x["call"][0] == "reset" and x["status"] == OK:
                flagged = False
            if x["status"] == OK and x["call"][0] == "get":
                assert math.isfinite(x["value"]) or flagged, x
            if x["status"] == OK and x["call"][0] == "drive":
                assert all(math.isfinite(v) for row in x["value"] for v in row), x

    check()


def _uses_missing_slot(call, before):
    made = {c[1] for c in before if c[0] in ("getstate",)} | {c[1] for c in before if c[0] == "deserialize"}
    made |= {c[1] + ".bytes" for c in before if c[0] == "serialize" and c[1] in made}
    if call[0] in ("setstate", "serialize"):
        return call[1] not in made
    if call[0] == "deserialize":
        return call[2] not in made
    return False


# -- FMU states ------------------------------------------------------------------------------------

def raw_mutations(blob: bytes):
    """Damaged bytes: random ones, one byte changed, cut, or bytes inserted (the checksum is not redone)."""
    n = len(blob)
    changed = st.tuples(st.integers(0, n - 1), st.integers(1, 255)).map(
        lambda a: blob[:a[0]] + bytes([blob[a[0]] ^ a[1]]) + blob[a[0] + 1:])
    inserted = st.tuples(st.integers(0, n), st.binary(min_size=1, max_size=16)).map(
        lambda a: blob[:a[0]] + a[1] + blob[a[0]:])
    return st.one_of(st.binary(max_size=2 * n), changed, st.integers(0, n - 1).map(lambda k: blob[:k]), inserted)


STATE_VALUES = st.one_of(
    st.floats(), st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -0.0, 5e-324]),
    st.integers(-2**63, 2**63 - 1), st.booleans(), st.none(), st.text(max_size=20),
    st.lists(st.floats(), max_size=6).map(lambda v: Array((len(v),), tuple(v))),
    st.lists(st.integers(-2**63, 2**63 - 1), max_size=6).map(lambda v: Array((len(v),), tuple(v), integer=True)))


def field_mutations(name: str, core: str, fields: dict):
    """Well-formed bytes (the checksum redone) with one field changed, dropped, or one added."""
    names = sorted(fields)

    def changed(a):
        return state.encode(name, core, {**fields, a[0]: a[1]})

    def dropped(k):
        return state.encode(name, core, {n: v for n, v in fields.items() if n != k})

    added = st.tuples(st.text(min_size=1, max_size=30), STATE_VALUES).map(
        lambda a: state.encode(name, core, {**fields, a[0]: a[1]}))
    return st.one_of(st.tuples(st.sampled_from(names), STATE_VALUES).map(changed),
                     st.sampled_from(names).map(dropped), added)


@pytest.mark.parametrize("name", list(FMUS))
def test_state_fuzz(name):
    core = core_of(name).__name__
    before = [["init"], ["drive", 0.0, H, 20, 4]]
    blob = bytes.fromhex(_HOST.run(name, before + [["getstate", "s"], ["serialize", "s"], ["hex", "s.bytes"]])[-1]
                         ["value"])
    fields = state.decode(blob, name, core)
    clean = _HOST.run(name, before + [["drive", 20 * H, H, 10, 4]])[-1]["value"]

    @SETTINGS
    @given(data=st.one_of(raw_mutations(blob).map(lambda b: (b, False)),
                          field_mutations(name, core, fields).map(lambda b: (b, True))))
    def check(data):
        mutated, sealed = data
        try:
            state.decode(mutated, name, core)
            well_formed = True
        except state.StateRefused:
            well_formed = False
        if not well_formed:  # refused by fmi2DeSerializeFMUstate, with its reason; nothing changed
            r = _HOST.run(name, before + [["deserialize", "m", mutated.hex()], ["drive", 20 * H, H, 10, 4]])
            put, after = r[-2], r[-1]
            assert put["status"] == ERROR and any("fmi2DeSerializeFMUstate: " in m for m in errors(put)), put
            assert after["status"] == OK and after["value"] == clean
            return
        r = _HOST.run(name, before + [["deserialize", "m", mutated.hex()], ["setstate", "m"],
                                      ["drive", 20 * H, H, 10, 4]])
        put, after = r[-2], r[-1]
        if put["status"] != OK:
            assert put["status"] == FATAL and any("fmi2SetFMUstate: " in m for m in errors(put)), put
            assert after["status"] == OK and after["value"] == clean  # refused: nothing changed
            return
        assert sealed or mutated == blob  # damaged bytes are never accepted
        assert after["status"] == OK or (after["status"] == DISCARD and errors(after)), after

    check()


#: pieces of a resource location: schemes, authorities, separators, escapes (valid, cut, bad, NUL), reserved
#: and non-ASCII characters; @RAW and @ENC stand for the real resources folder, unencoded and percent-encoded
URI_PARTS = ["file:", "//", "localhost", "/", "%", "%2", "%20", "%C3%BC", "%FF", "%00", "%zz", "?", "#", "..", "ü",
             "(", ")", ";", "+", "&", "'", "[", "]", " ", "http:", "resources", "tmp", "@RAW", "@ENC"]


@pytest.fixture(scope="module")
def plant_folder(fmu_dir, tmp_path_factory):
    """Plant extracted under a folder whose name needs encoding; its binary and GUID."""
    from fmpy import read_model_description

    folder = tmp_path_factory.mktemp("fuzz") / "Plant (1) ü%20#"
    with zipfile.ZipFile(fmu_dir / "Plant.fmu") as z:
        z.extractall(folder)
    return folder, read_model_description(str(folder)).guid


#: locations of the real folder that must give an instance (as fmpy and libcosim write it, first)
WELL_FORMED = (["file:", "//", "@ENC"], ["file:", "//", "localhost", "@RAW"], ["@RAW"],
               ["file:", "//", "@ENC", "#", "x"])


@SETTINGS
@given(parts=st.lists(st.sampled_from(URI_PARTS), max_size=10))
@example(parts=WELL_FORMED[0])
@example(parts=WELL_FORMED[1])
@example(parts=WELL_FORMED[2])
@example(parts=WELL_FORMED[3])
def test_resource_location_fuzz(args_host, plant_folder, parts):
    """Any fmuResourceLocation: an instance, or NULL and one fatal line; never a signal."""
    folder, guid = plant_folder
    resources = str(folder / "resources")
    uri = "".join({"@RAW": resources, "@ENC": quote(resources)}.get(p, p) for p in parts)
    p = subprocess.run([str(args_host), str(folder / "binaries" / "linux64" / "Plant.so"), "inst", "cs", guid, uri,
                        "logger"], capture_output=True, text=True, timeout=120, env={})
    assert p.returncode == 0, f"{uri!r}: exit {p.returncode}: {p.stderr[-1000:]}"
    if parts in WELL_FORMED:
        assert p.stdout.splitlines() == ["instance OK", "end"], (uri, p.stderr)
    if p.stdout.splitlines() == ["instance NULL", "end"]:
        lines = p.stderr.splitlines()
        assert len(lines) == 1 and "logStatusFatal" in lines[0], (uri, p.stderr)
    else:
        assert p.stdout.splitlines() == ["instance OK", "end"] and p.stderr == "", (uri, p.stdout, p.stderr)
