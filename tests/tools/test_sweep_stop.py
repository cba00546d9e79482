"""A sweep cleans up after itself: no scratch folder left behind, and SIGINT stops it within two
seconds, on Dask and on a process pool."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def _sweep(tmp_path, executor: str, spec_text: str) -> tuple[list[str], dict[str, str], Path]:
    """The command line of a sweep of ``spec_text`` on ``executor``, its environment (a scratch TMPDIR of
    its own) and that scratch folder."""
    spec = tmp_path / "s.toml"
    spec.write_text(spec_text)
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    argv = [sys.executable, "-m", "orchestrate.cli", "sweep", str(spec), "--workers", "2", "--executor", executor,
            "--out", str(tmp_path / "o"), "--no-progress"]
    return argv, {**os.environ, "TMPDIR": str(scratch)}, scratch


@pytest.mark.fmu
@pytest.mark.parametrize("executor", ["dask", "processes"])
def test_a_sweep_leaves_no_scratch_folder(tmp_path, executor):
    argv, env, scratch = _sweep(tmp_path, executor, 'scenario = "ch2-p2p-pid"\nstop_time = 0.05\n[grid]\n'
                                                    '"plant.m" = [2.0, 3.0]\n')
    p = subprocess.run(argv, capture_output=True, text=True, timeout=180, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert list(scratch.iterdir()) == []  # no dask-scratch-space, no worker's FMU extraction


@pytest.mark.fmu
@pytest.mark.parametrize("executor", ["dask", "processes"])
def test_a_sweep_stops_within_two_seconds(tmp_path, executor):
    argv, env, scratch = _sweep(tmp_path, executor, 'scenario = "ch2-p2p-pid"\nstop_time = 30.0\n[grid]\n'
                                                    '"plant.m" = [1.5, 2.0, 2.5, 3.0, 3.5]\n')
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any(scratch.rglob("sarc_fmus_*")):  # a worker is running
            time.sleep(0.2)
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        _, err = p.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        p.kill()
    assert p.returncode == 130 and "interrupted (SIGINT)" in err, err[-2000:]
    assert took < 2.0, f"the sweep took {took:.2f} s to stop"
    assert list(scratch.iterdir()) == []

