"""OMSimulator (OpenModelica's co-simulation tool) as a host of every FMU alone and of the exported archives.

OMSimulator is not installed by this project: the tests run where ``OMSIMULATOR`` names its executable or
``OMSimulator`` is on PATH, and skip with that reason elsewhere.
"""
from __future__ import annotations

import subprocess
import zipfile

import numpy as np
import pytest
from lxml import etree

from fmus.registry import FMUS
from orchestrate import omsimulator, scenario, ssp
from orchestrate.api import export_ssp, simulate

pytestmark = pytest.mark.fmu


@pytest.fixture(scope="module")
def oms():
    why = omsimulator.unavailable()
    if why is not None:
        pytest.skip(f"OMSimulator cannot run here: {why}")
    return omsimulator.executable()


@pytest.mark.parametrize("name", sorted(FMUS))
def test_every_fmu_alone_runs_to_the_stop_time(fmu_dir, oms, tmp_path, name):
    """``OMSimulator X.fmu --mode=cs --stopTime=1 --stepSize=0.0004``: its master forms t += h and cuts the
    last step to 4.5e-14 s; every FMU takes every step (no error, no discarded step) up to t = 1 s."""
    result = tmp_path / "r.mat"
    p = subprocess.run([str(oms), str(fmu_dir / f"{name}.fmu"), "--mode=cs", "--stopTime=1", "--stepSize=0.0004",
                        f"--resultFile={result}", f"--tempDir={tmp_path}"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    log = p.stdout + p.stderr
    assert p.returncode == 0, log
    assert "error" not in log.lower() and "discard" not in log.lower(), log
    t = np.unique(omsimulator.read_mat4(result)["time"])
    assert t[0] == 0.0 and t[-1] == 1.0 and len(t) == 2502, (len(t), t[-3:])  # t0, 2500 steps, the cut one


def test_the_archive_carries_omsimulators_annotation(fmu_dir, tmp_path):
    archive = export_ssp(scenario.load("ch2-p2p-sdcarc"), tmp_path / "a.ssp", stop_time=0.2, fmu_dir=fmu_dir)
    root = etree.fromstring(zipfile.ZipFile(archive).read("SystemStructure.ssd"))
    anns = root.findall("ssd:System/ssd:Annotations/ssc:Annotation", ssp.NS)
    assert [a.get("type") for a in anns] == [ssp.OMS_ANNOTATION]  # OMSimulator reads the first one only
    master = anns[0].find("oms:Annotations/oms:SimulationInformation/oms:FixedStepMaster", ssp.NS)
    assert master.get("description") == "oms-ma" and float(master.get("stepSize")) == 0.0004
    osp = root.find(f"ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation[@type='{ssp.STEP_ANNOTATION}']", ssp.NS)
    assert osp is not None  # libcosim's, where it reads it


def test_the_closed_loop_initializes_without_an_algebraic_loop(fmu_dir, oms, tmp_path):
    """The InitialUnknowns list their dependencies: the plant's outputs at t0 depend on no input, so
    OMSimulator sees no loop plant -> controller -> plant at initialization."""
    archive = export_ssp(scenario.load("ch2-p2p-sdcarc"), tmp_path / "a.ssp", stop_time=0.2, fmu_dir=fmu_dir)
    p = subprocess.run([str(oms), str(archive), "--stopTime=0.2", f"--resultFile={tmp_path / 'r.mat'}",
                        f"--tempDir={tmp_path}"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    log = p.stdout + p.stderr
    assert p.returncode == 0 and "Result file" in log, log
    assert "alg. loop" not in log.lower(), log


def test_an_archive_whose_string_binding_omsimulator_would_drop_is_refused(fmu_dir, oms, tmp_path):
    """OMSimulator drops ssv:String bindings: an archive whose FMU defaults to another value than its
    binding would run another system, and is refused before the run, naming the binding."""
    archive = export_ssp(scenario.load("ch2-p2p-sdcarc"), tmp_path / "a.ssp", stop_time=0.2, fmu_dir=fmu_dir)
    with zipfile.ZipFile(archive) as zf:
        files = {n: zf.read(n) for n in zf.namelist()}
    files["SystemStructure.ssd"] = files["SystemStructure.ssd"].replace(b'<ssv:String value="sdcarc"/>',
                                                                        b'<ssv:String value="darc"/>')
    edited = tmp_path / "edited.ssp"
    with zipfile.ZipFile(edited, "w") as zf:
        for n, data in files.items():
            zf.writestr(n, data)
    with pytest.raises(omsimulator.OMSimulatorError, match=r"would run each FMU's own default instead of "
                                                           r"controller.law = 'darc'"):
        omsimulator.run_ssp(edited, 0.2, 0.0004, [("plant", "x")])


@pytest.mark.parametrize("name", ["ch2-p2p-sdcarc", "ch3-p2p-mass-a"])
def test_the_exported_archive_runs_unchanged_as_our_gauss_seidel(fmu_dir, oms, tmp_path, name):
    """``--engine omsimulator`` runs the exported archive as it is; plant.x and u equal our Gauss–Seidel run
    bit for bit
    (OMSimulator's master steps every component, then sets the inputs in dependency order) over 2 s. It
    drops the archive's ssv:String bindings (law, friction model, estimator method): the archive's FMUs
    carry the scenario's values as their own defaults."""
    scen = scenario.load(name)
    base = dict(stop_time=2.0, fmu_dir=fmu_dir, plot=False)
    om = simulate(scen, engine="omsimulator", **base)
    gs = simulate(scen, **base)
    assert om.ok and gs.ok and om.steps == gs.steps == 5000, om.failure
    for s in ("plant.x", "controller.u"):
        assert np.array_equal(om[s], gs[s]), (name, s, float(np.max(np.abs(om[s] - gs[s]))))


def test_the_engine_runs_an_archive_whose_string_values_are_the_fmus_defaults(fmu_dir, oms):
    """Every String value at the FMUs' own defaults (PID on a Coulomb–viscous stage): what OMSimulator runs
    whatever it drops, bit for bit our Gauss–Seidel run in plant.x and controller.u at every row."""
    scen = scenario.load("ch2-p2p-pid").set("plant.friction_model", "coulomb_viscous")
    base = dict(stop_time=2.0, fmu_dir=fmu_dir, plot=False)
    om = simulate(scen, engine="omsimulator", **base)
    gs = simulate(scen, **base)
    assert om.ok and gs.ok and om.steps == gs.steps == 5000, om.failure
    for name in ("plant.x", "controller.u"):
        assert np.array_equal(om[name], gs[name]), (name, float(np.max(np.abs(om[name] - gs[name]))))


def test_a_step_other_than_the_archives_is_refused(fmu_dir, oms, tmp_path):
    archive = export_ssp(scenario.load("ch2-p2p-sdcarc"), tmp_path / "a.ssp", stop_time=0.2, fmu_dir=fmu_dir)
    with pytest.raises(ValueError, match="OMSimulator steps by the archive's step, 0.0004 s"):
        omsimulator.run_ssp(archive, 0.2, 0.0002, [("plant", "x")])


def test_without_omsimulator_the_engine_says_where_it_is_looked_for(monkeypatch, tmp_path):
    monkeypatch.setenv(omsimulator.ENV, str(tmp_path / "none"))
    assert omsimulator.unavailable() == f"{omsimulator.ENV} = {str(tmp_path / 'none')!r} is not an executable file"
    from orchestrate.cosim import ConfigurationError

    with pytest.raises(ConfigurationError, match="engine 'omsimulator': OMSIMULATOR = "):
        simulate(scenario.load("ch2-p2p-sdcarc"), engine="omsimulator", stop_time=0.2)
