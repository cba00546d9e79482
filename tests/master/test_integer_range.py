"""Integer parameters stay within fmi2Integer's 32 bits: a value outside is refused before anything
runs, alike on both backends, instead of wrapping."""
from __future__ import annotations


import pytest

from fmus.common.contract import INT32_MAX, INT32_MIN, Param, ParameterError
from orchestrate import api
from orchestrate.cli import main

INT32_RANGE = f"allowed an integer in [{INT32_MIN}, {INT32_MAX}]"


@pytest.mark.parametrize("backend", ["core", pytest.param("fmu", marks=pytest.mark.fmu)])
@pytest.mark.parametrize("value", ["4294967297", "1e30", "-4294967295", "2147483648"])
def test_integer_outside_32_bits_is_refused_alike_on_both_backends(tmp_path, capsys, backend, value):
    code = main(["run", "ch2-p2p-pid", "--stop-time", "0.01", "--backend", backend, "--set",
                 f"plant.noise_seed={value}", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    shown = repr(float(value)) if "e" in value else value
    assert code == 2
    assert (f"error: component 'plant': parameter 'noise_seed' = {shown} is outside the range of an FMI Integer "
            f"(32 bits): {INT32_RANGE}") in err
    assert not (tmp_path / "o" / "results.csv").exists()  # refused before anything ran


def test_api_refuses_the_wrapping_seed_before_the_run():
    with pytest.raises(api.ConfigurationError, match="outside the range of an FMI Integer"):
        api.simulate(api.load("ch2-p2p-pid").set("plant.noise_seed", 2**32 + 1), stop_time=0.01, backend="core")


def test_core_integer_parameter_is_bounded_by_32_bits():
    p = Param("count", 0)
    assert p.check(INT32_MAX) == INT32_MAX and p.check(float(INT32_MIN)) == INT32_MIN
    for bad in (INT32_MAX + 1, INT32_MIN - 1, 2**32 + 1, 1e30):
        with pytest.raises(ParameterError, match=r"allowed a finite integer in \[-2147483648, 2147483647\]"):
            p.check(bad)
    tighter = Param("seed", 0, min=0, max=1000)
    assert tighter.allowed() == "a finite integer in [0, 1000]"
    assert Param("x", 0.0).allowed() == "a finite number in [-inf, inf]"  # reals keep their unbounded range

