"""What an FMU ships: the modules its core and the adapter run, nothing of the build, of offline tools or
of another component; and FMUs carrying different parts of the package still run side by side."""
from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from fmpy import extract

import fmus
from fmubuild.build import KERNEL_SUFFIX, adapter_script, shipped_names
from fmubuild.rename import rename_package
from fmus.registry import FMUS

pytestmark = pytest.mark.fmu

#: component package of each FMU's core (fmus/<component>/...)
COMPONENTS = {name: entry.core.split(":")[0].split(".")[1] for name, entry in FMUS.items()}
#: host-side code that must never end up in an FMU (paths inside the package, or anywhere)
HOST_ONLY = ("build.py", "native.py", "native/", "launcher.c", "identification", "registry.py")
HOST_ONLY_PYTHONFMU = ("pythonfmu/deploy.py", "pythonfmu/csvbuilder.py", "pythonfmu/__main__.py")


def _names(fmu_dir, name):
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
        return z.namelist()


def _package(names):
    """The FMU's renamed copy of the package: the one folder ``resources/fmus_<tag>/``."""
    (package,) = {n.split("/")[1] for n in names if n.startswith("resources/fmus_") and n.count("/") > 1}
    return package


@pytest.mark.parametrize("name", list(FMUS))
def test_an_fmu_ships_only_its_own_runtime(fmu_dir, name):
    names = _names(fmu_dir, name)
    package = _package(names)
    inside = [n[len(f"resources/{package}/"):] for n in names if n.startswith(f"resources/{package}/")]
    assert not [n for n in inside if any(n.startswith(h) or f"/{h}" in n for h in HOST_ONLY)]
    assert not [n for n in names if any(h in n for h in HOST_ONLY_PYTHONFMU) or n.startswith("resources/fmus/")]
    others = {c for n, c in COMPONENTS.items() if c != COMPONENTS[name]}
    assert not [n for n in inside if n.split("/")[0] in others]
    core_module = "/".join(FMUS[name].core.split(":")[0].split(".")[1:]) + ".py"
    assert core_module in inside and "__init__.py" in inside
    assert "resources/pythonfmu/fmi2slave.py" in names
    assert stat.S_IMODE((fmu_dir / f"{name}.fmu").stat().st_mode) == 0o644


@pytest.mark.parametrize("name", list(FMUS))
def test_only_the_linux64_binaries_are_shipped(fmu_dir, name):
    binaries = [n for n in _names(fmu_dir, name) if n.startswith("binaries/") and "/python/" not in n]
    assert binaries == [f"binaries/linux64/{name}.so"]  # the launcher: pythonfmu's C++ binary is left out


@pytest.mark.parametrize("name", list(FMUS))
def test_the_bundled_runtime_comes_with_its_licences(fmu_dir, name):
    from fmubuild import runtime

    rt = [n for n in _names(fmu_dir, name) if n.startswith("binaries/linux64/python/")]
    if not rt:
        pytest.skip("built without the runtime (make runtime)")
    inside = {n[len("binaries/linux64/python/"):] for n in rt}
    assert {"LICENSE.txt", "lib/libpython3.11.so.1.0", "lib/python311.zip"} <= inside
    assert set(runtime.LICENCES) | {f"lib/{n}" for n in runtime.BUNDLED_LIBS} <= inside


@pytest.mark.parametrize("name", list(FMUS))
def test_needs_execution_tool_says_whether_a_python_installation_is_needed(fmu_dir, name):
    """With its runtime an FMU runs on its own (false); without, C hosts need this machine's Python (true)."""
    from fmpy import read_model_description

    bundled = any(n.startswith("binaries/linux64/python/") for n in _names(fmu_dir, name))
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    assert md.coSimulation.needsExecutionTool is (not bundled)


@pytest.mark.parametrize("name", list(FMUS))
def test_the_script_is_generated_from_the_registry_under_the_fmus_own_names(fmu_dir, name):
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
        package = _package(z.namelist())
        assert shipped_names(name, package[len("fmus_"):]) == (package, z.read("resources/slavemodule.txt").decode())
        script = z.read(f"resources/{shipped_names(name, package[5:])[1]}.py").decode()
        assert script == rename_package(adapter_script(name), "fmus", package)
        sources = [z.read(n).decode() for n in z.namelist() if n.startswith("resources/fmus_") and n.endswith(".py")]
    assert sources and not any("from fmus." in s or "import fmus\n" in s for s in sources + [script])


def test_each_fmu_ships_a_package_named_after_its_own_sources(fmu_dir):
    packages = {name: _package(_names(fmu_dir, name)) for name in FMUS}
    assert len(set(packages.values())) == len(FMUS)


def test_kernels_ship_compiled_for_the_stable_abi_and_as_source_where_the_core_uses_them(fmu_dir):
    shipped = {}
    for name in FMUS:
        names = _names(fmu_dir, name)
        root = f"resources/{_package(names)}/"
        shipped[name] = {n[len(root):] for n in names if n.startswith(root)}
    for name, inside in shipped.items():
        kernels = [rel for rel in fmus.KERNELS if rel in inside]
        for rel in fmus.KERNELS:
            assert (rel in inside) == (rel[:-3] + KERNEL_SUFFIX in inside), (name, rel)
        assert ("cython_shim.py" in inside) == bool(kernels), name
        assert not [n for n in inside if n.endswith(".so") and not n.endswith(KERNEL_SUFFIX)], name
    assert "plant/rk4.py" in shipped["Plant"]
    assert {"common/filters.py", "estimator/methods/rls.py"} <= shipped["Estimator"]
    assert not any(rel in shipped["Trajectory"] for rel in fmus.KERNELS)


def test_the_stale_kernel_check_runs_on_an_fmu_carrying_some_kernels(fmu_dir, tmp_path):
    root = extract(str(fmu_dir / "Plant.fmu"), str(tmp_path / "Plant"))
    package = os.path.join(root, "resources", _package(_names(fmu_dir, "Plant")))
    assert fmus._stale_kernels(package) == []
    src = os.path.join(package, "plant", "rk4.py")
    os.utime(src, (os.stat(src).st_mtime + 10, os.stat(src).st_mtime + 10))
    assert fmus._stale_kernels(package) == ["plant/rk4.py"]


_ALL_IN_ONE = """
import json, os, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
slaves, roots = [], []
for path in sys.argv[2:]:
    root = extract(path, os.path.join(sys.argv[1], os.path.basename(path)[:-4]))
    roots.append(str(root))
    md = read_model_description(root)
    s = FMU2Slave(guid=md.guid, unzipDirectory=str(root), modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName=md.modelName)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1 / 2500)
    slaves.append(s)
for s in slaves:
    s.terminate()
    s.freeInstance()
files = {n: m.__file__ for n, m in list(sys.modules.items())
         if n.split(".")[0].startswith("fmus") and getattr(m, "__file__", None)}
print(json.dumps({"roots": roots, "files": files}))
"""


@pytest.mark.parametrize("order", [list(FMUS), list(FMUS)[::-1]], ids=["registry-order", "reversed"])
def test_every_fmu_runs_beside_the_others_in_one_fresh_interpreter(fmu_dir, tmp_path, order):
    """Each FMU runs its own package; none imports a module called ``fmus`` (this checkout's)."""
    res = subprocess.run([sys.executable, "-I", "-c", _ALL_IN_ONE, str(tmp_path), *(str(fmu_dir / f"{n}.fmu") for n in order)],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.splitlines()[-1])
    assert set(COMPONENTS.values()) <= {n.split(".")[1] for n in out["files"] if "." in n}
    assert not [n for n in out["files"] if n.split(".")[0] == "fmus"]
    outside = [f for f in out["files"].values() if not any(f.startswith(r) for r in out["roots"])]
    assert outside == [], "modules must come from the FMUs, not from this checkout"


#: the README's limit of every FMU, zipped (the glibc floor of its binaries: tests/launcher/test_floor.py)
MAX_FMU_BYTES = 25_000_000


@pytest.mark.parametrize("name", list(FMUS))
def test_an_fmu_stays_within_its_size_budget(fmu_dir, name):
    assert (fmu_dir / f"{name}.fmu").stat().st_size <= MAX_FMU_BYTES


def test_build_refuses_the_pythonfmu_copy_an_fmu_put_on_sys_path(tmp_path, fmu_dir):
    """Once an FMU ran in a process, `import pythonfmu` can be the FMU's trimmed copy (pythonfmu puts the
    FMU's resources/ on sys.path, as the launcher does): building with it wrote FMUs without binaries/. The build refuses, saying
    why; build_isolated() builds in a fresh process and gives complete FMUs whatever this one loaded."""
    script = f"""
import sys
from fmpy import simulate_fmu
simulate_fmu({str(fmu_dir / "Signal.fmu")!r}, stop_time=0.0008, output_interval=0.0004)
from fmubuild import build
try:
    build.build({str(tmp_path / "in")!r}, ["Signal"])
except build.FmuBuildError as e:
    print("REFUSED", e)
(path,) = build.build_isolated({str(tmp_path / "out")!r}, ["Signal"])
import zipfile
print("BINARIES", sorted(n for n in zipfile.ZipFile(path).namelist() if n.startswith("binaries/linux64/")
                         and n.endswith(".so") and "/python/" not in n))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "REFUSED pythonfmu is imported from" in done.stdout and "an FMU's copy" in done.stdout, done.stdout
    assert "BINARIES ['binaries/linux64/Signal.so']" in done.stdout, done.stdout
