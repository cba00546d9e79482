"""Our master against OSP libcosim on the same exported SSP (libcosim steps Jacobi)."""
import numpy as np
import pytest

from orchestrate import scenario
from orchestrate.api import simulate

pytestmark = pytest.mark.fmu
pytest.importorskip("libcosimpy")


def test_libcosim_equals_our_jacobi_and_differs_from_gauss_seidel(fmu_dir):
    scen = scenario.load("ch2-p2p-sdcarc")
    base = dict(stop_time=2.0, fmu_dir=fmu_dir)
    lc = simulate(scen, engine="libcosim", **base)
    ja = simulate(scen, scheme="jacobi", **base)
    gs = simulate(scen, **base)
    assert lc.ok and ja.ok and gs.ok and lc.steps == ja.steps == gs.steps == 5000
    d_jacobi = np.max(np.abs(lc["plant.x"] - ja["plant.x"]))
    d_gs = np.max(np.abs(lc["plant.x"] - gs["plant.x"]))
    print(f"max |x_libcosim - x_ours|: jacobi {d_jacobi:.3e} m, gauss-seidel {d_gs:.3e} m")
    assert d_jacobi <= 1e-9
    assert d_gs > 1e-7  # the one-step delay of Jacobi is visible
