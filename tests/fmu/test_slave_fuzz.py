"""Property-based fuzzing of every FMU through fmpy, in a crash-isolated host process: the host never
crashes; every refusal of a configuration names one of the FMU's parameters; every accepted
configuration steps without producing a non-finite output; under random FMI call sequences every non-OK
status comes with a message and an OK step never yields NaN.

Examples per property: ``SARC_FUZZ_EXAMPLES`` (150); derandomized unless ``SARC_FUZZ_RANDOM`` is set.
"""
from __future__ import annotations

import math
import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fmus.registry import FMUS
from helpers import DISCARD, FATAL, FUZZ, H, OK, errors

pytestmark = pytest.mark.fmu
REFUSAL = re.compile(r"parameter '([^']+)' = ")


def core_of(name: str):
    return FMUS[name].core_class()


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


@pytest.mark.parametrize("name", list(FMUS))
def test_parameter_fuzz(fmi_host, name):
    core = core_of(name)
    names = {p.name for p in core.PARAMS}

    @FUZZ
    @given(cfg=configurations(core))
    def check(cfg):
        calls = [["set", k, v] for k, v in cfg.items()] + [["init"], ["drive", 0.0, H, 25, 1]]
        r = fmi_host.run(name, calls)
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
def test_call_sequence_fuzz(fmi_host, name):
    core = core_of(name)

    @FUZZ
    @given(calls=call_sequences(name, core))
    def check(calls):
        # slots must exist before use: an unknown slot is the test host's KeyError, not the FMU's answer
        kept: list = []
        for c in calls:
            if not _uses_missing_slot(c, kept):
                kept.append(c)
        calls = kept
        r = fmi_host.run(name, calls)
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

