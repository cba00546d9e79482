"""``orchestrate bench`` as a smoke test: a short horizon, every row present, no timing assertions."""
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from orchestrate import bench, scenario
from orchestrate.cosim import Master, RunConfig


def test_bench_loop_is_ch2_p2p_sdcarc_with_the_estimator():
    """The default bench loop: ch2-p2p-sdcarc's controller, trajectory and hardware-like stage, plus the
    estimator wired as in um_loop.ssd. Its plant parameters are a copy of ch2_stage.ssd's binding."""
    bench_scen = scenario.load(bench.default_scenario())
    ch2 = scenario.load("ch2-p2p-sdcarc")
    stage, ref = ch2.system().component("plant").parameters, bench_scen.system().component("plant").parameters
    assert {**ref, **bench_scen.parameters["plant"]} == stage
    for name in ("trajectory", "controller"):
        assert bench_scen.system().component(name).parameters == ch2.system().component(name).parameters
    assert bench_scen.parameters["controller"] == ch2.parameters["controller"]
    assert (bench_scen.stop_time, bench_scen.step_size) == (ch2.stop_time, ch2.step_size)
    assert [c.name for c in bench_scen.system().components] == ["trajectory", "controller", "plant", "estimator"]
    ch2_links = {str(k) for k in ch2.system().connections}
    assert ch2_links < {str(k) for k in bench_scen.system().connections}


def test_noop_fmus_mirror_the_interfaces_and_order(fmu_dir, tmp_path):
    from fmpy import read_model_description

    scen = scenario.load("ch2-p2p-pid")
    system = scen.system()
    noop = bench.build_noop_fmus(system, fmu_dir, tmp_path / "noop")
    for real, fake in zip(system.components, noop.components):
        a = read_model_description(str(fmu_dir / real.source.split("/")[-1]))
        b = read_model_description(fake.source)
        for causality in ("input", "output"):
            assert [v.name for v in a.modelVariables if v.causality == causality] == \
                   [v.name for v in b.modelVariables if v.causality == causality]
        assert [bool(u.dependencies) for u in a.outputs] == [bool(u.dependencies) for u in b.outputs]
        assert not [v for v in b.modelVariables if v.causality == "parameter"]
    # stepped by the master like the real loop: outputs stay at their start values
    r = Master(noop, RunConfig(stop_time=0.01, signals=scen.signals, fmu_dir=fmu_dir)).run()
    assert r.failure is None and r.steps == 25
    assert np.all(r.data[:, :-1] == 0.0)


def test_bench_smoke_core_equals_loop(fmu_dir, tmp_path):
    env = dict(os.environ, SARC_FMU_DIR=str(fmu_dir))
    p = subprocess.run([sys.executable, "-m", "orchestrate.cli", "bench", "--stop-time", "0.2", "--repeat", "2",
                        "--out", str(tmp_path / "b")], capture_output=True, text=True, env=env, cwd=tmp_path,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    expected = bench.default_scenario()
    assert f"bench scenario: {expected}" in p.stdout
    report = json.loads((tmp_path / "b" / "bench.json").read_text())
    assert report["scenario"] == scenario.load(expected).name and report["steps"] == 500
    assert report["estimator_connected"] is True
    assert report["core_equals_loop"] is True and report["python_loop_equals_loop"] is True
    # the plain fmpy loop drives the same FMUs in the same order: the same numbers as well
    assert report["fmpy_plain_equals_loop"] is True
    for name in ("floor", "python_floor", "loop", "python_loop", "fmpy_plain", "core"):
        row = report["rows"][name]
        assert row["steps"] == 500 and row["us_per_step"] > 0 and row["rtf"] > 0
        assert f"| {name} |" in p.stdout
    lib = report["rows"]["libcosim"]
    if lib["us_per_step"] is None:  # never a made-up number
        assert lib["unavailable"] and report["ratios"]["libcosim_over_loop"]["median"] is None
        assert "unavailable: " in p.stdout
    for name in ("multirate", "all_25k"):  # per base step; CoilAmp.fmu comes from `make amp`
        row = report["rows"][name]
        assert (row["us_per_step"] > 0 and row["steps"] == 500) if row["us_per_step"] is not None else \
            "make amp" in row["unavailable"]
    assert set(report["ratios"]) == {"loop_over_floor", "libcosim_over_loop", "loop_over_core", "plain_over_loop",
                                     "python_loop_over_loop", "loop_over_python_floor"}
    # each ratio is taken within a pass: the median of the per-pass ratios, with the passes' spread
    rows, r = report["rows"], report["ratios"]["loop_over_floor"]
    per_pass = [a / b for a, b in zip(rows["loop"]["wall"]["passes"], rows["floor"]["wall"]["passes"])]
    assert r["passes"] == pytest.approx(per_pass) and len(per_pass) == 2
    assert r["median"] == pytest.approx(sum(per_pass) / 2)
    # two passes: the interquartile range is half their distance, and each lies half of it from the median
    assert r["spread_pct"] == pytest.approx(100 * abs(per_pass[0] - per_pass[1]) / 4 / r["median"])
    assert r["range_pct"] == pytest.approx(100 * abs(per_pass[0] - per_pass[1]) / 2 / r["median"])
    assert "± " in p.stdout and "2 passes" in p.stdout
    lat = report["latency_us"]
    assert 0 < lat["p50"] <= lat["p99"] <= lat["max"]


def test_spread_is_half_the_interquartile_range_and_range_the_farthest_pass():
    s = bench.spread([1.0, 1.1, 0.95, None, 1.02, 0.99])
    assert s["median"] == 1.0 and s["min"] == 0.95 and s["max"] == 1.1 and s["passes"] == [1.0, 1.1, 0.95, 1.02, 0.99]
    assert s["spread_pct"] == pytest.approx(100 * (1.02 - 0.99) / 2)  # one disturbed pass (1.1) does not move it
    assert s["range_pct"] == pytest.approx(10.0)
    assert bench.spread([2.0])["spread_pct"] == 0.0 and bench.spread([2.0])["range_pct"] == 0.0
    assert bench.spread([None])["median"] is None


def test_cachegrind_summary_is_read(tmp_path):
    out = tmp_path / "x.cg"
    out.write_text("desc: I1 cache: ...\ncmd: python\nevents: Ir\nfl=a.c\nfn=f\n1 5\nsummary: 123456789\n")
    assert bench._cachegrind_total(out) == 123456789


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed (apt-get install valgrind)")
def test_instruction_counts_are_marginal_per_step(fmu_dir, tmp_path):
    """Under valgrind, each row's instructions per step: the in-process core costs less than the loop and
    than the no-op floor (the FMI calls alone), the compiled loop less than the Python loop, and a second
    count gives the same figure within 1 % (the floor's within 3 %). (The floor's no-op FMUs cross FMI
    through pythonfmu's own binary, which costs more per call than this project's launcher: the loop may
    count fewer.)"""
    scen = scenario.load("ch2-p2p-pid")
    noop = bench.build_noop_fmus(scen.system(), fmu_dir, tmp_path / "noop")
    first = bench.instruction_counts("ch2-p2p-pid", scen.step_size, noop, fmu_dir)
    assert all(v is not None and v > 0 for v in first.values()), first
    assert first["core"] < first["loop"] and first["core"] < first["floor"]  # FMI calls cost more than the cores
    assert first["loop"] < first["python_loop"]  # the compiled loop makes the same calls with less around them
    again = bench.instruction_counts("ch2-p2p-pid", scen.step_size, noop, fmu_dir)
    for row, v in first.items():
        # the floor's no-op FMUs run pythonfmu's own binary, whose count moves between processes by up to
        # 2 % (this project's rows: under 0.1 %)
        assert again[row] == pytest.approx(v, rel=0.03 if row == "floor" else 0.01), row


from fmus.controller.block import Controller  # noqa: E402


class NudgedController(Controller):
    """The controller core, off by 1e-12 V: the core path stops matching the FMU path."""

    def step(self, t, h):
        super().step(t, h)
        self.u += 1e-12


def test_bench_refuses_a_core_path_that_differs(fmu_dir, monkeypatch):
    # the FMUs share this interpreter's module cache, so only the core backend's class is swapped
    from fmus.registry import FMUS, FmuEntry

    monkeypatch.setitem(FMUS, "Controller", FmuEntry("Controller", f"{__name__}:NudgedController"))
    with pytest.raises(bench.BenchError, match="core and loop rows differ: row 0, column controller.u"):
        bench.run_bench("ch2-p2p-pid", stop_time=0.01, fmu_dir=fmu_dir, repeat=1)
