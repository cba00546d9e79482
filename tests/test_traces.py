"""Full traces of four scenarios, one per chapter, against hashes stored before the host-side refactor.

Every recorded signal of every row must stay bit-identical through refactors of the host side; the
hashes (sha256 of each column's float64 bytes) were taken from the code before it
(``tests/data/trace_hashes.json``). A deliberate change of the numbers regenerates that file and says
why in its commit.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from orchestrate import scenario
from orchestrate.api import simulate

REFERENCE = json.loads((Path(__file__).parent / "data" / "trace_hashes.json").read_text())


def _hashes(result) -> dict[str, str]:
    out = {"time": hashlib.sha256(result.time.tobytes()).hexdigest()[:16]}
    for i, col in enumerate(result.columns):
        out[col] = hashlib.sha256(result.data[:, i].copy().tobytes()).hexdigest()[:16]
    return out


def _check(name: str, backend: str) -> None:
    ref = REFERENCE[name]
    res = simulate(scenario.load(name), backend=backend, plot=False)
    assert res.failure is None, res.failure
    assert res.steps == ref["steps"]
    got = _hashes(res)
    assert set(got) == set(ref["columns"]), sorted(set(got) ^ set(ref["columns"]))
    changed = [c for c in got if got[c] != ref["columns"][c]]
    assert not changed, f"{name} ({backend}): columns whose numbers changed: {changed}"


@pytest.mark.parametrize("name", sorted(REFERENCE))
def test_core_traces_bit_identical(name):
    _check(name, "core")


@pytest.mark.fmu
@pytest.mark.slow
@pytest.mark.parametrize("name", ["ch2-p2p-sdcarc", "ch3-p2p-mass-a"])
def test_fmu_traces_bit_identical(name):
    _check(name, "fmu")
