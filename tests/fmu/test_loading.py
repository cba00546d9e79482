"""Which code an FMU runs: any sequence of our FMUs in one process runs each FMU's own code; an FMU
that cannot load its code says why, with logging off too."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmubuild import build
from fmus.registry import FMUS
from helpers import run_fmpy

ROOT = Path(build.PACKAGE).parent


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

@pytest.mark.fmu
def test_an_fmu_that_cannot_load_its_code_says_why_with_logging_off(fmu_dir, tmp_path):
    from fmpy import extract

    root = Path(extract(str(fmu_dir / "Plant.fmu"), str(tmp_path / "Plant")))
    (model,) = root.glob("resources/fmus_*/plant/model.py")
    model.unlink()
    out = run_fmpy(root, fmu_dir / "Plant.fmu", {})  # fmi2Instantiate with loggingOn = fmi2False
    fatal = [message for status, _, message in out["log"] if status == 4]
    assert len(fatal) == 1, out
    assert "Plant FMU cannot be instantiated" in fatal[0] and "ImportError" in fatal[0]
    assert "plant" in fatal[0] and "Remedy:" in fatal[0]
    assert out["instance"] is False
