"""The FMUs run in a native (non-Python) FMI host, through the launcher of :mod:`fmubuild.launcher`.

``tests/native/host.c`` is compiled here with the system C compiler; it dlopen()s each FMU binary
``RTLD_LOCAL`` like FMI Library based tools and libcosim, and is run with an empty environment, so
nothing (PATH, PYTHONHOME, a virtualenv) helps Python start. The same fixed-step program is run in
process through fmpy and must give the same numbers bit for bit; the closed loop must also equal the in-process core oracle of ``conftest``.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fmubuild import build, launcher, toolchain
from conftest import H
from helpers import Program, value_reference

pytestmark = pytest.mark.fmu

HOST_SRC = Path(__file__).resolve().parents[1] / "native" / "host.c"


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """Built FMUs, unzipped: name -> (directory, model description)."""
    dest = tmp_path_factory.mktemp("fmus")
    out = {}
    for fmu in build.build_isolated(dest):
        d = extract(str(fmu), str(dest / fmu.stem))
        out[fmu.stem] = (Path(d), read_model_description(d))
    return out


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    exe = tmp_path_factory.mktemp("host") / "host"
    subprocess.run(["gcc", "-O1", *launcher.WARNINGS, f"-I{launcher.NATIVE / 'fmi2'}", "-o", str(exe),
                    str(HOST_SRC), "-ldl"], check=True)
    return exe


def test_the_launcher_is_the_only_native_binary(fmus):
    for name, (d, md) in fmus.items():
        lib = d / "binaries" / "linux64"
        mid = md.coSimulation.modelIdentifier
        assert sorted(p.name for p in lib.glob("*.so")) == [f"{mid}.so"], name
        # the launcher carries no Python dependency of its own (loadable by any host) and no C++ runtime
        nm = subprocess.run(["nm", "-D", "--undefined-only", str(lib / f"{mid}.so")],
                            capture_output=True, text=True, check=True).stdout
        assert " Py" not in nm and "_Py" not in nm and "GLIBCXX" not in nm and "CXXABI" not in nm, nm
        versions = {tuple(map(int, v.split("."))) for v in re.findall(r"@GLIBC_([0-9.]+)", nm)}
        assert max(versions) <= toolchain.GLIBC_FLOOR, sorted(versions)


def test_plant_open_loop_in_native_host(fmus, host):
    """Constant voltage: the stage accelerates one way, and the native and fmpy numbers agree exactly."""
    prog = Program(fmus, ["Plant"]).set("Plant", "u", 1.0).print().step("Plant").out("Plant", "x") \
        .out("Plant", "v").out("Plant", "x_meas")
    n = 500
    native_rows = prog.run_native(host, H, n)
    assert native_rows.shape == (n, 4)
    t, x, v, x_meas = native_rows.T
    np.testing.assert_allclose(t, np.arange(n) * H, rtol=0, atol=1e-15)
    assert np.all(np.isfinite(native_rows))
    assert v[-1] > 0 and x[-1] > 1e-5, "1 V must drive the stage forward"
    assert np.all(np.diff(x[n // 10:]) > 0), "position must increase once moving"
    assert np.max(np.abs(x_meas - x)) <= 1e-6, "encoder quantization is 1 µm"
    np.testing.assert_array_equal(native_rows, prog.run_fmpy(H, n))


def test_closed_loop_of_three_fmus_in_native_host(fmus, host, core_loop):
    """Plant, trajectory and controller in one native process equal the in-process core oracle."""
    n = 1000
    prog = Program(fmus, ["Plant", "Trajectory", "Controller"])
    for src, svar, dvar in [("Plant", "x_meas", "x_meas"), ("Trajectory", "x_d", "x_d"),
                            ("Trajectory", "v_d", "v_d"), ("Trajectory", "a_d", "a_d"),
                            ("Plant", "v", "v_true")]:
        prog.copy(src, svar, "Controller", dvar)
    prog.step("Controller").copy("Controller", "u", "Plant", "u").print() \
        .step("Plant").step("Trajectory")
    for fmu, var in [("Plant", "x"), ("Trajectory", "x_d"), ("Controller", "u"), ("Controller", "z1")]:
        prog.out(fmu, var)
    rows = prog.run_native(host, H, n)
    oracle = core_loop(stop_time=n * H)
    for col, key in enumerate(["t", "x", "x_d", "u", "z1"]):
        np.testing.assert_array_equal(rows[:, col], oracle[key], err_msg=key)
    assert np.max(np.abs(rows[:, 2])) > 0, "the reference must move in the default scenario"


def test_fmu_instantiated_repeatedly_in_one_process(fmus):
    """Instances of one FMU side by side in one process share the script module and give the same numbers."""
    d, md = fmus["Trajectory"]
    live = []
    for i in range(3):
        s = FMU2Slave(guid=md.guid, unzipDirectory=str(d), instanceName=f"T{i}",
                      modelIdentifier=md.coSimulation.modelIdentifier)
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        s.doStep(currentCommunicationPoint=0.0, communicationStepSize=H)
        live.append((s, s.getReal([value_reference(md, "x_d")])[0]))
    assert len({x for _, x in live}) == 1, "identical instances must give identical outputs"
    for s, _ in live:
        s.terminate()
        s.freeInstance()


#: what a receiving machine must have for the bundled runtime (the README's "Platforms"): no C++ runtime
C_RUNTIME = ("libc.so.6", "libm.so.6", "libz.so.1", "libpthread.so.0", "libdl.so.2", "libutil.so.1", "librt.so.1")


@pytest.fixture(scope="module")
def no_python_root(tmp_path_factory, fmus):
    """A chroot with the dynamic loader and the C runtime libraries only: no Python, no libpython."""
    if os.geteuid() != 0 or (shutil.which("chroot") is None and not Path("/usr/sbin/chroot").exists()):
        pytest.skip("chroot needs root")
    if not any((d / "binaries" / "linux64" / "python").is_dir() for d, _ in fmus.values()):
        pytest.skip("the FMUs carry no runtime (make runtime was not run)")
    root = tmp_path_factory.mktemp("nopython")
    libdir = Path("/lib/x86_64-linux-gnu")
    (root / "lib" / "x86_64-linux-gnu").mkdir(parents=True)
    (root / "lib64").mkdir()
    for lib in C_RUNTIME:
        shutil.copy2((libdir / lib).resolve(), root / "lib" / "x86_64-linux-gnu" / lib)
    shutil.copy2(Path("/lib64/ld-linux-x86-64.so.2").resolve(), root / "lib64" / "ld-linux-x86-64.so.2")
    (root / "tmp").mkdir()
    return root


@pytest.mark.slow
@pytest.mark.parametrize("name", ["Plant", "Trajectory", "Controller", "Estimator", "Signal"])
def test_every_fmu_alone_without_any_python_equals_fmpy(fmus, host, no_python_root, name):
    prog = Program.alone(fmus, name)
    n = 400
    np.testing.assert_array_equal(prog.run_chroot(no_python_root, host, H, n), prog.run_fmpy(H, n))


@pytest.mark.slow
def test_closed_loop_of_four_fmus_without_any_python_equals_fmpy(fmus, host, no_python_root):
    n = 1000
    prog = Program.closed_loop(fmus)
    rows = prog.run_chroot(no_python_root, host, H, n)
    np.testing.assert_array_equal(rows, prog.run_fmpy(H, n))
    assert np.ptp(rows[:, 4]) > 0, "the estimate must move in this loop"


@pytest.mark.slow
def test_an_fmu_without_a_usable_runtime_says_so_in_one_fatal_line(fmus, host, no_python_root, tmp_path):
    d, md = fmus["Controller"]
    broken = no_python_root / tmp_path.relative_to("/") / "Controller"
    shutil.copytree(d, broken, symlinks=True)
    shutil.rmtree(broken / "binaries" / "linux64" / "python")
    shutil.copy2(host, no_python_root / "host")
    mid = md.coSimulation.modelIdentifier
    inside = Path("/") / broken.relative_to(no_python_root)
    res = subprocess.run([shutil.which("chroot") or "/usr/sbin/chroot", str(no_python_root), "/host", repr(H), "1",
                          "fmu", "Controller", str(inside / "binaries" / "linux64" / f"{mid}.so"),
                          (inside / "resources").as_uri(), md.guid], env={}, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode != 0
    fatal = [line for line in res.stderr.splitlines() if "logStatusFatal" in line]
    assert len(fatal) == 1, res.stderr
    assert "no usable Python runtime" in fatal[0] and "Remedy:" in fatal[0] and "glibc" in fatal[0]


def test_an_archive_variant_runs_its_own_defaults_in_the_native_host(fmus, host, tmp_path):
    """A Plant variant as an exported archive holds it (LuGre friction, force noise, ripple as its own
    defaults, its own GUID) in the C host with an empty environment, nothing set but u = 0: the launcher
    takes the variant's GUID, the bundled runtime applies its defaults resource, and the numbers are fmpy's
    of the same variant, not the built plant's."""
    from orchestrate.variant import write_variant

    values = {"friction_model": "lugre", "force_noise_std": 1.0, "noise_seed": 3, "cogging_amplitude": 21.87}
    fmu = tmp_path / "PlantV.fmu"
    write_variant(fmus["Plant"][0].parent / "Plant.fmu", fmu, values)
    d = extract(str(fmu), str(tmp_path / "PlantV"))
    both = {"Plant": (Path(d), read_model_description(d))}
    assert both["Plant"][1].guid != fmus["Plant"][1].guid
    prog = Program(both, ["Plant"]).set("Plant", "u", 0.0).print().step("Plant").out("Plant", "x") \
        .out("Plant", "F_fric")
    n = 500
    native_rows = prog.run_native(host, H, n)
    np.testing.assert_array_equal(native_rows, prog.run_fmpy(H, n))
    built = Program(fmus, ["Plant"]).set("Plant", "u", 0.0).print().step("Plant").out("Plant", "x") \
        .out("Plant", "F_fric").run_native(host, H, n)
    assert np.max(np.abs(native_rows[:, 1] - built[:, 1])) > 1e-7
    assert not np.array_equal(native_rows[:, 2], built[:, 2])
