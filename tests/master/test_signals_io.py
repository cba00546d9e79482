"""Recorded signals: --record patterns, what results.csv holds, and a saved run read back as the result it was."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import orchestrate as sarc
from orchestrate import api


def _assert_same_saved(back: api.SimulationResult, res: api.SimulationResult) -> None:
    cols = res.recorded_columns()
    assert back.columns == cols
    assert back.time.tobytes() == res.time.tobytes()
    for c in cols:
        assert back[c].tobytes() == res[c].tobytes(), c
    assert back.metrics == res.metrics and back.failure == res.failure and back.steps == res.steps
    assert back.scenario == res.scenario and back.options == res.options
    assert back.record.log_messages == res.record.log_messages


def test_default_columns_are_the_exchanged_the_scheduled_and_the_index_signals():
    res = sarc.simulate("ch2-p2p-dist1v-pid", stop_time=0.01, backend="core")
    system = res.scenario.system()
    exchanged = {f"{k.start_element}.{k.start_connector}" for k in system.connections}
    expected = exchanged | {"plant.u_dist"} | set(res.scenario.metrics.values())
    assert set(res.recorded_columns()) == expected and len(res.columns) > len(expected)
    every = sarc.simulate("ch2-p2p-dist1v-pid", stop_time=0.01, backend="core", record_all=True)
    assert every.recorded_columns() == every.columns


def test_record_patterns_add_matching_signals_and_unmatched_ones_are_refused():
    res = sarc.simulate("ch2-p2p-pid", stop_time=0.01, backend="core", record=("plant.*", "controller.u_demand"))
    cols = res.recorded_columns()
    assert {c for c in res.columns if c.startswith("plant.")} | {"controller.u_demand"} <= set(cols)
    with pytest.raises(sarc.ConfigurationError) as e:
        sarc.simulate("ch2-p2p-pid", stop_time=0.01, backend="core", record=("plnt.*", "plant.xx"))
    msg = str(e.value)
    assert "record 'plnt.*' matches no signal of the run" in msg and "did you mean plant.x" in msg


@pytest.mark.parametrize("out", [False, True])
def test_a_saved_run_reads_back_equal(tmp_path, out):
    kw = dict(stop_time=0.2, backend="core", record=("controller.*",))
    scen = sarc.load("ch2-p2p-dist1v-sdcarc").set("plant.m", 4.25).set("signal.plant.u_dist.values.1", 0.5)
    if out:
        res = sarc.simulate(scen, out=tmp_path, **kw)
    else:
        res = sarc.simulate(scen, **kw)
        res.save(tmp_path)
    back = sarc.read_result(tmp_path)
    _assert_same_saved(back, res)
    assert back.folder == tmp_path
    back.save(tmp_path / "again")  # a result read back saves the same files again
    assert (tmp_path / "again" / "results.csv").read_bytes() == (tmp_path / "results.csv").read_bytes()


def test_a_failed_run_reads_back_with_its_failure(tmp_path):
    fault = sarc.read_inputs({"time": [0.0, 0.1, 0.1], "plant.u_dist": [0.0, 0.0, float("nan")]}, "hold")
    with pytest.raises(sarc.SimulationError) as e:  # a NaN injected into the plant at 0.1 s
        sarc.simulate("ch2-p2p-pid", stop_time=0.5, backend="core", out=tmp_path, inputs=fault)
    res = e.value.result
    assert e.value.component == "plant" and res.steps == 250
    back = sarc.read_result(res.folder)
    _assert_same_saved(back, res)
    assert back.failure is not None and not back.ok


def test_a_run_with_an_input_table_reads_back_with_it(tmp_path):
    t = np.array([0.0, 0.05, 0.05, 0.1])
    table = sarc.read_inputs({"time": t, "plant.u_dist": [0.0, 0.0, 2.0, 2.0]}, "hold")
    res = sarc.simulate("ch2-p2p-pid", stop_time=0.1, backend="core", inputs=table, out=tmp_path)
    assert (tmp_path / "inputs.csv").is_file()
    back = sarc.read_result(tmp_path)
    _assert_same_saved(back, res)
    assert back.options.inputs == (table,)


def test_a_folder_without_a_run_is_refused(tmp_path):
    with pytest.raises(sarc.ScenarioError, match="not a run's folder"):
        sarc.read_result(tmp_path)


def test_cli_record_and_read_back(tmp_path):
    out = tmp_path / "r"
    cmd = [sys.executable, "-m", "orchestrate.cli", "run", "ch2-p2p-pid", "--stop-time", "0.02", "--backend",
           "core", "--out", str(out), "--record", "plant.*", "--record", "*.u"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert "plant.v" in header and "controller.u" in header
    back = sarc.read_result(out)
    assert back.options.record == ("plant.*", "*.u") and back.columns == header[1:]
    assert json.loads((out / "metrics.json").read_text()) == back.metrics
    bad = subprocess.run(cmd[:-4] + ["--record", "plant.nope*"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "record 'plant.nope*' matches no signal" in bad.stderr
