"""``orchestrate sweep``: the rows of a parallel sweep are the single runs; failures are rows; resume;
the same sweep on an existing Dask cluster (scheduler and worker started here, on localhost)."""
import csv
import dataclasses
import json
import re
import os
import subprocess
import sys

import pytest

from orchestrate import scenario, sweep
from orchestrate.cosim import Signal
from orchestrate.api import simulate

pytestmark = [pytest.mark.fmu]

SPEC = """\
description = "test sweep"
scenario = ["no-such-scenario", "ch2-p2p-pid"]
stop_time = 0.3
[[signals]]
target = "plant.u_dist"
times = [0.0, 0.1]
values = [0.0, 1.0]
[grid]
"plant.m" = {masses}
"signal.plant.u_dist.values.1" = [0.5, 2.0]
"""


def write_spec(tmp_path, masses=(2.0, 5.0), name="four.toml"):
    path = tmp_path / name
    path.write_text(SPEC.format(masses=list(masses)))
    return path


def single_run(fmu_dir, m, amplitude):
    scen = dataclasses.replace(scenario.load("ch2-p2p-pid"),
                               signals=(Signal("plant.u_dist", (0.0, 0.1), (0.0, amplitude)),))
    return simulate(scen.set("plant.m", m), stop_time=0.3, fmu_dir=fmu_dir, plot=False)


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def check_rows_equal_single_runs(result_rows, fmu_dir):
    assert len(result_rows) == 4
    assert len({r["run_id"] for r in result_rows}) == 4
    for r in result_rows:
        assert r["status"] == "ok" and r["error"] == ""
        single = single_run(fmu_dir, float(r["plant.m"]), float(r["signal.plant.u_dist.values.1"]))
        for key in ("eM_um", "eF_um", "L2e_um", "L2u_V", "Cu", "steps"):
            assert float(r[key]) == single.metrics[key], key  # exact: the same deterministic run


def test_four_runs_on_two_local_workers_equal_four_single_runs(fmu_dir, tmp_path):
    spec = sweep.load_spec(str(write_spec(tmp_path)))
    assert spec.scenario == "ch2-p2p-pid"  # the first candidate that exists
    summary = sweep.sweep(spec, tmp_path / "out", workers=2, progress=False, fmu_dir=fmu_dir)
    assert summary["runs"] == 4 and summary["ok"] == 4 and summary["workers"] == 2
    check_rows_equal_single_runs(rows(tmp_path / "out" / "results.csv"), fmu_dir)
    assert (tmp_path / "out" / "summary.png").stat().st_size > 5000
    # resumed: nothing left to run, the table unchanged
    before = (tmp_path / "out" / "results.csv").read_text()
    again = sweep.sweep(spec, tmp_path / "out", workers=2, backend="processes", progress=False, fmu_dir=fmu_dir)
    assert again["ran_now"] == 0 and again["resumed"] == 4
    assert (tmp_path / "out" / "results.csv").read_text() == before


def test_a_failed_run_is_a_row_and_the_sweep_resumes(fmu_dir, tmp_path):
    spec = sweep.load_spec(str(write_spec(tmp_path, masses=(3.0, -1.0), name="bad.toml")))
    out = tmp_path / "out"
    # an interrupted sweep: only one row already in the table
    key = sweep.config_key(sweep.configuration(spec, fmu_dir.resolve()))
    first = sweep.run_one(spec.scenario, sweep.runs(spec)[0], spec.stop_time, spec.backend, spec.signals,
                          str(fmu_dir), key)
    out.mkdir()
    table = sweep.ResultsTable(out / "results.csv", sweep._columns(spec), fresh=False)
    table.add(first)
    table.close()
    summary = sweep.sweep(spec, out, workers=2, backend="processes", progress=False, fmu_dir=fmu_dir)
    assert summary["resumed"] == 1 and summary["ran_now"] == 3
    assert summary["ok"] == 2 and summary["failed"] == 2 and summary["error"] == 0
    got = rows(out / "results.csv")
    assert [float(r["plant.m"]) for r in got] == [3.0, 3.0, -1.0, -1.0]  # the spec's order
    for r in got[2:]:
        assert r["status"] == "failed" and "parameter 'm' = -1" in r["error"]


def test_bad_spec_is_named(tmp_path):
    path = tmp_path / "x.toml"
    path.write_text('scenario = "ch2-p2p-pid"\n[grid]\n"mass" = [1, 2]\n')
    with pytest.raises(sweep.SweepError, match="'mass': expected 'component.parameter'"):
        sweep.load_spec(str(path))
    path.write_text('scenario = "ch2-p2p-pid"\n[random]\n"plant.m" = { lognormal = [1, 2] }\n')
    with pytest.raises(sweep.SweepError, match=re.escape('random."plant.m" = {\'lognormal\': [1, 2]}: allowed one of')):
        sweep.load_spec(str(path))


def test_monte_carlo_draws_are_seeded(tmp_path):
    path = tmp_path / "mc.toml"
    path.write_text('scenario = "ch2-p2p-pid"\nsamples = 5\nseed = 3\n[grid]\n"plant.m" = [2.0, 4.0]\n'
                    '[random]\n"plant.noise_seed" = { integers = [0, 9] }\n"plant.B" = { uniform = [40, 60] }\n')
    a, b = sweep.runs(sweep.load_spec(str(path))), sweep.runs(sweep.load_spec(str(path)))
    assert a == b and len(a) == 10 and len({sweep.run_id(p) for p in a}) == 10
    assert all(40 <= p["plant.B"] <= 60 and 0 <= p["plant.noise_seed"] <= 9 for p in a)


@pytest.mark.slow
def test_scheduler_option_runs_on_an_existing_dask_cluster(fmu_dir, tmp_path, dask_scheduler):
    env = dict(os.environ, SARC_FMU_DIR=str(fmu_dir))
    spec = write_spec(tmp_path)
    p = subprocess.run([sys.executable, "-m", "orchestrate.cli", "sweep", str(spec), "--scheduler", dask_scheduler,
                        "--out", str(tmp_path / "out"), "--no-progress"], capture_output=True, text=True,
                       env=env, cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stderr
    summary = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert summary["scheduler"] == dask_scheduler and summary["ok"] == 4
    check_rows_equal_single_runs(rows(tmp_path / "out" / "results.csv"), fmu_dir)


def test_changed_configuration_is_refused_and_a_cut_off_row_rerun(fmu_dir, tmp_path):
    """Rows are keyed by the whole configuration: a changed spec over the same --out is refused (exit 2
    through the CLI) unless --fresh; a last row cut off mid-write is run again, never kept as ok."""
    spec = sweep.load_spec(str(write_spec(tmp_path, masses=(3.0,))))
    out = tmp_path / "out"
    first = sweep.sweep(spec, out, workers=1, backend="processes", progress=False, fmu_dir=fmu_dir)
    assert first["ran_now"] == 2 and first["ok"] == 2
    text = (out / "results.csv").read_text()
    (out / "results.csv").write_text(text[: len(text) - 25])  # the last row loses its end
    again = sweep.sweep(spec, out, workers=1, backend="processes", progress=False, fmu_dir=fmu_dir)
    assert again["resumed"] == 1 and again["ran_now"] == 1
    assert [r["status"] for r in rows(out / "results.csv")] == ["ok", "ok"]
    longer = dataclasses.replace(spec, stop_time=0.4)
    with pytest.raises(sweep.SweepError, match="another configuration \\(changed: stop_time\\)"):
        sweep.sweep(longer, out, workers=1, backend="processes", progress=False, fmu_dir=fmu_dir)
    fresh = sweep.sweep(longer, out, workers=1, backend="processes", progress=False, fmu_dir=fmu_dir, fresh=True)
    assert fresh["ran_now"] == 2 and fresh["resumed"] == 0


@pytest.mark.parametrize("line,needle", [
    ('stop_time = "abc"', "stop_time = 'abc': allowed a finite number > 0"),
    ("samples = 1.5", "samples = 1.5: allowed an integer >= 1"),
    ('metrics = ["eM"]', "metrics = ['eM']: allowed an array of"),
    ('backend = 3', "backend = 3: allowed 'fmu' or 'core'"),
])
def test_spec_of_wrong_types_is_named(tmp_path, line, needle):
    path = write_spec(tmp_path, masses=(3.0,))
    text = path.read_text().replace("stop_time = 0.3\n", "")
    path.write_text(line + "\n" + text)
    with pytest.raises(sweep.SweepError, match=re.escape(needle)):
        sweep.load_spec(str(path))


def test_misspelled_parameters_are_refused_before_any_run(fmu_dir, tmp_path, capsys):
    """Every key that names no parameter or signal entry is listed once, with the nearest name; nothing runs."""
    from orchestrate.cli import main

    spec = write_spec(tmp_path)
    spec.write_text(spec.read_text().replace('"signal.plant.u_dist.values.1" = [0.5, 2.0]\n', "") + "\n".join([
        '"plant.noise_sed" = [1, 2]', '"plant.mass" = [1.0]', '"plnt.m" = [1.0]',
        '"signal.plant.u_dist.values.7" = [1.0]', '"signal.plant.u_dst.values.1" = [1.0]']) + "\n")
    code = main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--fmu-dir", str(fmu_dir), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    for needle in ("grid key 'plant.noise_sed': component 'plant' has no parameter 'noise_sed' (did you mean "
                   "'plant.noise_seed'?)",
                   "grid key 'plant.mass': component 'plant' has no parameter 'mass'; its parameters: B, Fsc, Kf,",
                   "grid key 'plnt.m': no component 'plnt' in scenario ch2-p2p-pid (did you mean 'plant'?)",
                   "grid key 'signal.plant.u_dist.values.7': signal plant.u_dist has 2 values (indices 0 to 1)",
                   "no signal into plant.u_dst (did you mean 'plant.u_dist'?)"):
        assert err.count(needle) == 1, (needle, err)
    assert "key 'plant.m'" not in err  # the good key is not named
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written
