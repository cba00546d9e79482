"""Full traces of four scenarios, one per chapter, against stored hashes (``tests/data/trace_hashes.json``:
sha256 of each column's float64 bytes over rows 0 .. N-1; the row at the stop time is not hashed).

Every recorded signal of every row stays bit-identical through changes of the host side. A deliberate
change of the numbers regenerates that file and says why in its commit.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from orchestrate import scenario
from orchestrate.api import simulate

REFERENCE = json.loads((Path(__file__).resolve().parents[1] / "data" / "trace_hashes.json").read_text())


def _hashes(result, n: int) -> dict[str, str]:
    """The hashes of rows 0 .. n-1, the rows the stored hashes cover."""
    out = {"time": hashlib.sha256(result.time[:n].tobytes()).hexdigest()[:16]}
    for i, col in enumerate(result.columns):
        out[col] = hashlib.sha256(result.data[:n, i].copy().tobytes()).hexdigest()[:16]
    return out


def _check(name: str, backend: str) -> None:
    ref = REFERENCE[name]
    scen = scenario.load(name)
    res = simulate(scen, backend=backend, plot=False)
    assert res.failure is None, res.failure
    n = ref["steps"]
    assert res.steps == n
    # ... and one row more, at the stop time
    assert len(res.time) == n + 1 and res.data.shape[0] == n + 1
    assert res.time[n] == n * scen.step_size
    assert np.all(np.isfinite(res.data[n]))
    got = _hashes(res, n)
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
