"""Second tier: the FMUs through fmpy, the SSP-driven master, and the CLI as a user sees it."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from conftest import run_cores
from orchestrate import scenario
from orchestrate.cosim import ConfigurationError
from orchestrate.api import simulate

pytestmark = pytest.mark.fmu


def test_every_fmu_validates(fmu_dir):
    fmus = sorted(fmu_dir.glob("*.fmu"))
    assert {f.stem for f in fmus} >= {"Plant", "Trajectory", "Controller"}
    for f in fmus:
        assert validate_fmu(str(f)) == [], f.name


def test_fmu_path_equals_core_path_and_oracle(fmu_dir):
    scen = scenario.load("ch2-p2p-pid")
    a = simulate(scen, stop_time=1.0, fmu_dir=fmu_dir)
    b = simulate(scen, stop_time=1.0, fmu_dir=fmu_dir, backend="core")
    assert a.ok and b.ok and a.columns == b.columns
    assert np.array_equal(a.data, b.data)
    plant = scen.system().component("plant").parameters
    ref = run_cores(plant=plant, stop_time=1.0)
    n = a.steps  # the oracle has the steps' instants; the master records the stop time too
    assert np.array_equal(a["plant.x"][:n], ref["x"]) and len(a.time) == n + 1
    assert np.array_equal(a["controller.u"][:n], ref["u"])


def test_pid_tracks_p2p_like_the_prototype():
    # Appendix A prototype: eM = 17.2 um on the ideal reference plant (1 um encoder); accept within x1.5
    r = run_cores(stop_time=4.0)
    e_m = np.max(np.abs(r["x_meas"] - r["x_d"])) * 1e6
    assert 17.2 / 1.5 <= e_m <= 17.2 * 1.5


@pytest.mark.slow
def test_pid_diverges_under_the_strike(fmu_dir):
    out = simulate("ch2-strike6v-pid", fmu_dir=fmu_dir)
    e = out["plant.x_meas"] - out["trajectory.x_d"]
    before = np.abs(e[out.time < 3.0]).max()
    assert before < 1e-4 and np.abs(e).max() > 0.5  # windup: error grows to metres
    assert np.abs(out["controller.u"]).max() == pytest.approx(4.0)


def test_jacobi_adds_one_step_of_delay(fmu_dir):
    scen = scenario.load("ch2-p2p-pid")
    gs = simulate(scen, stop_time=0.2, fmu_dir=fmu_dir, backend="core")
    ja = simulate(scen, stop_time=0.2, fmu_dir=fmu_dir, backend="core", scheme="jacobi")
    # in Jacobi the plant applies the command computed one step earlier
    assert np.array_equal(ja["plant.u_amp"][2:], ja["controller.u"][:-2])
    assert np.array_equal(gs["plant.u_amp"][1:], gs["controller.u"][:-1])


def test_algebraic_loop_is_named(fmu_dir):
    with pytest.raises(ConfigurationError, match="algebraic loop: controller -> controller"):
        simulate(scenario.load("ch2-p2p-pid").connect("controller.z1", "controller.x_meas"), stop_time=0.1,
                 fmu_dir=fmu_dir)


def cli(args, fmu_dir, cwd):
    env = dict(os.environ, SARC_FMU_DIR=str(fmu_dir))
    return subprocess.run([sys.executable, "-m", "orchestrate.cli"] + args, capture_output=True, text=True,
                          env=env, cwd=cwd, timeout=300)


@pytest.mark.parametrize("args,code,needle", [
    (["run", "ch2-p2p-pid", "--set", "plant.m=0"], 2, "parameter 'm' = 0 is invalid: allowed a finite number in (0, "
     "10000] kg"),
    (["run", "ch2-p2p-pid", "--set", "plant.m=-3.3"], 2, "parameter 'm' = -3.3"),
    (["run", "ch2-p2p-pid", "--set", "plant.B=nan"], 2, "parameter 'B' = nan"),
    (["run", "ch2-p2p-pid", "--set", "plant.mass=3"], 2, "no parameter 'mass'"),
    (["run", "no-such-scenario"], 2, "unknown scenario 'no-such-scenario'"),
    (["run", "ch2-p2p-pid", "--connect", "plant.x_meas-controller.x_meas"], 2, "expected 'component.output"),
])
def test_cli_bad_input_is_named_without_traceback(fmu_dir, tmp_path, args, code, needle):
    p = cli(args + ["--stop-time", "0.05", "--out", str(tmp_path / "o")], fmu_dir, tmp_path)
    assert p.returncode == code, p.stderr
    assert needle in p.stderr and "Traceback" not in p.stderr


def test_failure_midway_keeps_partial_results(fmu_dir, tmp_path):
    toml = tmp_path / "nan-strike.toml"
    system = scenario.SCENARIO_DIR / "systems" / "p2p_loop.ssd"
    toml.write_text(f'description = "NaN disturbance at 0.1 s"\nsystem = "{system}"\nstop_time = 1.0\n'
                    '[[signals]]\ntarget = "plant.u_dist"\ntimes = [0.0, 0.1]\nvalues = [0.0, nan]\n')
    out = tmp_path / "o"
    p = cli(["run", str(toml), "--out", str(out)], fmu_dir, tmp_path)
    assert p.returncode == 1 and "Traceback" not in p.stderr
    failure = json.loads((out / "failure.json").read_text())
    assert failure["component"] == "plant" and failure["call"] == "fmi2DoStep"
    assert failure["time_s"] == pytest.approx(0.1)
    assert any("u_dist" in m for m in failure["last_log_messages"])
    rows = (out / "results.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 250  # header + t = 0 .. 0.0996 s


def test_cli_run_writes_results(fmu_dir, tmp_path):
    out = tmp_path / "o"
    p = cli(["run", "ch2-p2p-pid", "--stop-time", "0.5", "--out", str(out)], fmu_dir, tmp_path)
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert {"eM_um", "eF_um", "L2e_um", "L2u_V", "Cu", "steps", "wall_s"} <= set(m)
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and "plant.x_meas" in header and "controller.u" in header
    assert (out / "tracking.png").stat().st_size > 10000


def test_export_is_self_contained_and_reruns_identically(fmu_dir, tmp_path):
    from orchestrate.api import export_ssp

    scen = scenario.load("ch2-p2p-dist1v-pid")
    scen = scen.set("plant.m", 3.5)
    archive = export_ssp(scen, tmp_path / "x.ssp", stop_time=3.5, fmu_dir=fmu_dir)
    moved = tmp_path / "elsewhere" / "x.ssp"
    moved.parent.mkdir()
    archive.rename(moved)
    again = simulate(str(moved), fmu_dir=tmp_path / "no-fmus-here")
    direct = simulate(scen, stop_time=3.5, fmu_dir=fmu_dir)
    assert again.ok and direct.ok and again.steps == direct.steps
    assert np.array_equal(again["plant.x"], direct["plant.x"])
    assert again["signal_plant_u_dist.y"][-1] == 1.0


@pytest.mark.slow
def test_identify_cli_recovers_the_plant(fmu_dir, tmp_path):
    """`orchestrate identify` (Ch. 4 part, core backend for speed) prints and saves estimates within 5 %."""
    out = tmp_path / "id"
    p = cli(["identify", "--only", "ch4", "--backend", "core", "--out", str(out)], fmu_dir, tmp_path)
    assert p.returncode == 0, p.stderr
    r = json.loads((out / "identify.json").read_text())["ch4"]
    assert abs(r["Kf"]["estimate"] / r["Kf"]["true"] - 1) < 0.05
    for load in ("unloaded", "loaded"):
        for k in ("m", "B", "Fsc"):
            assert abs(r[load][k]["estimate"] / r[load][k]["true"] - 1) < 0.05, (load, k)
    assert "Kf" in p.stdout and "estimate" in p.stdout
