"""SIGINT and SIGTERM stop a run between two steps: the rows so far and a ``failure.json`` naming the
master are kept, exit status 128 + the signal; outside a run the signal raises."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from orchestrate import api, scenario
from orchestrate.cosim import Master
from orchestrate.cosim.interrupt import Interrupted, stopping_on


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("backend", ["core", pytest.param("fmu", marks=pytest.mark.fmu)])
def test_a_signal_keeps_the_results_so_far_and_names_the_master(tmp_path, signum, backend):
    scratch, out = tmp_path / "tmp", tmp_path / "o"
    scratch.mkdir()
    p = subprocess.Popen([sys.executable, "-m", "orchestrate.cli", "run", "ch2-p2p-pid", "--stop-time", "1000",
                          "--backend", backend, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env={**os.environ, "TMPDIR": str(scratch)})
    try:
        # the run's folder OUT/.partial-<pid> is made once the plan is checked and the FMUs unpacked; a
        # moment later the loop runs (a signal before it is checked alike: 0 rows kept)
        deadline = time.monotonic() + 120
        while not any(out.glob(".partial-*")) and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)
        p.send_signal(signum)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 128 + signum, err
    failure = json.loads((out / "failure.json").read_text())
    name = signal.Signals(signum).name
    assert failure["component"] == "master" and failure["call"] == name and failure["signal"] == signum
    assert failure["message"].startswith("interrupted at t = ") and "KeyboardInterrupt" not in err
    steps = json.loads((out / "metrics.json").read_text())["steps"]
    assert failure["time_s"] == pytest.approx(steps / 2500)
    assert len((out / "results.csv").read_text().splitlines()) == 1 + steps  # the rows before the stop
    assert list(scratch.iterdir()) == []  # the FMU extractions removed


def test_a_signal_stops_the_master_between_two_steps(tmp_path):
    """The signal arrives while a window is handed on; the run stops before the next step."""
    def on_window(first, rows):
        if first == 100:
            os.kill(os.getpid(), signal.SIGINT)

    scen = api.load("ch2-p2p-pid")
    prep = scenario.prepare(scen, scenario.RunOptions(stop_time=1.0))
    cfg = prep.run_config(backend="core", window_steps=100, on_window=on_window)
    res = Master(prep.system, cfg, prep.parameters).run()
    assert res.steps == 200 and res.failure["component"] == "master" and res.failure["signal"] == signal.SIGINT
    assert res.failure["time_s"] == 200 * prep.step_size
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored after the run
    # the API saves the results so far, then the signal takes its course: here the command line's handler ...
    with pytest.raises(Interrupted) as e, stopping_on(signal.SIGTERM):
        threading.Timer(2.0, os.kill, (os.getpid(), signal.SIGTERM)).start()
        api.simulate(scen, stop_time=1000.0, backend="core", out=tmp_path / "a")
    failure = json.loads((tmp_path / "a" / "failure.json").read_text())
    assert e.value.exit_status == 143 and failure["signal"] == signal.SIGTERM and failure["component"] == "master"
    # ... and Python's own Ctrl-C: KeyboardInterrupt, after the results are written
    with pytest.raises(KeyboardInterrupt):
        threading.Timer(2.0, os.kill, (os.getpid(), signal.SIGINT)).start()
        api.simulate(scen, stop_time=1000.0, backend="core", out=tmp_path / "b")
    steps = json.loads((tmp_path / "b" / "metrics.json").read_text())["steps"]
    assert len((tmp_path / "b" / "results.csv").read_text().splitlines()) == 1 + steps


def test_outside_a_run_a_signal_raises():
    with pytest.raises(Interrupted) as e, stopping_on(signal.SIGTERM):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
    assert e.value.exit_status == 143 and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL

