"""Input tables: values by fmpy's rules (checked against fmpy's own Input.interpolate), reading tables, and the
master driving an input from one (open-loop component tests)."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from fmpy.simulation import Input
from hypothesis import given, settings
from hypothesis import strategies as st

from orchestrate.cosim import ConfigurationError
from orchestrate.cosim.inputs import EventStream, InputTable, read_inputs, table_values


def _fmpy(times, values, t, interpolation):
    """fmpy's value at t, as its co-simulation loop applies an input (after_event=True)."""
    v, _ = Input.interpolate(time=t, t=np.asarray(times), table=np.asarray(values, dtype=float).reshape(1, -1),
                             discrete=interpolation == "hold", after_event=True)
    return float(np.asarray(v).ravel()[0])


_times = st.lists(st.sampled_from([0.0, 0.1, 0.25, 0.5, 0.5, 0.7, 1.0, 1.0, 1.3, 2.0]), min_size=1, max_size=8)


@settings(max_examples=200, deadline=None)
@given(_times, st.data(), st.sampled_from(["linear", "hold"]))
def test_values_are_fmpy_inputs_values_bit_for_bit(times, data, interpolation):
    times = sorted(times)
    values = data.draw(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=len(times), max_size=len(times)))
    h = 0.05
    grid = 0.0 + np.arange(50) * h  # the master's grid instants t0 + k h, some within isclose of a stamp
    ours = table_values(np.array(times), np.array(values).reshape(-1, 1), grid, interpolation)[:, 0]
    theirs = np.array([_fmpy(times, values, t, interpolation) for t in grid])
    assert ours.tobytes() == theirs.tobytes()


def test_a_time_given_twice_is_a_step_at_that_instant():
    tab = InputTable(np.array([0.0, 0.5, 0.5, 1.0]), ("c.u",), np.array([0.0, 1.0, 3.0, 5.0]))
    assert tab.at([0.25, 0.5, 0.75, 2.0])[:, 0].tolist() == [0.5, 3.0, 4.0, 5.0]
    hold = InputTable(tab.times, tab.columns, tab.values, "hold")
    assert hold.at([-1.0, 0.25, 0.5, 0.75])[:, 0].tolist() == [0.0, 0.0, 3.0, 3.0]


def test_events_are_the_changes_window_by_window(monkeypatch):
    from orchestrate.cosim import inputs

    monkeypatch.setattr(inputs, "WINDOW", 7)  # windows end inside the ramps and the flat parts
    tab = InputTable(np.array([0.0, 1.0, 1.0, 2.0, 3.0]), ("c.u",), np.array([0.0, 1.0, 2.0, 2.0, 0.0]))
    stream = EventStream(((0, ((5, 9.0),)), (13, ((5, 8.0),)), (25, ((5, 7.0),))), [(tab, (3,))], 0.0, 0.1, 40)
    events = list(stream)
    ks = [k for k, _ in events]
    assert ks == sorted(set(ks)) and stream[0][0] == 0 and len(stream) == len(events)
    # the values the loop leaves in the table's column at every instant are the table's values there
    col, values = None, []
    by_k = dict(events)
    for k in range(40):
        for j, v in by_k.get(k, ()):
            if j == 3:
                col = v
        values.append(col)
    assert values == tab.at(np.arange(40) * 0.1)[:, 0].tolist()
    assert by_k[13] == ((5, 8.0),)  # the table is flat there (1 s .. 2 s): the signal's event alone
    assert by_k[25] == ((5, 7.0), (3, tab.at(2.5)[0, 0]))  # on the ramp: merged with the signal's event
    assert [k for k in range(11, 21) if k in by_k] == [13] and all(k in by_k for k in range(21, 31))


@pytest.mark.parametrize("text, message", [
    ("t,c.u\n0,1\n", "first column is 't'"),
    ("time,c.u\n0,1\n0.5\n", "line 3: 1 values for 2 columns"),
    ("time,c.u\n0,1\nx,2\n", "line 3: 'x' is not a number"),
    ("time,c.u\n1,1\n0,2\n", "row 2: time = 0.0 s after 1.0 s: times must be non-decreasing"),
    ("time,cu\n0,1\n", "column 'cu': allowed 'component.input'"),
    ("time\n0\n", "no input column"),
])
def test_malformed_input_files_are_refused_naming_the_line(tmp_path, text, message):
    path = tmp_path / "in.csv"
    path.write_text(text)
    with pytest.raises(ConfigurationError, match="input file .*in.csv") as e:
        read_inputs(path)
    assert message in str(e.value)


def test_tables_from_arrays_mappings_and_files_are_equal(tmp_path):
    t, u = np.linspace(0, 1, 11), np.sin(np.linspace(0, 1, 11))
    arr = np.zeros(11, dtype=[("time", "f8"), ("c.u", "f8")])
    arr["time"], arr["c.u"] = t, u
    a, b = read_inputs(arr), read_inputs({"time": t, "c.u": u})
    a.write_csv(tmp_path / "in.csv")
    assert a == b == read_inputs(tmp_path / "in.csv")
    assert read_inputs(tmp_path / "in.csv", "hold") != a


README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_component_test_runs():
    text = README.read_text()
    section = text[text.index("### Testing one component open-loop"):]
    exec(compile(re.search(r"```python\n(.*?)```", section, re.S).group(1), "README.md", "exec"), {})


def test_a_driven_input_replaces_its_connection_and_two_sources_are_refused():
    import orchestrate as sarc
    from orchestrate.scenario import RunOptions, prepare

    zero = {"time": [0.0, 1.0], "controller.x_meas": [0.0, 0.0]}
    prep = prepare(sarc.load("ch2-p2p-pid"), RunOptions(inputs=(read_inputs(zero),)))
    assert prep.replaced == ("plant.x_meas->controller.x_meas",)
    assert not [k for k in prep.system.connections if k.end_connector == "x_meas"]
    res = sarc.simulate("ch2-p2p-pid", stop_time=0.01, backend="core", inputs=zero)
    assert not res["controller.x_meas"].any() and "controller.x_meas" in res.recorded_columns()

    def refused(scen, *tables, **kw):
        with pytest.raises(ConfigurationError) as e:
            sarc.simulate(scen, stop_time=0.01, backend="core", inputs=list(tables), **kw)
        return str(e.value)

    assert "'--connect plant.x->controller.x_meas' feeds this input too" in \
        refused(sarc.load("ch2-p2p-pid").connect("plant.x", "controller.x_meas"), zero)
    assert "the scenario's [[signals]] drive this input too" in \
        refused("ch2-p2p-dist1v-pid", {"time": [0.0], "plant.u_dist": [1.0]})
    msg = refused("ch2-p2p-pid", {"time": [0.0], "plant.uu": [1.0], "nobody.u": [1.0]}, zero, zero)
    assert "column plant.uu: 'uu' is not an input of 'plant' (inputs: " in msg
    assert "column nobody.u: no component 'nobody'" in msg
    assert "column controller.x_meas: another table (input table) drives this input too" in msg
    assert "allowed engine 'ours'" in refused("ch2-p2p-pid", zero, engine="libcosim")
    with pytest.raises(ConfigurationError, match="cannot be carried into an SSP archive"):
        sarc.export_ssp("ch2-p2p-pid", "never-written.ssp", inputs=zero)


def test_cli_input_file_says_which_connection_it_replaces(tmp_path):
    import subprocess
    import sys

    table = tmp_path / "measured.csv"
    table.write_text("time,controller.x_meas\n0,0\n0.01,1e-6\n0.01,2e-6\n0.02,2e-6\n")
    out = tmp_path / "r"
    p = subprocess.run([sys.executable, "-m", "orchestrate.cli", "run", "ch2-p2p-pid", "--stop-time", "0.02",
                        "--backend", "core", "--out", str(out), "--input-file", str(table), "--interpolation", "hold"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert f"note: input file {table} drives controller.x_meas in place of the connection " \
           "plant.x_meas->controller.x_meas" in p.stderr
    rows = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1)
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    x = rows[:, header.index("controller.x_meas")]
    assert x[:25].tolist() == [0.0] * 25 and x[25:50].tolist() == [2e-6] * 25  # the step at 0.01 s, to its 2nd row
    assert (out / "inputs.csv").read_text().splitlines()[1:] == ["0.0,0.0", "0.01,1e-06", "0.01,2e-06", "0.02,2e-06"]
