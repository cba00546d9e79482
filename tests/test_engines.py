"""Our master against the SSP tools on the same exported SSP: OSP libcosim and ecos (both step Jacobi)."""
import dataclasses
import zipfile

import numpy as np
import pytest
from lxml import etree

from orchestrate import ecos, scenario, ssp
from orchestrate.api import export_ssp, simulate

pytestmark = pytest.mark.fmu
pytest.importorskip("libcosimpy")


@pytest.fixture(scope="module")
def ecos_runs():
    why = ecos.unavailable()
    if why is not None:
        pytest.skip(f"ecos cannot run here: {why}")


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


def _three(scen, fmu_dir, stop_time):
    base = dict(stop_time=stop_time, fmu_dir=fmu_dir, record_all=True, plot=False)
    runs = {"ecos": simulate(scen, engine="ecos", **base), "libcosim": simulate(scen, engine="libcosim", **base),
            "jacobi": simulate(scen, scheme="jacobi", **base)}
    n = int(round(stop_time / scen.step_size))
    for name, r in runs.items():
        assert r.ok and r.steps == n, (name, r.failure)
    return runs


def test_ecos_libcosim_and_our_jacobi_give_the_same_plant_x(fmu_dir, ecos_runs):
    runs = _three(scenario.load("ch2-p2p-sdcarc"), fmu_dir, 2.0)
    x = {name: r["plant.x"] for name, r in runs.items()}
    d = {name: float(np.max(np.abs(x[name] - x["jacobi"]))) for name in ("ecos", "libcosim")}
    print(f"max |x_tool - x_jacobi| over 2 s: {d}")
    assert max(d.values()) <= 1e-9
    # ecos applied every binding: with the .ssd's noise and ripple and the scenario's law, the final u is
    # libcosim's; ecos without the set's name runs every default (0.055 V here)
    u = {name: r["controller.u"][-1] for name, r in runs.items()}
    assert u["ecos"] == u["libcosim"] and abs(u["ecos"] - (-0.628)) < 1e-3, u


def test_tools_apply_retyped_values_signals_and_linear_transformations(fmu_dir, ecos_runs, tmp_path):
    """Everything an archive can hold beyond plain bindings, applied by both tools as by our master: an
    integer given for a Real parameter (libcosim skips an ssv:Integer bound to a Real), a signal
    component (the 1 V disturbance moved to 0.2 s), a LinearTransformation (scale and offset of x_meas)."""
    system = scenario.load("ch2-p2p-sdcarc").system_path.read_text().replace(
        '<ssd:Connection startElement="plant" startConnector="x_meas" endElement="controller" endConnector="x_meas"/>',
        '<ssd:Connection startElement="plant" startConnector="x_meas" endElement="controller" endConnector="x_meas">'
        '<ssc:LinearTransformation factor="1.01" offset="0.001"/></ssd:Connection>')
    path = tmp_path / "lt.ssd"
    path.write_text(system)
    scen = dataclasses.replace(scenario.load("ch2-p2p-dist1v-sdcarc"), system_path=path)
    scen = scen.set("plant.m", 4).set("signal.plant.u_dist.times.1", 0.2)

    archive = export_ssp(scen, tmp_path / "x.ssp", stop_time=0.5, fmu_dir=fmu_dir)
    root = etree.fromstring(zipfile.ZipFile(archive).read("SystemStructure.ssd"))
    m = root.find(".//ssd:Component[@name='plant']//ssv:Parameter[@name='m']", ssp.NS)
    assert m.find("ssv:Real", ssp.NS).get("value") == "4.0"

    runs = _three(scen, fmu_dir, 0.5)
    x = {name: r["plant.x"] for name, r in runs.items()}
    assert np.array_equal(x["ecos"], x["jacobi"]) and np.array_equal(x["libcosim"], x["jacobi"])
    plain = simulate(scenario.load("ch2-p2p-sdcarc"), scheme="jacobi", stop_time=0.5, fmu_dir=fmu_dir,
                     plot=False)
    assert np.max(np.abs(plain["plant.x"] - x["jacobi"])) > 1e-4  # the edits matter


def test_ecos_engine_refuses_a_scheme():
    with pytest.raises(scenario.ConfigurationError, match="engine 'ecos' runs the exported FMUs"):
        scenario.RunOptions(engine="ecos", scheme="jacobi")


def test_ecos_without_libtbb_says_what_to_run(tmp_path):
    import ctypes.util

    if ctypes.util.find_library("tbb") == ecos.TBB_SONAME:
        pytest.skip("libtbb.so.12 is installed system-wide here: ecos finds it whatever was fetched")
    why = ecos.unavailable(tmp_path)
    assert why is not None and "libtbb.so.12 (Debian's libtbb12)" in why and "make ecos" in why
