"""What an FMU ships: the modules its core and the adapter run, nothing of the build, of offline tools or
of another component; and FMUs carrying different parts of the package still run side by side."""
from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import zipfile

import pytest
from fmpy import extract

import fmus
from fmubuild.build import adapter_script, script_module
from fmus.registry import FMUS

pytestmark = pytest.mark.fmu

#: component package of each FMU's core (fmus/<component>/...)
COMPONENTS = {name: entry.core.split(":")[0].split(".")[1] for name, entry in FMUS.items()}
#: host-side code that must never end up in an FMU
HOST_ONLY = ("fmubuild/", "fmus/build.py", "fmus/native.py", "fmus/native/", "launcher.c", "identification",
             "fmus/registry.py", "pythonfmu/deploy.py", "pythonfmu/csvbuilder.py", "pythonfmu/__main__.py")


def _names(fmu_dir, name):
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
        return z.namelist()


@pytest.mark.parametrize("name", list(FMUS))
def test_an_fmu_ships_only_its_own_runtime(fmu_dir, name):
    names = _names(fmu_dir, name)
    assert not [n for n in names if any(h in n for h in HOST_ONLY)]
    others = {c for n, c in COMPONENTS.items() if c != COMPONENTS[name]}
    assert not [n for n in names if n.startswith("resources/fmus/") and n.split("/")[2] in others]
    core_module = FMUS[name].core.split(":")[0].replace(".", "/") + ".py"
    assert f"resources/{core_module}" in names
    assert "resources/fmus/__init__.py" in names and "resources/pythonfmu/fmi2slave.py" in names
    assert stat.S_IMODE((fmu_dir / f"{name}.fmu").stat().st_mode) == 0o644


@pytest.mark.parametrize("name", list(FMUS))
def test_the_script_is_generated_from_the_registry(fmu_dir, name):
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
        assert z.read("resources/slavemodule.txt").decode() == script_module(name)
        assert z.read(f"resources/{script_module(name)}.py").decode() == adapter_script(name)


def test_kernels_ship_compiled_and_as_source_where_the_core_uses_them(fmu_dir):
    import sysconfig

    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    shipped = {name: set(_names(fmu_dir, name)) for name in FMUS}
    for name, names in shipped.items():
        for rel in fmus.KERNELS:
            source, ext = f"resources/fmus/{rel}", f"resources/fmus/{rel[:-3]}{suffix}"
            assert (source in names) == (ext in names), (name, rel)
    assert "resources/fmus/plant/rk4.py" in shipped["Plant"]
    assert {"resources/fmus/common/filters.py", "resources/fmus/estimator/methods/rls.py"} <= shipped["Estimator"]
    assert not any(f"resources/fmus/{rel}" in shipped["Trajectory"] for rel in fmus.KERNELS)


def test_the_stale_kernel_check_runs_on_an_fmu_carrying_some_kernels(fmu_dir, tmp_path):
    root = extract(str(fmu_dir / "Plant.fmu"), str(tmp_path / "Plant"))
    package = os.path.join(root, "resources", "fmus")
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
files = {n: m.__file__ for n, m in list(sys.modules.items()) if n.split(".")[0] == "fmus" and getattr(m, "__file__", None)}
print(json.dumps({"roots": roots, "files": files}))
"""


@pytest.mark.parametrize("order", [list(FMUS), list(FMUS)[::-1]], ids=["registry-order", "reversed"])
def test_every_fmu_runs_beside_the_others_in_one_fresh_interpreter(fmu_dir, tmp_path, order):
    """The first FMU loaded provides the ``fmus`` package; each later one finds its own modules."""
    res = subprocess.run([sys.executable, "-I", "-c", _ALL_IN_ONE, str(tmp_path), *(str(fmu_dir / f"{n}.fmu") for n in order)],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.splitlines()[-1])
    assert {f"fmus.{c}" for c in COMPONENTS.values()} <= set(out["files"])
    outside = [f for f in out["files"].values() if not any(f.startswith(r) for r in out["roots"])]
    assert outside == [], "modules must come from the FMUs, not from this checkout"
