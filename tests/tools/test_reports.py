"""Chapter reports: every chapter on a short budget, and the report.md/report.json writer on synthetic runs."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from orchestrate import reports
from orchestrate.cosim import Result
from orchestrate.reports.runner import INDICES, Chapter, Claim, RunSpec, write
from orchestrate.api import SimulationResult as Outcome
from orchestrate.scenario import RunOptions
from orchestrate import ssp
from orchestrate.scenario import Scenario, ScenarioError

INDEX_KEYS = [k for k, _ in INDICES]


@pytest.mark.parametrize("name", reports.CHAPTERS)
def test_a_short_report_holds_every_run_and_every_index(name, tmp_path):
    ch = reports.load(name)
    # 0.2 s of each run on the in-process cores: the whole chapter in seconds
    md = reports.generate(name, tmp_path, RunOptions(stop_time=0.2, backend="core", plot=name == "ch5"))
    assert md == tmp_path / "report.md"
    report = json.loads((tmp_path / "report.json").read_text())
    keys = [spec.key for spec in ch.runs]
    assert len(set(keys)) == len(keys) and list(report["indices"]) == keys
    for key, values in report["indices"].items():
        assert list(values) == INDEX_KEYS + list(ch.extra_indices), key
        assert all(isinstance(values[k], float) and math.isfinite(values[k]) for k in INDEX_KEYS), (key, values)
    assert [c["claim"] for c in report["claims"]] == [c.text for c in ch.claims]
    text = md.read_text()
    for spec in ch.runs:
        assert f"| `{spec.key}` | {spec.controller} | {spec.condition} |" in text
        assert f"| {spec.controller} | {spec.condition} | " in text
        assert (tmp_path / spec.key / "metrics.json").exists()
        assert (f"![{spec.key}]({spec.key}/tracking.png)" in text) == (name == "ch5")
    for fig in text.split("](")[1:]:
        assert (tmp_path / fig.split(")")[0]).is_file()


def _outcome(thesis_ref: str, metrics: dict, failure: dict | None = None) -> Outcome:
    scen = Scenario(name="synthetic", description="", system_path=Path("none.ssd"), stop_time=0.1,
                    thesis=thesis_ref)
    t = np.arange(3) * 0.04
    data = np.column_stack([t * 1e-3, t * 1e-3 + 1e-6, np.ones(3)])
    result = Result(t, ["plant.x_meas", "trajectory.x_d", "controller.u"], data, 3, 0.25, failure)
    return Outcome(scen, RunOptions(), ssp.SystemStructure("synthetic", [], []), result, metrics)


def test_writer_puts_every_run_and_index_into_report_json_and_md(tmp_path):
    first = {"eM_um": 27.6, "eF_um": 13.4, "L2e_um": 5.06, "L2u_V": 1.09, "Cu": 0.146, "wall_s": 1.04,
             "m_star_kg": 3.3}
    second = {"eM_um": 1.5e4, "eF_um": 2.0, "L2e_um": float("nan"), "L2u_V": 0.5, "wall_s": 0.31}
    runs = (RunSpec("s-a", "SARC", "no disturbance", thesis=(27.6, 26.8, 5.06, 1.09, 0.146)),
            RunSpec("s-a", "SARC", "other", {"controller": {"k": 1.0}}, "var"))
    outs = {"s-a": _outcome("T2.1", first),
            "s-a+var": _outcome("—", second, {"message": "step refused", "component": "plant"})}
    ch = Chapter(name="chX", title="Synthetic chapter", runs=runs, notes="Some notes.",
                 claims=(Claim("first below second", lambda o: (True, "|e| 27.6 < 1.5e4")),
                         Claim("needs a missing run", lambda o: (o["absent"].ok, ""))),
                 tables=lambda o: ["## Extra", "", f"m* = {o['s-a'].metrics['m_star_kg']}"],
                 extra_indices=("m_star_kg",))
    md = write(ch, outs, tmp_path, "core")

    report = json.loads((tmp_path / "report.json").read_text())
    assert report["indices"] == {
        "s-a": {"eM_um": 27.6, "eF_um": 13.4, "L2e_um": 5.06, "L2u_V": 1.09, "Cu": 0.146, "m_star_kg": 3.3},
        "s-a+var": {"eM_um": 1.5e4, "eF_um": 2.0, "L2e_um": None, "L2u_V": 0.5, "Cu": None, "m_star_kg": None}}
    assert report["claims"] == [
        {"claim": "first below second", "holds": True, "measured": "|e| 27.6 < 1.5e4"},
        {"claim": "needs a missing run", "holds": False, "measured": "could not be evaluated: 'absent'"}]

    lines = md.read_text().splitlines()
    assert lines[0] == "# Synthetic chapter"
    assert "(backend `core`)" in lines[2] and "Some notes." in lines
    assert "| `s-a` | SARC | no disturbance | T2.1 | 3 | 1.0 |" in lines
    assert "| `s-a+var` | SARC | other | — | 3 | 0.3 **FAILED: step refused** |" in lines
    assert "| SARC | no disturbance | 27.6 / 27.6 / 1.00 | 13.4 / 26.8 / 0.50 | 5.06 / 5.06 / 1.00 | " \
           "1.09 / 1.09 / 1.00 | 0.146 / 0.146 / 1.00 |" in lines
    assert "| SARC | other | 1.500e+04 | 2 | – | 0.5 | – |" in lines
    assert "m* = 3.3" in lines
    assert "| first below second | \\|e\\| 27.6 < 1.5e4 | yes |" in lines
    assert "| needs a missing run | could not be evaluated: 'absent' | no |" in lines
    assert not any("tracking.png" in line for line in lines)  # no run drew one


def test_runspec_key_and_options_put_its_parameters_over_the_users():
    spec = RunSpec("ch3-p2p-mass-a", "SARC", "auto", {"estimator": {"batch_mode": "auto"}}, "auto")
    assert spec.key == "ch3-p2p-mass-a+auto" and RunSpec("ch5-lugre-cv", "ARC", "LuGre").key == "ch5-lugre-cv"
    user = RunOptions(stop_time=0.5)
    opts = spec.options(user, Path("out"))
    assert opts.out == Path("out") / "ch3-p2p-mass-a+auto" and opts.stop_time == 0.5 and user.out is None
    edit = lambda s: s.edited(set={"estimator": {"batch_mode": "fixed", "N": 10}, "plant": {"m": 4.0}})  # noqa: E731
    scen = spec.scenario_for(edit)
    assert scen.parameters["estimator"]["batch_mode"] == "auto" and scen.parameters["estimator"]["N"] == 10
    assert scen.parameters["plant"]["m"] == 4.0


def test_unknown_chapter_is_refused_naming_the_known_ones():
    with pytest.raises(ScenarioError, match=r"unknown report 'ch9'; known: ch2, ch3, ch4, ch5"):
        reports.load("ch9")


def test_chapter_refuses_repeated_run_keys_and_runspec_a_short_thesis_row():
    with pytest.raises(ValueError, match=r"run keys must be distinct; repeated: s-a \(give repeated"):
        Chapter("chX", "X", (RunSpec("s-a", "A", "1"), RunSpec("s-a", "B", "2")))
    with pytest.raises(ValueError, match=r"thesis has 2 values; it needs one per index \(eM_um, eF_um"):
        RunSpec("s-a", "A", "1", thesis=(1.0, 2.0))
