"""Portable FMUs: the same numbers under every host Python 3.10-3.13, with or without Cython and compiled
kernels; any sequence of our FMUs in one process, each running its own code; a clear line when an FMU
cannot run."""
from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmubuild import build
from fmubuild.rename import RenameError, package_tag, rename_package
from fmus.registry import FMUS

ROOT = Path(build.PACKAGE).parent
PYENV = Path("/root/.pyenv/versions")
#: the host Pythons an FMU must run under, besides this one
OTHER_PYTHONS = [v for v in ("3.10", "3.11", "3.12", "3.13") if v != "%d.%d" % sys.version_info[:2]]
FMPY = "fmpy==0.3.32"


# ---- the rename of the shipped package ---------------------------------------------------------------

_SAMPLE = '''"""Docstring naming fmus.adapter stays as it is."""
import fmus
import fmus.common.contract as block  # a comment on fmus stays
from fmus import KERNELS
from fmus.plant import rk4, model
from fmuslike import fmus as other


def f(obj):
    name = obj.fmus + fmus.KERNELS[0]
    ok = name == "fmus" or name.startswith("fmus.") or name == 'fmus.adapter'
    return ok, "fmus is a package", f"fmus.{name}", b"fmus", "fmusx", other
'''


def test_the_rename_changes_the_package_name_and_module_literals_only():
    out = rename_package(_SAMPLE, "fmus", "fmus_abc")
    tree = ast.parse(out)
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert imported == {"fmus_abc", "fmus_abc.common.contract"}
    assert {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)} == {"fmus_abc", "fmus_abc.plant",
                                                                                    "fmuslike"}
    assert {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} >= {"fmus_abc"}
    assert "fmus" not in {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    assert "obj.fmus " in out and "import fmus as other" in out  # attributes and imported names: not the package
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, (str, bytes))}
    assert {"fmus_abc", "fmus_abc.", "fmus_abc.adapter"} <= strings
    assert {"fmus is a package", b"fmus", "fmusx", "Docstring naming fmus.adapter stays as it is."} <= strings
    assert "# a comment on fmus stays" in out and 'f"fmus.{name}"' in out
    assert out.count("\n") == _SAMPLE.count("\n")


def test_the_rename_refuses_what_is_not_a_package_name_or_not_python():
    with pytest.raises(RenameError, match="new = 'fmus-1'"):
        rename_package("import fmus\n", "fmus", "fmus-1")
    with pytest.raises(RenameError, match="tokenize"):
        rename_package("x = (\n", "fmus", "fmus_a")


def test_the_tag_depends_on_every_path_and_byte_only():
    files = {"fmus/a.py": b"x = 1\n", "plant_fmu.py": b"import fmus\n"}
    assert package_tag(files) == package_tag(dict(reversed(list(files.items()))))
    assert package_tag(files) != package_tag({**files, "fmus/a.py": b"x = 2\n"})
    assert package_tag(files) != package_tag({"fmus/b.py": b"x = 1\n", "plant_fmu.py": b"import fmus\n"})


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


# ---- several FMUs in one process -------------------------------------------------------------------------

#: simulate_fmu on each FMU in turn, in one process (it unzips each into a temporary folder and deletes
#: that folder once the FMU is freed); one SHA-256 of the result per FMU.
_SEQUENCE = """
import hashlib, json, sys
import numpy as np
from fmpy import simulate_fmu
out = []
for path in sys.argv[1:]:
    r = simulate_fmu(path, stop_time=0.2, step_size=1 / 2500, output_interval=1 / 2500)
    out.append(hashlib.sha256(np.ascontiguousarray(r).tobytes()).hexdigest())
print(json.dumps(out))
"""


def _sequence(paths: list[Path]) -> list[str]:
    p = subprocess.run([sys.executable, "-I", "-c", _SEQUENCE, *map(str, paths)], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.splitlines()[-1])


@pytest.fixture(scope="module")
def variant(tmp_path_factory) -> Path:
    """A second build of the Signal FMU whose only change is the default of its schedule."""
    work = tmp_path_factory.mktemp("variant")
    for pkg in ("fmus", "fmubuild"):
        shutil.copytree(ROOT / pkg, work / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    source = work / "fmus" / "signal" / "source.py"
    text = source.read_text(encoding="utf-8")
    assert text.count('Param("schedule", "0:0"') == 1
    source.write_text(text.replace('Param("schedule", "0:0"', 'Param("schedule", "0:1.5 0.1:-2"'), encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(work)}
    subprocess.run([sys.executable, "-m", "fmubuild.build", "--dest", str(work / "dist"), "Signal"], check=True,
                   cwd=work, env=env, capture_output=True, timeout=600)
    return work / "dist" / "Signal.fmu"


def _package_of(fmu: Path) -> str:
    with zipfile.ZipFile(fmu) as z:
        return z.read("resources/slavemodule.txt").decode()


@pytest.mark.fmu
def test_any_sequence_of_fmus_in_one_process_runs_each_fmus_own_code(fmu_dir, variant):
    paths = {name: fmu_dir / f"{name}.fmu" for name in FMUS} | {"Signal2": variant}
    assert _package_of(variant) != _package_of(paths["Signal"])
    alone = {name: _sequence([path])[0] for name, path in paths.items()}
    assert alone["Signal2"] != alone["Signal"]  # the variant's default is in effect
    sequences = [["Controller", "Estimator"], ["Signal", "Plant"], ["Plant", "Plant"], ["Signal", "Signal2"],
                 ["Signal", "Signal2", "Signal"], list(FMUS)]
    for seq in sequences:
        for order in (seq, seq[::-1]):
            assert _sequence([paths[n] for n in order]) == [alone[n] for n in order], order


# ---- a clear line when an FMU cannot run -------------------------------------------------------------

_INSTANTIATE = """
import sys
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
md = read_model_description(sys.argv[1])
s = FMU2Slave(guid=md.guid, unzipDirectory=sys.argv[1], modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="broken")
try:
    s.instantiate(loggingOn=False)
except Exception as exc:
    print("instantiate raised:", exc)
"""


@pytest.mark.fmu
def test_an_fmu_that_cannot_load_its_code_says_why_with_logging_off(fmu_dir, tmp_path):
    from fmpy import extract

    root = Path(extract(str(fmu_dir / "Plant.fmu"), str(tmp_path / "Plant")))
    (model,) = root.glob("resources/fmus_*/plant/model.py")
    model.unlink()
    p = subprocess.run([sys.executable, "-I", "-c", _INSTANTIATE, str(root)], capture_output=True, text=True,
                       timeout=300)
    fatal = [line for line in p.stdout.splitlines() if line.startswith("[FATAL]")]
    assert len(fatal) == 1, p.stdout + p.stderr
    assert "Plant FMU cannot be instantiated" in fatal[0] and "ImportError" in fatal[0]
    assert "plant" in fatal[0] and "Remedy:" in fatal[0]
    assert "instantiate raised:" in p.stdout
