"""FMU states through a host's FMI calls: saved, restored, serialized, reset and rerun bit for bit;
damaged, foreign or crafted states (hand-made and fuzzed) refused with their reason, changing nothing.

The calls run in a separate host process (the ``fmi_host`` fixture, ``fmi_host.Host``).
"""
from __future__ import annotations

import hashlib
import math
import pickle
import random
import struct
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fmus.common.state import Array
from fmus.fmi import fmustate as state
from fmus.registry import FMUS
from helpers import DISCARD, ERROR, FATAL, FUZZ, H, OK, errors, messages, rich_calls

pytestmark = pytest.mark.fmu


@pytest.mark.parametrize("name", list(FMUS))
def test_state_restore_serialization_and_reset_rerun_bit_identically(fmi_host, name):
    n1, n2 = 40, 60
    r = fmi_host.run(name, rich_calls(name) + [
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


def test_damaged_or_foreign_state_is_refused_by_deserialize(fmi_host):
    r = fmi_host.run("Trajectory", [["init"], ["getstate", "s"], ["serialize", "s"],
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
def test_crafted_states_are_refused_and_change_nothing(fmi_host, name, tmp_path):
    """Every crafted state is refused with its reason, and the instance then steps exactly as one that
    never saw them: bytes that are no state of this FMU (header, size, checksum, encoding) by
    fmi2DeSerializeFMUstate, well-formed ones with a bad value by fmi2SetFMUstate (all or nothing)."""
    n1, n2 = 30, 40
    other = "Trajectory" if name != "Trajectory" else "Plant"
    take = [["init"], ["drive", 0.0, H, n1, 3], ["getstate", "s"], ["serialize", "s"], ["hex", "s.bytes"]]
    blob = bytes.fromhex(fmi_host.run(name, rich_calls(name) + take)[-1]["value"])
    foreign = bytes.fromhex(fmi_host.run(other, take)[-1]["value"])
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
    r = fmi_host.run(name, rich_calls(name) + [["init"], ["drive", 0.0, H, n1, 3]] + attempts
                 + [["drive", n1 * H, H, n2, 3]])
    clean = fmi_host.run(name, rich_calls(name) + [["init"], ["drive", 0.0, H, n1, 3], ["drive", n1 * H, H, n2, 3]])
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



# -- fuzzed states ------------------------------------------------------------------------------------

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
def test_state_fuzz(fmi_host, name):
    core = FMUS[name].core_class().__name__
    before = [["init"], ["drive", 0.0, H, 20, 4]]
    blob = bytes.fromhex(fmi_host.run(name, before + [["getstate", "s"], ["serialize", "s"], ["hex", "s.bytes"]])[-1]
                         ["value"])
    fields = state.decode(blob, name, core)
    clean = fmi_host.run(name, before + [["drive", 20 * H, H, 10, 4]])[-1]["value"]

    @FUZZ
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
            r = fmi_host.run(name, before + [["deserialize", "m", mutated.hex()], ["drive", 20 * H, H, 10, 4]])
            put, after = r[-2], r[-1]
            assert put["status"] == ERROR and any("fmi2DeSerializeFMUstate: " in m for m in errors(put)), put
            assert after["status"] == OK and after["value"] == clean
            return
        r = fmi_host.run(name, before + [["deserialize", "m", mutated.hex()], ["setstate", "m"],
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
