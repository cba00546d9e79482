"""``orchestrate tune``: a tiny budget returns a feasible point and writes every output; infeasible
candidates are recorded but never simulated; resume replays the same trials; the ``--scheduler`` path on
a Dask cluster started here gives the trials of the in-process run; bad input is one message, exit 2."""
import csv
import json
import os
import subprocess
import sys

import pytest

from orchestrate import api, cli, tune

SCENARIO = "ch2-p2p-sdcarc"
#: two conditions keep the runs short; the defaults (five) are exercised by the first test
TWO = (tune.Condition("nominal"), tune.Condition("m_high", {"plant.m": 4.2}))


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def without_timing(table):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in table]


@pytest.fixture
def simulate_calls(monkeypatch):
    """Every api.simulate call of this process, as the controller parameters it ran with."""
    calls = []
    real = api.simulate

    def counting(scn, *a, **kw):
        calls.append(dict(scn.parameters.get("controller", {})))
        return real(scn, *a, **kw)

    monkeypatch.setattr(api, "simulate", counting)
    return calls


def test_eight_trials_give_a_feasible_point_and_every_output(tmp_path):
    res = tune.tune(SCENARIO, 8, tmp_path, workers=1, stop_time=1.0, progress=False)
    table = rows(tmp_path / "trials.csv")
    assert len(table) == res.trials == 8 and [int(r["trial"]) for r in table] == list(range(8))
    assert res.best is not None and res.best_row["feasible"] == "1"
    best = json.loads((tmp_path / "best.json").read_text())
    assert best == res.best and set(best) == {b.key for b in tune.SPACES["sdcarc"]}
    # the chosen point passes the design check and runs with guub_check = strict
    scn = api.load(SCENARIO).set_many(best).set("controller.guub_check", "strict")
    assert tune.design_check(tune.make_spec(SCENARIO), best).ok
    assert api.simulate(scn, stop_time=0.2, backend="core", plot=False).ok
    # every row: parameters, each constraint's margin, indices per default condition
    header = list(table[0])
    for cid in ("(u)", "(L)", "(a2)", "(b2)", "(c2)", "(d2)", "(a*2)", "(umax)"):
        assert f"margin{cid}" in header
    for cond in tune.DEFAULT_CONDITIONS:
        assert f"{cond.name}.eM_um" in header and f"{cond.name}.Cu" in header
    ref = table[0]  # trial 0: the scenario's own (thesis) gains
    assert float(ref["controller.sdcarc.k1"]) == 750.0 and float(ref["controller.sdcarc.L12"]) == 30e-6
    assert float(ref["objective"]) == max(float(ref[f"{c.name}.eM_um"]) for c in tune.DEFAULT_CONDITIONS)
    assert (tmp_path / "pareto.png").stat().st_size > 5000
    summary = json.loads((tmp_path / "tune.json").read_text())["summary"]
    assert summary["trials"] == 8 and summary["best"] == best


def test_infeasible_candidates_are_recorded_and_never_simulated(tmp_path, simulate_calls):
    res = tune.tune(SCENARIO, 16, tmp_path, workers=1, stop_time=0.3, conditions=TWO, progress=False)
    table = rows(tmp_path / "trials.csv")
    infeasible = [r for r in table if r["status"] == "infeasible"]
    simulated = [r for r in table if r["status"] in ("ok", "failed")]
    assert infeasible and res.infeasible == len(infeasible)
    for r in infeasible:
        assert r["objective"] == "" and r["nominal.eM_um"] == ""
        assert "GUUB constraint(s) not met" in r["error"] or "parameters refused" in r["error"]
        if "GUUB" in r["error"]:
            assert any(float(r[k]) < 0 for k in r if k.startswith("margin(") and k != "margin(a*2)" and r[k])
    assert all(r["status"] == "ok" for r in simulated)
    assert len(simulate_calls) == len(TWO) * len(simulated)
    ran = [{k: c[k] for k in c if k.startswith("sdcarc.")} for c in simulate_calls]
    for r in infeasible:
        cand = {k[len("controller."):]: float(v) for k, v in r.items() if k.startswith("controller.")}
        assert cand not in ran
    assert all(c.get("guub_check") == "strict" for c in simulate_calls)


def test_resume_replays_the_same_trials(tmp_path, simulate_calls):
    opts = dict(workers=1, stop_time=0.3, conditions=TWO, progress=False)
    tune.tune(SCENARIO, 10, tmp_path / "whole", **opts)
    whole = rows(tmp_path / "whole" / "trials.csv")
    tune.tune(SCENARIO, 5, tmp_path / "parts", **opts)  # an interrupted run: 5 of 10 trials
    first = len(simulate_calls)
    part = tune.tune(SCENARIO, 10, tmp_path / "parts", **opts)
    assert part.resumed == 5 and part.wall_s_total > part.wall_s
    again = rows(tmp_path / "parts" / "trials.csv")
    assert without_timing(again) == without_timing(whole)
    simulated_later = sum(r["status"] == "ok" for r in whole[5:])
    assert len(simulate_calls) - first == len(TWO) * simulated_later
    # finished: nothing left to simulate, the table unchanged
    before = (tmp_path / "parts" / "trials.csv").read_text()
    n = len(simulate_calls)
    assert tune.tune(SCENARIO, 10, tmp_path / "parts", **opts).resumed == 10
    assert len(simulate_calls) == n and (tmp_path / "parts" / "trials.csv").read_text() == before
    with pytest.raises(api.ConfigurationError, match="another configuration"):
        tune.tune(SCENARIO, 10, tmp_path / "parts", **{**opts, "objective": "L2e"})


def test_ratio_aggregate_is_the_worst_ratio_to_trial_0_per_condition(tmp_path):
    tune.tune(SCENARIO, 8, tmp_path, workers=1, stop_time=0.3, conditions=TWO, aggregate="ratio", progress=False)
    table = rows(tmp_path / "trials.csv")
    ref = table[0]
    assert float(ref["objective"]) == 1.0 and float(ref["Cu"]) == 1.0
    for r in table[1:]:
        if r["status"] == "ok":
            assert float(r["objective"]) == max(float(r[f"{c.name}.eM_um"]) / float(ref[f"{c.name}.eM_um"])
                                                 for c in TWO)
            assert float(r["Cu"]) == max(float(r[f"{c.name}.Cu"]) / float(ref[f"{c.name}.Cu"]) for c in TWO)


def test_pid_search_space_is_its_three_gains():
    spec = tune.make_spec("ch2-p2p-pid")
    assert [b.key for b in spec.space] == ["controller.pid.Kp", "controller.pid.Ki", "controller.pid.Kd"]
    assert tune.design_check(spec, {"controller.pid.Kp": 1e5, "controller.pid.Ki": 1e7,
                                    "controller.pid.Kd": 1e3}).ok


@pytest.mark.parametrize("argv, message", [
    (["--trials", "4", "--param", "k9"], "tune parameter 'k9': not a design parameter of law 'sdcarc'"),
    (["--trials", "4", "--param", "k21=5000:800"], "bounds of 'controller.sdcarc.k21' = [5000, 800]"),
    (["--trials", "4", "--param", "k21=900:900"], "bounds of 'controller.sdcarc.k21' = [900, 900]"),
    (["--trials", "4", "--param", "k21=900"], "--param 'k21=900': expected NAME or NAME=LOW:HIGH"),
    (["--trials", "0"], "tune trials = 0: must be an integer >= 1"),
    (["--trials", "4", "--aggregate", "ratio", "--param", "k21=2000:3000"],
     "tune aggregate 'ratio': the scenario's own gains (the reference) lie outside the bounds searched"),
])
def test_bad_input_is_one_message_and_exit_2(tmp_path, capsys, argv, message):
    code = cli.main(["tune", SCENARIO, "--out", str(tmp_path), "--no-progress", *argv])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "trials.csv").exists()


def test_a_law_without_design_check_is_refused(tmp_path, capsys):
    code = cli.main(["tune", "ch5-lugre-set1", "--trials", "4", "--out", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "law 'lugre_arc' has no design check with a search space to tune" in err


@pytest.mark.slow
def test_scheduler_option_gives_the_in_process_trials(tmp_path, dask_scheduler):
    p = subprocess.run([sys.executable, "-m", "orchestrate.cli", "tune", SCENARIO, "--trials", "6",
                        "--stop-time", "0.3", "--scheduler", dask_scheduler, "--out", str(tmp_path / "remote"),
                        "--no-progress"], capture_output=True, text=True, cwd=tmp_path, timeout=300,
                       env=dict(os.environ))
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["trials"] == 6
    # one worker thread: batches of one, so the same sequence as the in-process run
    tune.tune(SCENARIO, 6, tmp_path / "local", workers=1, stop_time=0.3, progress=False)
    assert without_timing(rows(tmp_path / "remote" / "trials.csv")) == \
        without_timing(rows(tmp_path / "local" / "trials.csv"))


def test_report_comparison_of_identical_gains_has_unit_ratios():
    from orchestrate.reports import tune as tune_report

    thesis = {b.key: float(tune.current_value(api.load(SCENARIO), b.key)) for b in tune.SPACES["sdcarc"]}
    case = tune_report.Case("short", tune.Condition("nominal"), stop_time=0.3)
    (row,) = tune_report.compare(thesis, [case])
    assert row["thesis"] == row["tuned"] and row["ratio"] == {"eM_um": 1.0, "L2e_um": 1.0, "Cu": 1.0}
