"""What a user of the master sees when a configuration cannot run or a run fails midway: every
configuration problem at once, before anything runs; a failure mid-run keeps the rows so far and writes
``failure.json``."""
from __future__ import annotations

import json

import pytest

from orchestrate import cosim as master_mod
from orchestrate import scenario, ssp
from orchestrate.api import SimulationError, simulate
from orchestrate.cosim import ConfigurationError, Master, RunConfig

pytestmark = pytest.mark.fmu


def test_fatal_mid_run_writes_partial_results_and_failure(fmu_dir, tmp_path, monkeypatch):
    from fmpy.fmi1 import FMICallException

    bind = master_mod.FmuComponent.bind

    def failing_bind(self, *args, **kwargs):
        bind(self, *args, **kwargs)
        if self.name == "controller":
            do_step = self.do_step

            def step_then_fail(t, h):
                if t >= 0.02 - 1e-12:
                    raise FMICallException("fmi2DoStep", 4)
                return do_step(t, h)
            self.do_step = step_then_fail

    monkeypatch.setattr(master_mod.FmuComponent, "bind", failing_bind)
    with pytest.raises(SimulationError) as err:
        # the patch replaces a Python verb, which only the reference loop calls
        simulate("ch2-p2p-pid", stop_time=0.1, fmu_dir=fmu_dir, out=tmp_path, plot=False, loop="python")
    assert not err.value.result.ok and err.value.component == "controller"
    f = json.loads((tmp_path / "failure.json").read_text())
    assert f["component"] == "controller" and f["call"] == "fmi2DoStep"
    assert f["time_s"] == pytest.approx(0.02)
    assert any("initialized Controller" in m for m in f["last_log_messages"])
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 1 + 50


def test_every_configuration_problem_is_listed_before_anything_runs(fmu_dir, tmp_path):
    src = (scenario.SCENARIO_DIR / "systems" / "p2p_loop.ssd").read_text()
    bad = (src.replace('source="resources/Plant.fmu"', 'source="resources/Missing.fmu"')
              .replace('<ssd:Connector name="v_d" kind="output"><ssc:Real unit="m/s"/>',
                       '<ssd:Connector name="v_d" kind="input"><ssc:Integer/>')
              .replace('endConnector="a_d"', 'endConnector="a_dd"', 1))
    path = tmp_path / "bad.ssd"
    path.write_text(bad)
    system = ssp.read(path)
    cfg = RunConfig(stop_time=0.1, fmu_dir=fmu_dir)
    params = {"controller": {"Kf": "abc", "law": 3}, "trajectory": {"dwell": True}}
    with pytest.raises(ConfigurationError) as e:
        Master(system, cfg, params).run()
    text = str(e.value)
    for needle in ("component 'plant': FMU 'resources/Missing.fmu' not found",
                   "connector 'v_d' is declared input in the .ssd but is an output of Trajectory",
                   "connector 'v_d' is declared Integer in the .ssd but is of type Real",
                   "has no variable 'a_dd'",
                   "parameter 'Kf' = 'abc' is not a Real value",
                   "parameter 'law' = 3 is not a String value",
                   "parameter 'dwell' = True is not a Real value"):
        assert needle in text, text
    assert len(e.value.problems) >= 7


def test_malformed_ssd_is_one_message(tmp_path):
    path = tmp_path / "broken.ssd"
    path.write_text("<ssd:SystemStructureDescription")
    with pytest.raises(ssp.SSPError, match="not well-formed XML"):
        ssp.read(path)
    src = (scenario.SCENARIO_DIR / "systems" / "p2p_loop.ssd").read_text()
    path.write_text(src.replace('kind="output"', 'kind="sideways"', 2))
    with pytest.raises(ssp.SSPError) as e:
        ssp.read(path)
    assert len(e.value.problems) == 2 and all("sideways" in p for p in e.value.problems)


def test_unit_mismatch_is_a_configuration_error(fmu_dir):
    with pytest.raises(ConfigurationError, match=r"unit mismatch, m/s into m"):
        simulate(scenario.load("ch2-p2p-pid").connect("plant.v", "controller.x_meas"), stop_time=0.1,
                 fmu_dir=fmu_dir)
