"""Our master against OSP libcosim on the same exported SSP (libcosim steps Jacobi)."""
import numpy as np
import pytest

from orchestrate import scenario
from orchestrate.run import RunOptions, run

pytestmark = pytest.mark.fmu
pytest.importorskip("libcosimpy")


def test_libcosim_equals_our_jacobi_and_differs_from_gauss_seidel(fmu_dir):
    scen = scenario.load("ch2-p2p-sdcarc")
    base = dict(stop_time=2.0, fmu_dir=fmu_dir)
    lc = run(scen, RunOptions(engine="libcosim", **base))
    ja = run(scen, RunOptions(scheme="jacobi", **base))
    gs = run(scen, RunOptions(**base))
    assert lc.ok and ja.ok and gs.ok and lc.result.steps == ja.result.steps == gs.result.steps == 5000
    d_jacobi = np.max(np.abs(lc.result["plant.x"] - ja.result["plant.x"]))
    d_gs = np.max(np.abs(lc.result["plant.x"] - gs.result["plant.x"]))
    print(f"max |x_libcosim - x_ours|: jacobi {d_jacobi:.3e} m, gauss-seidel {d_gs:.3e} m")
    assert d_jacobi <= 1e-9
    assert d_gs > 1e-7  # the one-step delay of Jacobi is visible
