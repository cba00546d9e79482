"""The package as a pip user gets it: ``python -m build`` (an sdist, and the wheel built from it) installed
into a fresh venv with the pinned versions of constraints.txt, then a scenario run from a folder outside
the checkout. On first use the FMUs are built into the user cache folder (here a temporary one); the run's
results equal the checkout's bit for bit, and nothing is written into the venv's site-packages."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from fmus.registry import FMUS

pytestmark = [pytest.mark.slow, pytest.mark.fmu]

ROOT = Path(__file__).resolve().parents[2]
CONSTRAINTS = ROOT / "constraints.txt"
SCENARIO, STOP = "ch2-p2p-pid", "0.4"


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, **kw)
    assert done.returncode == 0, f"{' '.join(map(str, cmd))} failed ({done.returncode}):\n{done.stdout[-3000:]}\n{done.stderr[-6000:]}"
    return done


def _tree(folder: Path) -> dict[str, tuple[int, int]]:
    return {p.relative_to(folder).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file() or p.is_symlink()}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The sdist and the wheel of this checkout."""
    out = tmp_path_factory.mktemp("dist")
    env = dict(os.environ, PIP_CONSTRAINT=str(CONSTRAINTS))  # the isolated build's setuptools pinned too
    _run([sys.executable, "-m", "build", "--outdir", str(out), str(ROOT)], env=env)
    (sdist,) = out.glob("sarc_fmi-*.tar.gz")
    (wheel,) = out.glob("sarc_fmi-*-py3-none-any.whl")
    return sdist, wheel


def test_the_wheel_holds_the_package_data_and_nothing_built(built):
    _, wheel = built
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
    for data in ("orchestrate/scenarios/ch2-p2p-pid.toml", "orchestrate/scenarios/systems/p2p_loop.ssd",
                 "orchestrate/scenarios/bench/ch2-p2p-sdcarc-estimator.toml", "orchestrate/sweeps/sdcarc-dist-mass.toml",
                 "fmubuild/native/launcher.c", "fmubuild/native/fmi2/fmi2Functions.h"):
        assert data in names, data
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert not [n for n in names if n.endswith((".so", ".fmu", ".pyc"))]
    assert not [n for n in names if n.split("/")[0] in ("tests", "docs", "benchmarks", "build", "dist")]


def test_pip_install_runs_a_scenario_from_any_folder(built, tmp_path, fmu_dir):
    _, wheel = built
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", str(venv)])
    py = venv / "bin" / "python"
    _run([str(py), "-m", "pip", "install", "-q", "-c", str(CONSTRAINTS), str(wheel)])
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    before = _tree(site)
    work, cache = tmp_path / "work", tmp_path / "cache"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SARC_", "PYTHON", "VIRTUAL_ENV"))}
    env["XDG_CACHE_HOME"] = str(cache)
    zig_cache = ROOT / "build" / "zig-cache"
    if zig_cache.is_dir():  # zig's compiled glibc stubs, reused (what it builds is the same either way)
        env["ZIG_GLOBAL_CACHE_DIR"] = env["ZIG_LOCAL_CACHE_DIR"] = str(zig_cache)
    orchestrate = str(venv / "bin" / "orchestrate")

    version = _run([orchestrate, "--version"], cwd=work, env=env).stdout.strip()
    assert version.startswith("orchestrate (sarc-fmi) ")
    first = _run([orchestrate, "run", SCENARIO, "--stop-time", STOP, "--out", "out"], cwd=work, env=env)
    assert "building the FMUs into" in first.stderr
    (folder,) = [p for p in (cache / "sarc-fmi" / "fmus").iterdir() if p.is_dir()]  # beside it: its lock file
    assert sorted(p.name for p in folder.glob("*.fmu")) == sorted(f"{name}.fmu" for name in FMUS)
    again = _run([orchestrate, "run", SCENARIO, "--stop-time", STOP, "--out", "again"], cwd=work, env=env)
    assert "building the FMUs" not in again.stderr

    metrics = json.loads((work / "out" / "metrics.json").read_text())
    assert metrics["steps"] == 1000
    # the same run in this checkout, on its FMUs: the same numbers, bit for bit
    import orchestrate as sarc

    sarc.simulate(SCENARIO, stop_time=float(STOP), fmu_dir=fmu_dir, out=tmp_path / "here", plot=False)
    assert (work / "out" / "results.csv").read_bytes() == (tmp_path / "here" / "results.csv").read_bytes()
    assert (work / "again" / "results.csv").read_bytes() == (tmp_path / "here" / "results.csv").read_bytes()

    assert _tree(site) == before, "the installed package was written to"
    assert sorted(p.name for p in work.iterdir()) == ["again", "out"]
    assert site != Path(sysconfig.get_paths()["purelib"])
