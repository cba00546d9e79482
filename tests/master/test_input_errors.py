"""Bad input on the command line is one message and exit status 2, before anything runs, never a traceback:
scenario files of wrong types, unusable --out folders, horizons that are not whole
numbers of steps, corrupt archives, non-finite connection factors, malformed sweep specs."""
from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from orchestrate import api, scenario
from orchestrate.cli import main

SYSTEM = scenario.SCENARIO_DIR / "systems" / "p2p_loop.ssd"


def cli(capsys, *args: str) -> tuple[int, str]:
    code = main(list(args))
    return code, capsys.readouterr().err


@pytest.mark.parametrize("body,needle", [
    ('stop_time = "abc"', "stop_time = 'abc': allowed a finite number > 0 [s]"),
    ("stop_time = [1]", "stop_time = [1]: allowed a finite number > 0"),
    ("stop_time = true", "stop_time = True: allowed a finite number > 0"),
    ("stop_time = 1\nparameters = \"x\"", "parameters = 'x': allowed tables"),
    ("stop_time = 1\nrecord = \"plant.v\"", "record = 'plant.v': allowed an array of 'component.variable'"),
    ("stop_time = 1\n[[signals]]\ntarget = \"plant.u_dist\"\ntimes = [0.0, nan]\nvalues = [0.0, 1.0]",
     "times = [0.0, nan]: allowed a non-empty array of finite numbers"),
    ("stop_time = 1\n[[signals]]\ntarget = \"plant.u_dist\"\ntimes = [0.0]\nvalues = [0.0, 1.0]",
     "1 times but 2 values"),
    ("stop_time = 1\nstoptime = 2", "unknown key 'stoptime' (did you mean 'stop_time'?); allowed: description,"),
    ("stop_time = 1\n[[signals]]\ntarget = \"plant.u_dist\"\ntimes = [0.0]\nvalues = [0.0]\nrecord = [\"plant.z\"]",
     "[[signals]] #1: unknown key 'record'; allowed: target, times, values"),
    ("stop_time = 1\n[parameters.plant]\nm = [3]\n[metrics]\nposition = 3",
     "2 problems:\n  - parameters.plant.m = [3]: allowed a number, boolean or string\n  - metrics.position = 3: "
     "allowed a 'component.variable' string"),
])
def test_scenario_file_of_wrong_types(tmp_path, capsys, body, needle):
    toml = tmp_path / "s.toml"
    toml.write_text(f'system = "{SYSTEM}"\n{body}\n')
    code, err = cli(capsys, "run", str(toml), "--backend", "core", "--out", str(tmp_path / "o"))
    assert code == 2 and needle in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()  # nothing ran


@pytest.mark.parametrize("text,needle", [
    (b"system = 3\nstop_time = 1\n", "system = 3: allowed the path of an .ssd or .ssp file"),
    (b"\xff\xfe not text", "not a UTF-8 text file"),
])
def test_scenario_file_that_is_not_a_scenario(tmp_path, capsys, text, needle):
    toml = tmp_path / "s.toml"
    toml.write_bytes(text)
    code, err = cli(capsys, "run", str(toml))
    assert code == 2 and needle in err


@pytest.mark.parametrize("out,needle", [
    ("afile", "cannot write results there (File exists)"),
    ("afile/sub", "cannot write results there (Not a directory)"),
    ("/proc/sarc-results", "cannot write results there"),
])
def test_unusable_out_folder_is_refused_before_the_run(tmp_path, capsys, monkeypatch, out, needle):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("")
    code, err = cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--out", out)
    assert code == 2 and needle in err


@pytest.mark.parametrize("args,needle", [
    (("--step-size", "1e-300"), "allowed at most 1e+09"),
    (("--step-size", "5e-324"), "allowed at most 1e+09"),
    (("--step-size", "0.3"), "is not a whole number of steps of 0.3 s (133.333 steps); use stop_time = 39.9 or 40.2"),
    (("--stop-time", "0.0001"), "the run would have no step"),
    (("--stop-time", "nan"), "stop_time = nan: allowed a finite number > 0 s"),
])
def test_horizons_that_are_not_whole_numbers_of_steps(tmp_path, capsys, args, needle):
    code, err = cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--out", str(tmp_path / "o"), *args)
    assert code == 2 and needle in err


def _exported(tmp_path: Path, fmu_dir: Path) -> Path:
    return api.export_ssp("ch2-p2p-pid", tmp_path / "good.ssp", stop_time=0.01, fmu_dir=fmu_dir)


def test_corrupt_archives_are_one_message(tmp_path, capsys, fmu_dir):
    good = _exported(tmp_path, fmu_dir).read_bytes()
    info = zipfile.ZipFile(tmp_path / "good.ssp").getinfo("SystemStructure.ssd")
    flipped = bytearray(good)
    flipped[info.header_offset + 30 + len(info.filename) + len(info.extra) + 10] ^= 0xFF
    for name, data in (("junk", b"junk"), ("empty", b""), ("truncated", good[:5000]), ("crc", bytes(flipped))):
        path = tmp_path / f"{name}.ssp"
        path.write_bytes(data)
        code, err = cli(capsys, "run", str(path), "--out", str(tmp_path / "o"))
        assert code == 2 and "not a readable SSP (zip) archive" in err, (name, err)


def test_non_finite_connection_factor_is_refused(tmp_path, capsys):
    src = SYSTEM.read_text().replace(
        '<ssd:Connection startElement="plant" startConnector="x_meas" endElement="controller" endConnector="x_meas"/>',
        '<ssd:Connection startElement="plant" startConnector="x_meas" endElement="controller" endConnector="x_meas">'
        '<ssc:LinearTransformation factor="NaN" offset="0"/></ssd:Connection>')
    path = tmp_path / "lt.ssd"
    path.write_text(src)
    code, err = cli(capsys, "run", str(path), "--out", str(tmp_path / "o"))
    assert code == 2 and "LinearTransformation factor = 'NaN'" in err and "allowed finite numbers" in err


def test_malformed_sweep_spec_is_exit_2(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "ch2-p2p-pid"\nstop_time = "long"\n[grid]\n"plant.m" = [1.0]\n')
    code, err = cli(capsys, "sweep", str(spec), "--out", str(tmp_path / "o"))
    assert code == 2 and "stop_time = 'long': allowed a finite number > 0" in err


def test_design_with_a_refused_parameter_is_exit_2(capsys):
    code, err = cli(capsys, "design", "ch2-p2p-sdcarc", "--set", "controller.sdcarc.k1=abc")
    assert code == 2 and "parameter 'sdcarc.k1' = 'abc' is invalid: allowed a finite number" in err


def test_exported_parameter_sets_share_one_name(tmp_path, fmu_dir):
    """Every component's bindings are one set name, so that tools that apply one named set (ecos) apply all."""
    from lxml import etree

    from orchestrate import ssp

    archive = api.export_ssp("ch2-p2p-dist1v-sdcarc", tmp_path / "x.ssp", stop_time=0.01, fmu_dir=fmu_dir)
    root = etree.fromstring(zipfile.ZipFile(archive).read("SystemStructure.ssd"))
    names = {ps.get("name") for ps in root.iter(f"{{{ssp.NS['ssv']}}}ParameterSet")}
    assert names == {ssp.PARAMETER_SET}
    assert len(list(root.iter(f"{{{ssp.NS['ssv']}}}ParameterSet"))) >= 3  # plant, controller, the signal


@pytest.mark.parametrize("edit", ["no binary", "wrong identifier"])
def test_an_fmu_without_its_binary_is_refused_at_load(tmp_path, capsys, fmu_dir, edit):
    """Missing binaries/linux64/<modelIdentifier>.so (or a modelIdentifier naming no binary): exit 2 before
    anything is instantiated, not a failure at the first FMI call."""
    src = fmu_dir / "Plant.fmu"
    bad = tmp_path / "Bad.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(bad, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if edit == "no binary" and info.filename.startswith("binaries/linux64/"):
                continue
            if edit == "wrong identifier" and info.filename == "modelDescription.xml":
                data = data.replace(b'modelIdentifier="Plant"', b'modelIdentifier="Plant2"')
            zout.writestr(info, data)
    code, err = cli(capsys, "run", "ch2-p2p-pid", "--replace", f"plant={bad}", "--stop-time", "0.01",
                    "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "o"))
    ident = "Plant2" if edit == "wrong identifier" else "Plant"
    assert code == 2 and f"has no binary for Linux x86-64 named after its modelIdentifier '{ident}'" in err
    assert not (tmp_path / "o" / "results.csv").exists()


@pytest.mark.parametrize("args,needle", [
    (("--rate", "controller=3000"), "--rate controller=3000.0: 3000 Hz is not an integer multiple or divisor of the "
     "base rate 2500 Hz (1 / step_size); allowed e.g. 25000, 10000, 5000, 2500 (the base rate), 1250, 625, 250"),
    (("--rate", "amp=25000"), "--rate amp=25000.0: no component 'amp' (components: trajectory, controller, plant)"),
    (("--rate", "plant=0"), "--rate plant=0.0: allowed a finite rate > 0 Hz, an integer multiple or divisor of the "
     "base rate 2500 Hz"),
    (("--rate", "plant=-2500"), "--rate plant=-2500.0: allowed a finite rate > 0 Hz"),
    (("--rate", "plant=nan"), "--rate plant=nan: allowed a finite rate > 0 Hz"),
    (("--rate", "plant=inf"), "--rate plant=inf: allowed a finite rate > 0 Hz"),
    (("--rate", "plant"), "--rate 'plant': expected 'component=HZ'"),
    (("--rate", "plant=fast"), "--rate 'plant=fast': expected 'component=HZ'"),
    (("--rate", "plant=2.5", "--stop-time", "0.4004"), "--rate plant=2.5: the horizon of 1001 base steps is not a "
     "whole number of its steps of 0.4 s"),
    (("--rate", "plant=1e300"), "--rate plant=1e+300: too fast: allowed 2.5 to 2.5e+06 Hz (the base rate "
     "2500 Hz divided or multiplied by at most 1000, MAX_RATE_RATIO)"),
    (("--rate", "plant=1e9"), "--rate plant=1000000000.0: too fast: allowed 2.5 to 2.5e+06 Hz"),
    (("--rate", "plant=5e-324"), "--rate plant=5e-324: too slow: allowed 2.5 to 2.5e+06 Hz"),
    (("--rate", "plant=1"), "--rate plant=1.0: too slow: allowed 2.5 to 2.5e+06 Hz"),
    (("--rate", "plant=2497500", "--rate", "trajectory=2500000"), "the grid these rates need steps 999000 times per "
     "base step (the least common multiple of 999, 1000): allowed at most 1000 (MAX_RATE_RATIO)"),
    (("--rate", "plant=2500000", "--stop-time", "1000"), "--rate plant=2500000.0: the run would take 2.5e+09 grid "
     "steps (2500000 base steps, 1000 grid steps each): allowed at most 1e+09 (MAX_STEPS)"),
    (("--record-rate", "5e-324"), "--record-rate 5e-324: allowed 2.5 Hz (one row for the whole run of 1000 grid steps) to "
     "2500 Hz (the grid rate)"),
    (("--record-rate", "1e300"), "--record-rate 1e+300: allowed 2.5 Hz (one row for the whole run of 1000 grid steps) to "
     "2500 Hz"),
    (("--record-rate", "nan"), "--record-rate nan: allowed a finite rate > 0 Hz on the grid of 2500 Hz"),
    (("--record-rate", "inf"), "--record-rate inf: allowed a finite rate > 0 Hz on the grid of 2500 Hz"),
    (("--rate", "plant=25000", "--record-rate", "3000"), "--record-rate 3000.0: not on the grid of 25000 Hz"),
    (("--record-rate", "0"), "--record-rate 0.0: allowed a finite rate > 0 Hz on the grid of 2500 Hz"),
    (("--rate", "plant=5000", "--engine", "ecos", "--backend", "fmu"), "engine 'ecos' steps every component at the "
     "system's one step (it reads no osp:StepSizeHint): a multi-rate run (--rate) runs with engine 'ours' or "
     "'libcosim'"),
    (("--rate", "plant=5000", "--engine", "omsimulator", "--backend", "fmu"), "engine 'omsimulator' steps every "
     "component at the system's one step"),
])
def test_bad_rates_are_one_message_before_the_run(tmp_path, capsys, args, needle):
    out = tmp_path / "o"
    if "--stop-time" not in args:
        args = ("--stop-time", "0.4") + args
    code, err = cli(capsys, "run", "ch2-p2p-pid", "--backend", "core", "--out", str(out), *args)
    assert code == 2 and needle in err, err
    assert err.count("error:") == 1 and not out.exists(), "nothing ran"


def test_bad_rates_in_a_scenario_file(tmp_path, capsys):
    toml = tmp_path / "r.toml"
    toml.write_text(f'system = "{SYSTEM}"\nstop_time = 1\n[rates]\nplant = "fast"\n')
    code, err = cli(capsys, "run", str(toml), "--out", str(tmp_path / "o"))
    assert code == 2 and "rates.plant = 'fast': allowed a finite rate > 0 Hz" in err
    toml.write_text(f'system = "{SYSTEM}"\nstop_time = 1\n[rates]\nplant = 3000.0\n')
    code, err = cli(capsys, "run", str(toml), "--out", str(tmp_path / "o"))
    assert code == 2 and "3000 Hz is not an integer multiple or divisor of the base rate 2500 Hz" in err
    for hz, word in (("1e20", "fast"), ("5e-324", "slow")):
        toml.write_text(f'system = "{SYSTEM}"\nstop_time = 1\n[rates]\nplant = {hz}\n')
        code, err = cli(capsys, "run", str(toml), "--out", str(tmp_path / "o"))
        assert code == 2 and f"r.toml: [rates] plant = {float(hz)!r}: too {word}" in err, err
        assert "--rate" not in err and "Traceback" not in err


def test_bad_rate_through_the_python_api_before_the_run():
    scen = api.load("ch2-p2p-pid").with_rate("plant", 3000.0)
    with pytest.raises(api.ConfigurationError, match="not an integer multiple or divisor"):
        api.simulate(scen, stop_time=0.1, backend="core")
    with pytest.raises(api.ConfigurationError, match=r"Scenario.with_rate plant=1e\+300: too fast"):
        api.simulate(api.load("ch2-p2p-pid").with_rate("plant", 1e300), stop_time=0.1, backend="core")
    with pytest.raises(api.ConfigurationError, match=r"record_rate 5e-324: allowed 10 Hz \(one row for the whole run of 250"):
        api.simulate("ch2-p2p-pid", stop_time=0.1, backend="core", record_rate=5e-324)


def test_the_plan_does_not_grow_with_the_rates_ratio():
    """A grid of 10^5 instants per period (trajectory at 100 times the base rate, plant at 1/1000 of it) runs
    in a few MB: the stepping loop holds one phase per divisor of the period, not one per instant."""
    import tracemalloc

    scen = api.load("ch2-p2p-pid").with_rate("trajectory", 250000.0).with_rate("plant", 2.5)
    api.simulate(scen, stop_time=0.4, backend="core", plot=False)  # imports and caches outside the measure
    tracemalloc.start()
    try:
        res = api.simulate(scen, stop_time=0.4, backend="core", plot=False)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert res.steps == 1000 and peak < 10e6, peak


def test_ssp_extraction_writes_only_the_referenced_fmus_within_a_cap(tmp_path, capsys, monkeypatch, fmu_dir):
    """An .ssp is unpacked member by member: entries the system does not refer to are never written, and an
    archive whose referenced members would write more than MAX_EXTRACTED_BYTES is refused before writing."""
    from orchestrate import ssp
    from orchestrate.cosim import files

    good = _exported(tmp_path, fmu_dir)
    bomb = tmp_path / "bomb.ssp"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            zout.writestr(info, zin.read(info))
        zout.writestr("junk/zeros.bin", bytes(64 << 20))  # 64 MiB of zeros, 65 kB compressed
    system = ssp.read(bomb)
    root = files.extract_ssp(bomb, (c.source for c in system.components))
    written = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    assert written == sorted(c.source for c in system.components) and not (root / "junk").exists()
    code, err = cli(capsys, "run", str(bomb), "--backend", "core", "--out", str(tmp_path / "o"))
    assert code == 0, err

    monkeypatch.setattr(files, "MAX_EXTRACTED_BYTES", 1 << 20)
    capped = tmp_path / "capped.ssp"
    capped.write_bytes(bomb.read_bytes())
    code, err = cli(capsys, "run", str(capped), "--out", str(tmp_path / "o2"))
    assert code == 2 and "unpacking it would write" in err and "allowed at most 1 MiB" in err, err
