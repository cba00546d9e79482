"""OSP libcosim runs our FMUs from a hand-written SSP (``orchestrate.libcosim.run_ssp``).

The .ssp holds the three FMUs in the standard loop (trajectory -> controller, plant.x_meas ->
controller, controller.u -> plant.u) with two inline parameter bindings. The libcosim result must equal,
bit for bit, a Jacobi co-simulation of the same FMUs done here through fmpy with the same parameters: that
checks that the bindings are applied and that libcosim's fixed-step algorithm is Jacobi.
"""
from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libcosimpy")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

from fmubuild import build  # noqa: E402

from orchestrate.libcosim import LibcosimError, run_ssp  # noqa: E402

pytestmark = pytest.mark.fmu

H = 1.0 / 2500.0
#: (start component, connector, end component, connector)
CONNECTIONS = [
    ("Trajectory", "x_d", "Controller", "x_d"),
    ("Trajectory", "v_d", "Controller", "v_d"),
    ("Trajectory", "a_d", "Controller", "a_d"),
    ("Plant", "x_meas", "Controller", "x_meas"),
    ("Controller", "u", "Plant", "u"),
]
#: component -> {parameter: value} bound inline in the .ssd
BINDINGS = {"Trajectory": {"distance": 0.05, "dwell": 0.2}, "Controller": {"pid.Kp": 300000.0}}


def _ssd(components, step_annotation: float | None) -> str:
    conns = {c: [] for c in components}
    for s, sc, e, ec in CONNECTIONS:
        conns[s].append((sc, "output"))
        conns[e].append((ec, "input"))
    elems = []
    for c in components:
        connectors = "".join(f'<ssd:Connector name="{n}" kind="{k}"><ssc:Real/></ssd:Connector>'
                             for n, k in conns[c])
        binding = ""
        if c in BINDINGS:
            params = "".join(f'<ssv:Parameter name="{n}"><ssv:Real value="{v!r}"/></ssv:Parameter>'
                             for n, v in BINDINGS[c].items())
            binding = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
                       f'<ssv:ParameterSet version="1.0" name="{c}_params"><ssv:Parameters>{params}'
                       '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>'
                       '</ssd:ParameterBindings>')
        elems.append(f'<ssd:Component name="{c}" source="resources/{c}.fmu" type="application/x-fmu-sharedlibrary">'
                     f'<ssd:Connectors>{connectors}</ssd:Connectors>{binding}</ssd:Component>')
    links = "".join(f'<ssd:Connection startElement="{s}" startConnector="{sc}" endElement="{e}" '
                    f'endConnector="{ec}"/>' for s, sc, e, ec in CONNECTIONS)
    annotation = ""
    if step_annotation is not None:
        annotation = ('<ssd:Annotations><ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>'
                      f'<osp:FixedStepAlgorithm baseStepSize="{step_annotation!r}"/></osp:Algorithm>'
                      '</ssc:Annotation></ssd:Annotations>')
    return f'''<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription name="loop" version="1.0"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
    xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations">
  <ssd:System name="loop"><ssd:Elements>{"".join(elems)}</ssd:Elements>
    <ssd:Connections>{links}</ssd:Connections></ssd:System>
  <ssd:DefaultExperiment startTime="0.0" stopTime="1.0">{annotation}</ssd:DefaultExperiment>
</ssd:SystemStructureDescription>
'''


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    dest = tmp_path_factory.mktemp("fmus")
    return {f.stem: f for f in build.build_isolated(dest)}


def _ssp(path, built, step_annotation=None):
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", _ssd(list(built), step_annotation))
        for name, fmu in built.items():
            z.write(fmu, f"resources/{name}.fmu")
    return path


def _jacobi_fmpy(built, tmp_path, n, h):
    """Reference: every component steps from t_k on inputs copied from outputs at t_k (Initialization
    Mode's outputs propagated before the first step, as libcosim does).

    Times as libcosim computes them: t_k from an integer count of nanoseconds, and the step size as
    the difference t_{k+1} - t_k of those doubles (so that t_k + h_k lands on t_{k+1}).
    """
    h_ns = round(h * 1e9)
    slaves, mds = {}, {}
    for name, fmu in built.items():
        d = extract(str(fmu), str(tmp_path / name))
        md = mds[name] = read_model_description(d)
        s = slaves[name] = FMU2Slave(guid=md.guid, unzipDirectory=d, instanceName=name,
                                     modelIdentifier=md.coSimulation.modelIdentifier)
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        vrs = {v.name: v.valueReference for v in md.modelVariables}
        for p, v in BINDINGS.get(name, {}).items():
            s.setReal([vrs[p]], [v])
    vr = {n_: {v.name: v.valueReference for v in md.modelVariables} for n_, md in mds.items()}
    links = [(slaves[s], vr[s][sc], slaves[e], vr[e][ec]) for s, sc, e, ec in CONNECTIONS]

    def transfer():
        values = [src.getReal([svr])[0] for src, svr, _, _ in links]
        for (_, _, dst, dvr), v in zip(links, values):
            dst.setReal([dvr], [v])

    # libcosim propagates the outputs read in Initialization Mode along the connections, once per component
    for _ in slaves:
        transfer()
    for s in slaves.values():
        s.exitInitializationMode()

    rows = {"Plant.x": [], "Trajectory.x_d": [], "Controller.u": []}

    def sample():
        for key in rows:
            c, var = key.split(".")
            rows[key].append(slaves[c].getReal([vr[c][var]])[0])

    # libcosim reads (and its observer samples) the outputs right after each step, and sets the inputs
    # copied from them at the start of the next: a feed-through output is sampled before that set
    sample()
    for k in range(n):
        for s in slaves.values():
            t0, t1 = k * h_ns / 1e9, (k + 1) * h_ns / 1e9
            s.doStep(currentCommunicationPoint=t0, communicationStepSize=t1 - t0)
        sample()
        transfer()
    for s in slaves.values():
        s.terminate()
        s.freeInstance()
    return {k: np.array(v) for k, v in rows.items()}


SIGNALS = [("Plant", "x"), ("Trajectory", "x_d"), ("Controller", "u")]


def test_libcosim_runs_the_loop_jacobi_with_bindings(built, tmp_path):
    n = 2500
    res = run_ssp(_ssp(tmp_path / "loop.ssp", built), stop_time=n * H, step_size=H, signals=SIGNALS)
    np.testing.assert_allclose(res["t"], np.arange(n + 1) * H, rtol=0, atol=1e-9)
    x_d, x = res["Trajectory.x_d"], res["Plant.x"]
    assert np.max(x_d) == pytest.approx(BINDINGS["Trajectory"]["distance"], abs=1e-12), \
        "the inline ParameterSet must set Trajectory.distance"
    assert abs(x[-1] - x_d[-1]) < 1e-3 and np.max(np.abs(x)) > 0.04, "the loop must track the move"
    ref = _jacobi_fmpy(built, tmp_path, n, H)
    for key, values in ref.items():
        np.testing.assert_array_equal(res[key], values, err_msg=key)


def test_step_size_comes_from_osp_annotation_or_caller(built, tmp_path):
    """libcosim reads the step size from osp:FixedStepAlgorithm only; the caller's step size wins."""
    from libcosimpy.CosimExecution import CosimExecution

    annotated = _ssp(tmp_path / "annotated.ssp", built, step_annotation=2 * H)
    execution = CosimExecution.from_ssp_file(str(annotated))
    assert execution.step(3)
    assert execution.status().current_time == 3 * round(2 * H * 1e9)
    res = run_ssp(annotated, stop_time=100 * H, step_size=H, signals=[("Trajectory", "x_d")])
    np.testing.assert_allclose(np.diff(res["t"]), H, rtol=1e-9)


def test_unknown_signal_is_refused(built, tmp_path):
    ssp = _ssp(tmp_path / "loop.ssp", built)
    with pytest.raises(ValueError, match="no real variable 'nope'"):
        run_ssp(ssp, stop_time=10 * H, step_size=H, signals=[("Plant", "nope")])
    with pytest.raises(ValueError, match="multiple of step_size"):
        run_ssp(ssp, stop_time=1.5 * H, step_size=H, signals=[("Plant", "x")])
    assert issubclass(LibcosimError, RuntimeError)


def test_native_libcosim_host_runs_the_python_fmus(built, tmp_path):
    """libcosim in a C program with an empty environment: the FMUs bring Python in through the launcher."""
    import libcosimpy

    libdir = Path(libcosimpy.__file__).resolve().parent / "libcosimc"
    exe = tmp_path / "cosim_host"
    subprocess.run(["gcc", "-O1", "-Wall", "-Werror", "-o", str(exe),
                    str(Path(__file__).resolve().parents[1] / "native" / "cosim_host.c"),
                    f"-L{libdir}", "-lcosimc", f"-Wl,-rpath,{libdir}"], check=True)
    ssp = _ssp(tmp_path / "loop.ssp", built)
    n = 1250
    vrs = {c: {v.name: v.valueReference for v in read_model_description(str(built[c])).modelVariables}
           for c, _ in SIGNALS}
    args = [str(exe), str(ssp), str(round(H * 1e9)), str(round(n * H * 1e9))]
    for c, var in SIGNALS:
        args += [c, str(vrs[c][var])]
    res = subprocess.run(args, env={}, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    native = {f"{c}.{var}": float(line.split()[2])
              for (c, var), line in zip(SIGNALS, res.stdout.splitlines())}
    in_python = run_ssp(ssp, stop_time=n * H, step_size=H, signals=SIGNALS)
    for key, value in native.items():
        assert value == in_python[key][-1], key
    assert abs(native["Plant.x"] - native["Trajectory.x_d"]) < 1e-3
