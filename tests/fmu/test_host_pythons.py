"""The FMUs give the same numbers under every host Python 3.10-3.13, with or without Cython and with
compiled kernels or their source."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fmubuild import build
from fmus.registry import FMUS

ROOT = Path(build.PACKAGE).parent
PYENV = Path("/root/.pyenv/versions")
#: the host Pythons an FMU must run under, besides this one
OTHER_PYTHONS = [v for v in ("3.10", "3.11", "3.12", "3.13") if v != "%d.%d" % sys.version_info[:2]]
FMPY = "fmpy==0.3.32"


# ---- the kernels' source without Cython ------------------------------------------------------------

_NO_CYTHON = """
import importlib.abc, importlib.util, pickle, sys
from pathlib import Path
sys.modules["cython"] = None  # as on a host Python without Cython
import fmus
root = Path(fmus.__file__).parent
kernels = {"fmus." + rel[:-3].replace("/", "."): rel for rel in fmus.KERNELS}
class Source(importlib.abc.MetaPathFinder):  # the .py source, not the extension beside it
    def find_spec(self, name, path, target=None):
        rel = kernels.get(name)
        return importlib.util.spec_from_file_location(name, root / rel) if rel else None
if sys.argv[1] == "source":
    sys.meta_path.insert(0, Source())
sys.path.insert(0, sys.argv[2])
from conftest import run_cores
import fmus.cython_shim
from fmus.common import filters
from fmus.estimator.methods import rls
from fmus.plant import rk4
for mod in (rk4, filters, rls):
    assert mod.__file__.endswith(".py" if sys.argv[1] == "source" else ".so"), mod.__file__
    assert sys.argv[1] != "source" or mod.cython is fmus.cython_shim
out = run_cores(plant={"friction_model": "lugre"}, stop_time=0.4)
lp, est = filters.LowPass2(188.5, 0.707, 4e-4), rls.Rls([1.0, 0.5], [10.0, 10.0], [0.1, 0.0], [5.0, 2.0], lam=0.999)
out["filter"] = [lp.step(0.001 * k % 0.7) for k in range(3000)]
out["rls"] = [(est.update([0.3 + 0.001 * k, 0.01 * (k % 17)], 0.2 + 0.002 * (k % 5), [0, 1]), *est.theta)
              for k in range(500)]
sys.stdout.buffer.write(pickle.dumps(out))
"""


def test_the_kernels_source_runs_without_cython_and_gives_the_compiled_numbers():
    import pickle

    import numpy as np

    build.compile_kernels()
    runs = {}
    for mode in ("compiled", "source"):
        p = subprocess.run([sys.executable, "-c", _NO_CYTHON, mode, str(ROOT / "tests")], capture_output=True,
                           timeout=600, cwd=ROOT)
        assert p.returncode == 0, p.stderr.decode()[-3000:]
        runs[mode] = pickle.loads(p.stdout)
    assert runs["compiled"].keys() == runs["source"].keys()
    for key, value in runs["compiled"].items():
        assert np.array_equal(np.asarray(value), np.asarray(runs["source"][key])), key


# ---- every host Python -------------------------------------------------------------------------------

#: Runs in any Python with fmpy: every FMU alone through simulate_fmu, then the closed loop of four FMUs;
#: prints one SHA-256 per run. ``source`` deletes the compiled kernels from the unzipped FMUs first.
_HOST_RUN = """
import hashlib, importlib.util, json, os, sys, tempfile
import numpy as np
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
fmu_dir, mode, names = sys.argv[1], sys.argv[2], sys.argv[3:]
H = 1 / 2500
def digest(values):
    return hashlib.sha256(np.ascontiguousarray(values).tobytes()).hexdigest()
out = {"python": "%d.%d" % sys.version_info[:2], "cython": importlib.util.find_spec("cython") is not None}
with tempfile.TemporaryDirectory() as tmp:
    dirs = {}
    for name in names:
        dirs[name] = extract(os.path.join(fmu_dir, name + ".fmu"), os.path.join(tmp, name))
        if mode == "source":
            for folder, _, files in os.walk(os.path.join(dirs[name], "resources")):
                for f in files:
                    if f.endswith(".so"):
                        os.unlink(os.path.join(folder, f))
        out[name] = digest(simulate_fmu(dirs[name], stop_time=0.2, step_size=H, output_interval=H))
    order = [n for n in ("Trajectory", "Estimator", "Controller", "Plant") if n in names]
    slaves, ports = {}, {}
    for name in order:
        md = read_model_description(dirs[name])
        s = FMU2Slave(guid=md.guid, unzipDirectory=dirs[name], modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        slaves[name] = s
        ports[name] = {v.name: (v.valueReference, v.type, v.causality) for v in md.modelVariables
                       if v.causality in ("input", "output")}
    def get(name, var):
        vr, kind, _ = ports[name][var]
        return (slaves[name].getBoolean if kind == "Boolean" else slaves[name].getReal)([vr])[0]
    wires = [(dst, var, src) for dst in order for var, (_, _, c) in ports[dst].items() if c == "input"
             for src in order if src != dst and ports[src].get(var, (0, 0, ""))[2] == "output"]
    trace = []
    for k in range(1000):
        for name in order:
            for dst, var, src in wires:
                if dst == name:
                    vr, kind, _ = ports[dst][var]
                    (slaves[dst].setBoolean if kind == "Boolean" else slaves[dst].setReal)([vr], [get(src, var)])
            slaves[name].doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
        trace.append([float(get(n, v)) for n in order for v, (_, _, c) in ports[n].items() if c == "output"])
    out["loop"] = digest(np.array(trace))
    out["wires"] = len(wires)
    for s in slaves.values():
        s.terminate()
        s.freeInstance()
print(json.dumps(out))
"""


def _host_run(python: str | Path, fmu_dir: Path, mode: str) -> dict:
    p = subprocess.run([str(python), "-I", "-c", _HOST_RUN, str(fmu_dir), mode, *FMUS], capture_output=True,
                       text=True, timeout=900, cwd=fmu_dir)
    assert p.returncode == 0, f"{python} ({mode}): {p.stderr[-3000:]}{p.stdout[-2000:]}"
    return json.loads(p.stdout.splitlines()[-1])


@pytest.fixture(scope="session")
def host_pythons(tmp_path_factory) -> dict[str, Path | str]:
    """A venv with only fmpy (from the package registry) for each other Python 3.10-3.13 under pyenv; the
    reason instead where there is none."""
    venvs: dict[str, Path | str] = {}
    root = tmp_path_factory.mktemp("host_pythons")
    for version in OTHER_PYTHONS:
        found = sorted(PYENV.glob(f"{version}.*/bin/python{version}"))
        if not found:
            venvs[version] = f"no Python {version} under {PYENV}"
            continue
        venv = root / version
        subprocess.run([str(found[-1]), "-m", "venv", str(venv)], check=True, timeout=300)
        p = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", FMPY], capture_output=True,
                           text=True, timeout=900)
        venvs[version] = venv / "bin" / "python" if p.returncode == 0 else \
            f"cannot install {FMPY} for Python {version}: {p.stderr[-500:]}"
    return venvs


@pytest.fixture(scope="module")
def reference(fmu_dir) -> dict:
    return _host_run(sys.executable, fmu_dir, "compiled")


@pytest.mark.fmu
@pytest.mark.slow
@pytest.mark.parametrize("version", OTHER_PYTHONS)
@pytest.mark.parametrize("mode", ["compiled", "source"])
def test_every_fmu_and_the_loop_give_this_interpreters_numbers_under_another_python(
        host_pythons, fmu_dir, reference, version, mode):
    if isinstance(host_pythons[version], str):
        pytest.skip(host_pythons[version])
    out = _host_run(host_pythons[version], fmu_dir, mode)
    assert out["python"] == version and out["cython"] is False  # the kernels ran without Cython installed
    assert out["wires"] == reference["wires"] >= 15
    for key in [*FMUS, "loop"]:
        assert out[key] == reference[key], f"{key} under Python {version} ({mode} kernels)"


@pytest.mark.fmu
def test_this_interpreter_gives_the_same_numbers_from_the_kernels_source(fmu_dir, reference):
    out = _host_run(sys.executable, fmu_dir, "source")
    assert {k: out[k] for k in [*FMUS, "loop"]} == {k: reference[k] for k in [*FMUS, "loop"]}

