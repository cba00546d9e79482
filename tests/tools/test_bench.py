"""``orchestrate bench`` as a smoke test: a short horizon, every row present, no timing assertions."""
import json
import os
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
    p = subprocess.run([sys.executable, "-m", "orchestrate.cli", "bench", "--stop-time", "0.2", "--repeat", "1",
                        "--out", str(tmp_path / "b")], capture_output=True, text=True, env=env, cwd=tmp_path,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    expected = bench.default_scenario()
    assert f"bench scenario: {expected}" in p.stdout
    report = json.loads((tmp_path / "b" / "bench.json").read_text())
    assert report["scenario"] == scenario.load(expected).name and report["steps"] == 500
    assert report["estimator_connected"] is True
    assert report["core_equals_loop"] is True
    # the plain fmpy loop drives the same FMUs in the same order: the same numbers as well
    assert report["fmpy_plain_equals_loop"] is True
    for name in ("floor", "loop", "fmpy_plain", "core"):
        row = report["rows"][name]
        assert row["steps"] == 500 and row["us_per_step"] > 0 and row["rtf"] > 0
        assert f"| {name} |" in p.stdout
    lib = report["rows"]["libcosim"]
    if lib["us_per_step"] is None:  # never a made-up number
        assert lib["unavailable"] and report["ratios"]["libcosim_over_loop"] is None
        assert "unavailable: " in p.stdout
    for name in ("multirate", "all_25k"):  # per base step; CoilAmp.fmu comes from `make amp`
        row = report["rows"][name]
        assert (row["us_per_step"] > 0 and row["steps"] == 500) if row["us_per_step"] is not None else \
            "make amp" in row["unavailable"]
    assert set(report["ratios"]) == {"loop_over_floor", "libcosim_over_loop", "loop_over_core", "plain_over_loop"}
    r = report["ratios"]
    assert r["loop_over_floor"] == pytest.approx(report["rows"]["loop"]["us_per_step"] /
                                                 report["rows"]["floor"]["us_per_step"])
    lat = report["latency_us"]
    assert 0 < lat["p50"] <= lat["p99"] <= lat["max"]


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
