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


@pytest.mark.parametrize("name, params", [("ch3-p2p-mass-a", {}), ("ch2-p2p-sdcarc", {"plant": {"x0": 0.01}})])
def test_libcosim_starts_from_the_same_initial_values_as_our_jacobi(fmu_dir, name, params):
    """libcosim propagates outputs read in Initialization Mode before its first step; our master reads the
    feed-through outputs at t0 from the initial values too. Rows 0 and 1 agree exactly: every output of the
    plant and trajectory (and estimator), and the controller's row 0; libcosim samples the controller
    after its step, so its row k + 1 holds the command of t_k, our row k."""
    from orchestrate.engine.plan import build_plan

    scen = scenario.load(name)
    if params:
        scen = scen.with_parameters(params)
    base = dict(stop_time=2.0, fmu_dir=fmu_dir, record_all=True, plot=False)
    lc = simulate(scen, engine="libcosim", **base)
    ja = simulate(scen, scheme="jacobi", **base)
    assert lc.ok and ja.ok and lc.steps == ja.steps == 5000
    prep = scenario.prepare(scen, scenario.RunOptions(stop_time=2.0, fmu_dir=fmu_dir))
    ft = build_plan(prep.system, prep.run_config(), prep.parameters).feedthrough
    assert ft == ("controller",)
    cols = [c for c in lc.columns if c in ja.columns]
    assert len(cols) == len(lc.columns) > 20
    for c in cols:
        if c.split(".")[0] in ft:
            assert lc[c][0] == ja[c][0] and lc[c][1] == ja[c][0], c
        else:
            assert lc[c][0] == ja[c][0] and lc[c][1] == ja[c][1], c
    d = np.max(np.abs(lc["plant.x"] - ja["plant.x"]))
    print(f"{name} {params}: max |x_libcosim - x_jacobi| = {d:.3e} m")
    assert d <= 1e-9
    if params:  # the controller's first command saw the initial position
        assert lc["controller.z1"][0] == 0.01 and lc["controller.u"][0] < -1.0
    else:       # and the estimator's initial mass
        assert lc["controller.m_used"][0] == 7.8
