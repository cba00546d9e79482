"""Our master against the SSP tools on the same exported SSP: OSP libcosim and ecos (both step Jacobi)."""
import dataclasses
import zipfile
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from helpers import unbound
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
    # ecos applied every binding: with the .ssd's noise and ripple and the scenario's law, u is ours at every
    # row, also u(T) (ecos sets the inputs and reads after its last step, as our row N does); libcosim reads
    # the controller after its step, before the inputs are set: its row k + 1 is our row k. Without the
    # set's name ecos applies no binding and runs the FMUs' own defaults, which in an exported archive are
    # the scenario's values (test_tools_run_the_archive_without_its_bindings_as_with_them).
    u = {name: r["controller.u"] for name, r in runs.items()}
    assert np.array_equal(u["ecos"], u["jacobi"]) and abs(u["ecos"][-1] - (-0.628)) < 1e-3, u["ecos"][-1]
    assert np.array_equal(u["libcosim"][1:], u["jacobi"][:-1])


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


ENUM_MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="EnumProbe" guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}">
  <CoSimulation modelIdentifier="enumprobe"/>
  <TypeDefinitions><SimpleType name="Mode"><Enumeration><Item name="one" value="1"/><Item name="two" value="2"/>
    <Item name="three" value="3"/></Enumeration></SimpleType></TypeDefinitions>
  <ModelVariables>
    <ScalarVariable name="mode" valueReference="0" causality="parameter" variability="fixed" initial="exact">
      <Enumeration declaredType="Mode" start="1"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="1" causality="output" variability="discrete" initial="calculated">
      <Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="2" dependencies=""/></Outputs></ModelStructure>
</fmiModelDescription>
"""


def _enum_system(tmp_path):
    """A one-component .ssd around the C probe FMU of tests/native/enum_probe.c, binding mode = 2."""
    import shutil
    import subprocess

    from fmubuild import launcher

    if shutil.which("gcc") is None:
        pytest.skip("no gcc: the probe FMU cannot be compiled")
    so = tmp_path / "enumprobe.so"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-Wall", "-Werror", f"-I{launcher.SOURCE.parent / 'fmi2'}",
                    "-o", str(so), str(Path(__file__).resolve().parents[1] / "native" / "enum_probe.c")], check=True)
    (tmp_path / "resources").mkdir()
    with zipfile.ZipFile(tmp_path / "resources" / "EnumProbe.fmu", "w") as z:
        z.writestr("modelDescription.xml", ENUM_MD)
        z.write(so, "binaries/linux64/enumprobe.so")
    path = tmp_path / "enum.ssd"
    path.write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n<ssd:SystemStructureDescription '
        'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
        'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
        'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" version="1.0" name="e">'
        '<ssd:System name="e"><ssd:Elements><ssd:Component name="e" source="resources/EnumProbe.fmu" '
        'type="application/x-fmu-sharedlibrary"><ssd:Connectors><ssd:Connector name="y" kind="output"><ssc:Real/>'
        '</ssd:Connector></ssd:Connectors><ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
        '<ssv:ParameterSet version="1.0" name="p"><ssv:Parameters><ssv:Parameter name="mode">'
        '<ssv:Integer value="2"/></ssv:Parameter></ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues>'
        '</ssd:ParameterBinding></ssd:ParameterBindings></ssd:Component></ssd:Elements></ssd:System>'
        '<ssd:DefaultExperiment startTime="0" stopTime="0.0012"/></ssd:SystemStructureDescription>')
    return path


def test_export_warns_by_name_of_a_value_the_tools_do_not_apply(tmp_path, caplog, ecos_runs, fmu_dir):
    """An FMI Enumeration parameter: our master applies mode = 2, libcosim and ecos run the start value 1
    (written as ssv:Enumeration instead, libcosim fails and ecos refuses the archive). The export says so,
    naming it, in the API (the orchestrate logger) and on the command line; a bundled scenario exports
    without a warning."""
    import subprocess
    import sys

    from orchestrate import libcosim

    path = _enum_system(tmp_path)
    h, stop = 0.0004, 0.0012
    with caplog.at_level("WARNING", logger="orchestrate"):
        archive = export_ssp(path, tmp_path / "e.ssp", stop_time=stop)
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warned) == 1 and "component 'e': parameter 'mode' = 2 is an FMI Enumeration" in warned[0], warned

    assert list(simulate(path, stop_time=stop, record_all=True, plot=False)["e.y"]) == [2.0] * 4
    assert list(libcosim.run_ssp(archive, stop, h, [("e", "y")])["e.y"]) == [1.0] * 4
    assert list(ecos.run_ssp(archive, stop, h, [("e", "y")])["e.y"]) == [1.0] * 4

    cli = subprocess.run([sys.executable, "-m", "orchestrate.cli", "export", str(path), "--out",
                          str(tmp_path / "cli.ssp"), "--stop-time", str(stop)], capture_output=True, text=True)
    assert cli.returncode == 0, cli.stderr
    assert "WARNING orchestrate: export: component 'e': parameter 'mode' = 2 is an FMI Enumeration" in cli.stderr

    caplog.clear()
    with caplog.at_level("WARNING", logger="orchestrate"):
        export_ssp("ch2-p2p-dist1v-sdcarc", tmp_path / "ch2.ssp", stop_time=1.0, fmu_dir=fmu_dir)
    assert not caplog.records


@pytest.mark.parametrize("name, params", [("ch3-p2p-mass-a", {}), ("ch2-p2p-sdcarc", {"plant": {"x0": 0.01}})])
def test_libcosim_starts_from_the_same_initial_values_as_our_jacobi(fmu_dir, name, params):
    """libcosim propagates outputs read in Initialization Mode before its first step; our master reads the
    feed-through outputs at t0 from the initial values too. Rows 0 and 1 agree exactly: every output of the
    plant and trajectory (and estimator), and the controller's row 0; libcosim samples the controller
    after its step, so its row k + 1 holds the command of t_k, our row k."""
    from orchestrate.cosim.plan import build_plan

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


def test_tools_run_the_archive_without_its_bindings_as_with_them(fmu_dir, ecos_runs, tmp_path):
    """The archive's FMUs carry the scenario's values as their own defaults: with every ParameterBindings
    element removed (what a tool that applies none of them sees), ecos and libcosim give plant.x and u of
    the bound archive bit for bit: SDCARC on the LuGre stage with noise and ripple, u(T) = -0.628 V, not
    the defaults' PID on the ideal plant."""
    from orchestrate import libcosim
    archive = export_ssp("ch2-p2p-sdcarc", tmp_path / "x.ssp", stop_time=2.0, fmu_dir=fmu_dir)
    bare = unbound(archive, tmp_path / "bare.ssp")
    signals = [("plant", "x"), ("controller", "u")]
    for tool in (ecos, libcosim):
        with_b, without_b = (tool.run_ssp(a, 2.0, 0.0004, signals) for a in (archive, bare))
        for s in ("plant.x", "controller.u"):
            assert np.array_equal(with_b[s], without_b[s]), (tool.__name__, s)
        assert abs(without_b["controller.u"][-1] - (-0.628)) < 1e-3, (tool.__name__, without_b["controller.u"][-1])
