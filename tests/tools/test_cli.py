"""The command line as a user meets it: help without markup, a description and an example per command, a
help line per option, global flags anywhere, `orchestrate info`, refusals that say what to do (ranges
before the run, did-you-mean, other laws' parameters, missing FMUs), a closed pipe, the design verdict
in the exit status, and the README's scenario file, run."""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import orchestrate as sarc
from orchestrate import cli, scenario
from orchestrate.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[2]


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _subparsers(ap: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_help_has_no_markup_and_every_command_a_description_an_example_and_option_help():
    ap = build_parser()
    top = ap.format_help()
    assert "``" not in top and ":mod:" not in top and ":func:" not in top
    subs = _subparsers(ap)
    assert {"list", "info", "run", "export", "design", "sweep", "soak", "build", "identify"} <= set(subs)
    for name, p in subs.items():
        text = p.format_help()
        assert "``" not in text and ":mod:" not in text, name
        assert p.description and len(p.description) > 40, name
        assert re.search(rf"example:\n  orchestrate {name}\b", text), name
        for action in p._actions:
            assert action.help not in (None, ""), f"{name} {action.option_strings or action.dest}"


@pytest.mark.parametrize("argv", [["--debug", "list"], ["list", "--debug"]])
def test_global_flags_before_and_after_the_command(argv):
    assert build_parser().parse_args(argv).debug is True
    assert build_parser().parse_args(["list"]).debug is False


@pytest.mark.parametrize("option", ["--scheme=jacobi", "--engine=libcosim", "--record-all", "--record-rate=100",
                                    "--backend=core"])
def test_export_does_not_offer_options_that_mean_nothing_there(capsys, option):
    with pytest.raises(SystemExit) as e:
        main(["export", "ch2-p2p-pid", "--out", "x.ssp", option])
    assert e.value.code == 2 and "unrecognized arguments" in capsys.readouterr().err


def test_sweep_executor_and_backend(monkeypatch, caplog, tmp_path):
    from orchestrate import sweep

    seen = {}

    def fake_sweep(spec, out, **kw):
        seen.update(kw, spec_backend=spec.backend)
        return {"error": 0}

    monkeypatch.setattr(sweep, "sweep", fake_sweep)
    out = str(tmp_path / "s")
    assert main(["sweep", "sdcarc-dist-mass", "--executor", "processes", "--backend", "core", "--out", out]) == 0
    assert seen["backend"] == "processes" and seen["spec_backend"] == "core"
    assert "deprecated" not in caplog.text
    assert main(["sweep", "sdcarc-dist-mass", "--backend", "processes", "--out", out]) == 0  # the old spelling
    assert seen["backend"] == "processes" and seen["spec_backend"] == "fmu"
    assert "sweep --backend processes is deprecated: it is --executor processes" in caplog.text


def test_a_closed_pipe_ends_quietly():
    p = subprocess.Popen([sys.executable, "-m", "orchestrate.cli", "list"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, cwd=ROOT)
    p.stdout.close()  # the reader is gone before the first line is written
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 141 and err == ""


def test_design_exit_status_is_the_verdict(capsys):
    code, out, _ = run_cli(capsys, "design", "ch2-p2p-sdcarc")
    assert code == 0 and "all constraints met" in out
    code, out, _ = run_cli(capsys, "design", "ch2-strike6v-sarc")
    assert code == 1 and "2 constraint(s) not met" in out


@pytest.mark.parametrize("args,needle", [
    (["--set", "plant.m=0"], "component 'plant': parameter 'm' = 0 is invalid: allowed a finite number in (0, 10000] kg"),
    (["--set", "plant.noise_seed=-3"], "parameter 'noise_seed' = -3 is invalid: allowed a finite integer in [0, "),
    (["--set", "controller.law=sdcarc", "--set", "controller.sdcarc.L12=1e-5"],
     "parameter 'sdcarc.L12' = 1e-05 is invalid: allowed > L11 = 2.5e-05 m"),
    (["--set", "controller.k1=900"], "no parameter 'k1'; did you mean 'sarc.k1', 'sdcarc.k1' or 'darc.k1'?"),
    (["--set", "plnt.m=3"], "--set names unknown component 'plnt'; did you mean 'plant'?"),
    (["--set", "controller.sdcarc.k1=900"], "parameter 'sdcarc.k1' would change nothing: it is used only when "
     "law = 'sdcarc', and this run has law = 'pid' (or set controller.law=sdcarc)"),
    (["--connect", "plant.x_meass->controller.x_meas"], "has no variable 'x_meass'; did you mean 'x_meas'?"),
])
def test_refusals_before_the_run_say_what_to_do(tmp_path, capsys, args, needle):
    out = tmp_path / "o"
    code, _, err = run_cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--out", str(out), *args)
    assert code == 2 and needle in err and "Traceback" not in err
    assert not out.exists()  # nothing ran


def test_did_you_mean_prefers_the_selected_law(capsys, tmp_path):
    code, _, err = run_cli(capsys, "run", "ch2-p2p-sdcarc", "--backend", "core", "--set", "controller.k1=900")
    assert code == 2 and "did you mean 'sdcarc.k1'" in err
    code, _, err = run_cli(capsys, "run", "ch2-p2p-sdcarc", "--backend", "core", "--set", "controller.pid.Kp=2e5")
    assert code == 2 and "'controller.sdcarc.k1'" not in err and "used only when law = 'pid'" in err


def test_unknown_scenario_suggests_the_nearest(capsys):
    code, _, err = run_cli(capsys, "run", "ch2-p2p-sdcrc")
    assert code == 2 and "did you mean" in err and "'ch2-p2p-sdcarc'" in err
    assert "ch5-lugre-set2" not in err  # not the list of all of them


def test_a_replaced_fmu_with_other_parameters_lists_them_once(capsys, fmu_dir):
    fmu = fmu_dir / "Controller.fmu"
    code, _, err = run_cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--replace", f"plant={fmu}")
    assert code == 2
    assert len(re.findall(r"Controller has \d+ parameters", err)) == 1 and "sdcarc.k1" not in err
    assert len(err) < 3000


def test_missing_fmus_name_the_build_and_the_variable(tmp_path, capsys):
    code, _, err = run_cli(capsys, "run", "ch2-p2p-pid", "--fmu-dir", str(tmp_path))
    assert code == 2 and err.count("orchestrate build") == 1 and "SARC_FMU_DIR" in err and "--fmu-dir" in err


def test_a_copied_scenario_names_the_bundled_system(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    text = (scenario.SCENARIO_DIR / "ch2-p2p-pid.toml").read_text()
    (tmp_path / "mine.toml").write_text(text.replace('system = "systems/', 'system = "bundled:systems/'))
    code, out, err = run_cli(capsys, "run", "mine.toml", "--stop-time", "0.02", "--backend", "core")
    assert code == 0, err
    assert (tmp_path / "runs" / "mine" / "metrics.json").is_file()
    (tmp_path / "bad.toml").write_text('system = "bundled:systems/nope.ssd"\nstop_time = 1.0\n')
    code, _, err = run_cli(capsys, "run", "bad.toml")
    assert code == 2 and "bundled systems: bundled:systems/ch2_stage.ssd" in err


def test_info_names_values_sources_and_the_recorded_columns(tmp_path, capsys):
    code, out, err = run_cli(capsys, "info", "ch2-p2p-sdcarc", "--backend", "core", "--set", "plant.m=4")
    assert code == 0, err
    lines = out.splitlines()

    def row(component, name):
        section = lines[next(i for i, line in enumerate(lines) if line.startswith(f"parameters of {component} ")):]
        return next(line for line in section if re.match(rf"\s+{re.escape(name)}\s", line))

    assert re.search(r"m\s+4\s+kg\s+a finite number in \(0, 10000\] kg\s+--set$", row("plant", "m"))
    assert row("controller", "m").endswith("FMU default")
    assert row("controller", "law").endswith("ch2-p2p-sdcarc.toml") and "sdcarc" in row("controller", "law")
    assert row("plant", "friction_model").endswith("ch2_stage.ssd")
    assert row("controller", "sdcarc.k1").endswith("FMU default")
    assert "pid.Kp" not in out and "parameters of laws or methods this run does not select" in out
    assert "  controller.u -> plant.u" in lines
    code, out, _ = run_cli(capsys, "info", "ch2-p2p-sdcarc", "--backend", "core", "--json", "--all")
    info = json.loads(out)
    kp = next(p for p in info["parameters"] if p["name"] == "pid.Kp")
    assert kp["unused"] == "law = 'sdcarc'" and kp["source"] == "FMU default"
    assert {c["name"]: c["model"] for c in info["components"]} == {
        "trajectory": "Trajectory", "controller": "Controller", "plant": "Plant"}
    # the record list is what a run writes
    res = sarc.simulate("ch2-p2p-sdcarc", stop_time=0.004, backend="core", out=tmp_path / "r")
    header = (tmp_path / "r" / "results.csv").read_text().splitlines()[0].split(",")
    assert header[1:] == info["record"] == res.recorded_columns()


def test_info_refuses_what_a_run_refuses(capsys):
    code, _, err = run_cli(capsys, "info", "ch2-p2p-pid", "--backend", "core", "--set", "plant.m=0")
    assert code == 2 and "allowed a finite number in (0, 10000] kg" in err


def _readme_toml() -> str:
    text = (ROOT / "README.md").read_text()
    start = text.index("## Scenario files")
    block = re.search(r"```toml\n(.*?)```", text[start:], re.S)
    assert block, "the README's scenario-file section has a ```toml block"
    return block.group(1)


def test_the_readme_scenario_file_runs(tmp_path, capsys):
    toml = tmp_path / "my-scenario.toml"
    toml.write_text(_readme_toml())
    scen = sarc.load(toml)
    assert scen.signals and scen.record and scen.parameters  # the example shows each part
    code, out, err = run_cli(capsys, "run", str(toml), "--stop-time", "0.2", "--backend", "core", "--out",
                             str(tmp_path / "o"))
    assert code == 0, err
    header = (tmp_path / "o" / "results.csv").read_text().splitlines()[0].split(",")
    assert set(scen.record) <= set(header)


def test_the_scenario_docstring_example_loads(tmp_path):
    doc = scenario.__doc__
    body = doc[doc.index("::\n\n") + 3:].split("\n\n")[0]
    text = "\n".join(line[4:] for line in body.splitlines())
    text = text.replace('"systems/p2p_loop.ssd"', '"bundled:systems/ch2_stage_amp.ssd"')
    (tmp_path / "doc.toml").write_text(text)
    scen = sarc.load(tmp_path / "doc.toml")
    assert scen.record == ("plant.z",) and scen.rates == {"amp": 25000.0}
