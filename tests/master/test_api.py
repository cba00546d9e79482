"""The public Python API: the README's example runs, edits equal the CLI's, the result is labelled, errors
are typed and carry the CLI's messages."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import orchestrate as sarc
from orchestrate import api

README = Path(__file__).resolve().parents[2] / "README.md"


def readme_example() -> str:
    text = README.read_text()
    section = text[text.index("## Python API"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # it writes under runs/
    exec(compile(readme_example(), "README.md", "exec"), {})
    assert (tmp_path / "runs" / "api-example" / "results.csv").is_file()
    assert (tmp_path / "runs" / "api-example" / "metrics.json").is_file()


def test_public_names():
    assert set(api.__all__) <= set(dir(sarc))
    assert {"load", "simulate", "export_ssp", "Scenario", "RunOptions", "SimulationResult", "ConfigurationError",
            "SimulationError", "ScenarioError", "SSPError"} <= set(api.__all__)


def test_edits_equal_the_command_line_edits():
    scn = sarc.load("ch2-p2p-dist1v-pid")
    by_methods = (scn.set("plant.m", 4.0).set("controller.pid.Kp", 2e5).set("signal.plant.u_dist.values.1", 0.5)
                  .connect("plant.x", "controller.x_meas"))
    by_cli = scn.edited(set={"plant": {"m": 4.0}, "controller": {"pid.Kp": 2e5}},
                        connect=("plant.x->controller.x_meas",)).set("signal.plant.u_dist.values.1", 0.5)
    assert by_methods == by_cli
    assert by_methods.parameters["plant"]["m"] == 4.0
    assert by_methods.signals[0].values[1] == 0.5 and scn.signals[0].values[1] == 1.0  # scenarios are immutable
    into_x_meas = [k for k in by_methods.system().connections if k.end_connector == "x_meas"]
    assert [(k.start_element, k.start_connector) for k in into_x_meas] == [("plant", "x")]


def test_result_is_labelled_and_matches_the_record(tmp_path):
    res = sarc.simulate("ch2-p2p-pid", stop_time=0.2, backend="core", out=tmp_path)
    assert res.ok and res.steps == 500 and len(res.time) == 501  # and the row at the stop time
    sig = res.signals
    assert sig.dtype.names[0] == "time" and set(res.columns) <= set(sig.dtype.names)
    assert np.array_equal(sig["plant.x"], res["plant.x"]) and np.array_equal(sig["time"], res.time)
    assert np.array_equal(res.tracking_error(), res["plant.x_meas"] - res["trajectory.x_d"])
    assert {"eM_um", "eF_um", "L2e_um", "L2u_V", "Cu"} <= set(res.metrics)
    assert (tmp_path / "tracking.png").stat().st_size > 10000
    header = (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and header[1:] == res.recorded_columns()


def test_to_pandas():
    pd = pytest.importorskip("pandas")
    res = sarc.simulate("ch2-p2p-pid", stop_time=0.01, backend="core")
    df = res.to_pandas()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == res.columns and df.index.name == "time"


@pytest.mark.parametrize("call,error,needle", [
    (lambda: sarc.load("no-such"), api.ScenarioError, "unknown scenario 'no-such'"),
    (lambda: sarc.simulate("ch2-p2p-pid", stop_tim=1.0), api.ConfigurationError, "unknown option 'stop_tim'"),
    (lambda: sarc.simulate("ch2-p2p-pid", backend="gpu"), api.ConfigurationError, "backend = 'gpu': allowed"),
    (lambda: sarc.simulate("ch2-p2p-pid", stop_time=-1.0), api.ConfigurationError, "stop_time = -1.0"),
    (lambda: sarc.load("ch2-p2p-pid").set("m", 3.0), api.ConfigurationError, "expected 'component.parameter'"),
    (lambda: sarc.load("ch2-p2p-pid").set("signal.plant.u_dist.values.1", 1.0), api.ConfigurationError,
     "no signal into plant.u_dist"),
    (lambda: sarc.simulate(sarc.load("ch2-p2p-pid").set("plant.mass", 3.0), stop_time=0.01, backend="core"),
     api.ConfigurationError, "no parameter 'mass'"),
])
def test_errors_are_typed_and_name_the_argument(call, error, needle):
    with pytest.raises(error, match=re.escape(needle)):
        call()


def test_a_failure_midway_raises_with_the_partial_result(tmp_path):
    toml = tmp_path / "nan.toml"
    system = Path(sarc.scenario.SCENARIO_DIR) / "systems" / "p2p_loop.ssd"
    toml.write_text(f'description = "NaN disturbance at 0.1 s"\nsystem = "{system}"\nstop_time = 1.0\n'
                    '[[signals]]\ntarget = "plant.u_dist"\ntimes = [0.0, 0.1]\nvalues = [0.0, nan]\n')
    with pytest.raises(api.SimulationError) as e:
        sarc.simulate(str(toml), backend="core", out=tmp_path / "o")
    err = e.value
    assert err.component == "plant" and err.time == pytest.approx(0.1)
    assert err.result.steps == 250 and not err.result.ok and err.result.failure["component"] == "plant"
    assert (tmp_path / "o" / "failure.json").is_file()
    # the CLI prints the same message
    p = subprocess.run([sys.executable, "-m", "orchestrate.cli", "run", str(toml), "--backend", "core", "--out",
                        str(tmp_path / "cli")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 1 and f"error: run failed: {err}" in p.stderr
