"""Shared test helpers."""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fmus.controller.block import Controller
from fmus.plant.model import LinearMotor
from fmus.trajectory.profiles import Trajectory

H = 1.0 / 2500.0


def run_cores(plant: dict | None = None, traj: dict | None = None, ctrl: dict | None = None,
              stop_time: float = 2.0, h: float = H, u_dist=None) -> dict[str, np.ndarray]:
    """Step plant, trajectory and controller cores in the standard closed loop, Gauss–Seidel.

    Test-only oracle wiring (the master's SSP-driven core path is checked against it). ``u_dist`` is a
    function of time giving the voltage disturbance. Returns arrays keyed by signal name, sampled at
    t_k = k h, k = 0..N-1 (row k: plant/trajectory at t_k and the command computed from them).
    """
    p, tr, c = LinearMotor(**(plant or {})), Trajectory(**(traj or {})), Controller(**(ctrl or {}))
    for b in (p, tr, c):
        b.initialize(0.0)
    n = int(round(stop_time / h))
    names = ("x", "x_meas", "v", "x_d", "v_d", "a_d", "u", "u_demand", "z1", "z2", "u_amp")
    out = {k: np.empty(n) for k in ("t",) + names}
    for k in range(n):
        t = k * h
        c.x_meas, c.x_d, c.v_d, c.a_d, c.v_true = p.x_meas, tr.x_d, tr.v_d, tr.a_d, p.v
        c.step(t, h)
        p.u = c.u
        p.u_dist = u_dist(t) if u_dist else 0.0
        row = dict(t=t, x=p.x, x_meas=p.x_meas, v=p.v, x_d=tr.x_d, v_d=tr.v_d, a_d=tr.a_d, u=c.u,
                   u_demand=c.u_demand, z1=c.z1, z2=c.z2)
        p.step(t, h)
        tr.step(t, h)
        row["u_amp"] = p.u_amp
        for key, val in row.items():
            out[key][k] = val
    return out


@pytest.fixture(scope="session")
def args_host(tmp_path_factory):
    """``native/args_host.c``: a C host calling fmi2Instantiate with exactly the arguments it is given."""
    from fmubuild.launcher import SOURCE

    if shutil.which("gcc") is None:
        pytest.skip("no gcc")
    exe = tmp_path_factory.mktemp("args_host") / "args_host"
    subprocess.run(["gcc", "-O1", "-Wall", "-Werror", f"-I{SOURCE.parent / 'fmi2'}", "-o", str(exe),
                    str(Path(__file__).with_name("native") / "args_host.c"), "-ldl"], check=True)
    return exe


@pytest.fixture
def core_loop():
    return run_cores


def pytest_collection_modifyitems(items):
    """A test that uses the built FMUs (the ``fmu_dir`` fixture, directly or through another fixture) is an
    ``fmu`` test: ``pytest -m "not fmu"`` runs without building or finding any FMU."""
    for item in items:
        if "fmu_dir" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.fmu)


#: qfmu's own environment (``make amp``): it pins old numpy and scipy
QFMU = Path(__file__).resolve().parents[1] / ".venv-qfmu" / "bin"


@pytest.fixture(scope="session")
def amp_fmu_dir(fmu_dir):
    """The session's FMUs with qfmu's CoilAmp.fmu beside them (the amp25k scenario's amplifier); skips
    without ``.venv-qfmu``."""
    if not (QFMU / "python").exists():
        pytest.skip("no .venv-qfmu: run `make amp`")
    if not (fmu_dir / "CoilAmp.fmu").exists():
        subprocess.run([str(QFMU / "python"), str(Path(__file__).resolve().parents[1] / "tools" / "current_amp.py"),
                        "--model", "coil", "--dest", str(fmu_dir / "CoilAmp.fmu")],
                       check=True, capture_output=True, text=True)
    return fmu_dir


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """All FMUs, built once per test session into a temporary folder (second-tier tests; marked ``fmu`` by
    :func:`pytest_collection_modifyitems`)."""
    from fmubuild.build import build_isolated

    dest = tmp_path_factory.mktemp("fmus")
    build_isolated(dest)  # in a process of its own: whatever FMUs this one has loaded
    return dest


@pytest.fixture
def dask_scheduler(tmp_path, fmu_dir):
    """A separate Dask scheduler with one single-threaded worker (processes of their own, seeing the
    session's FMUs through SARC_FMU_DIR), for the ``--scheduler`` paths; its address."""
    import os
    import socket
    import subprocess
    import sys
    import time

    from dask.distributed import Client

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, SARC_FMU_DIR=str(fmu_dir))
    log = open(tmp_path / "dask.log", "w")
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                               str(port), "--no-dashboard"], stdout=log, stderr=log, env=env)]
    try:
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nthreads", "1",
                                       "--nworkers", "1", "--no-dashboard", "--local-directory",
                                       str(tmp_path / "w")], stdout=log, stderr=log, env=env))
        deadline = time.monotonic() + 60
        while True:  # wait for the worker to register
            try:
                with Client(address, timeout=5) as c:
                    if c.scheduler_info()["workers"]:
                        break
            except OSError:
                pass
            assert time.monotonic() < deadline, (tmp_path / "dask.log").read_text()
            time.sleep(0.5)
        yield address
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        log.close()


@pytest.fixture(scope="module")
def fmi_host(fmu_dir):
    """The FMUs of ``fmu_dir`` driven through fmpy in a host process of its own (``fmi_host.Host``): a
    crash of the host fails the test instead of killing pytest."""
    from fmi_host import Host

    h = Host(fmu_dir)
    yield h
    h.close()
