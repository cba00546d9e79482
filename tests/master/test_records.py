"""What a run records: rows up to the stop time, the same numbers and file whether the rows are kept in
memory or streamed to disk, a CSV that reads back bit for bit, memory bounded for any horizon, and a
clear refusal or message when memory would not suffice."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from orchestrate import api, metrics
from orchestrate.cli import main

INDICES = ("eM_um", "eF_um", "L2e_um", "L2u_V", "Cu")


# -- the state at the stop time ----------------------------------------------------------------

def test_results_end_at_the_stop_time(tmp_path):
    res = api.simulate("ch2-p2p-pid", stop_time=0.2, backend="core", out=tmp_path, plot=False)
    n = res.steps
    assert n == 500 and len(res.time) == n + 1 and res.time[n] == n * (1 / 2500)
    lines = (tmp_path / "results.csv").read_text().splitlines()
    assert len(lines) == 1 + n + 1 and lines[-1].split(",")[0] == "0.2"
    # row N is what a run one step longer has at that instant: the plant and the trajectory stepped to T,
    # the feed-through controller sampled at T from its inputs at T (without the step a longer run takes)
    longer = api.simulate("ch2-p2p-pid", stop_time=0.2004, backend="core", plot=False)
    assert {c.split(".")[0] for c in res.columns} == {"plant", "trajectory", "controller"}
    assert np.array_equal(res.data[n], longer.data[n])
    ctrl = [j for j, c in enumerate(res.columns) if c == "controller.u"]
    assert not np.array_equal(res.data[n, ctrl], res.data[n - 1, ctrl])
    # the indices stay on the steps' sampling instants, rows 0 .. N-1
    e = res["plant.x_meas"][:n] - res["trajectory.x_d"][:n]
    assert {k: res.metrics[k] for k in INDICES} == metrics.indices(res.time[:n], e, res["controller.u"][:n])


# -- memory -------------------------------------------------------------------------------------

@pytest.mark.parametrize("name,stop", [("ch2-p2p-pid", 1.0), ("ch3-steplike-mass-a", 2.0)])
def test_a_streamed_run_gives_the_in_memory_numbers_and_file(tmp_path, monkeypatch, name, stop):
    kept = api.simulate(name, stop_time=stop, backend="core", out=tmp_path / "kept")
    monkeypatch.setattr(api, "KEEP_IN_MEMORY_BYTES", 0)  # every run with out= streams
    streamed = api.simulate(name, stop_time=stop, backend="core", out=tmp_path / "streamed")
    assert kept.streamed is None and streamed.streamed == tmp_path / "streamed" / "results.csv"

    def numbers(m):
        return {k: v for k, v in m.items() if k not in ("wall_s", "us_per_step")}
    assert numbers(streamed.metrics) == numbers(kept.metrics) and "eM_um" in kept.metrics
    if name.startswith("ch3-steplike"):
        assert "ts5um_s" in kept.metrics and kept.metrics["m_star_kg"] is not None
    assert (tmp_path / "streamed" / "results.csv").read_bytes() == (tmp_path / "kept" / "results.csv").read_bytes()
    assert (tmp_path / "streamed" / "tracking.png").stat().st_size > 10000
    with pytest.raises(api.StreamedResultError, match="streamed to .*results.csv and not kept in memory"):
        streamed["plant.x"]


@pytest.mark.parametrize("stream", [False, True], ids=["in memory", "streamed"])
def test_a_run_read_back_from_its_csv_is_the_run_in_memory_bit_for_bit(tmp_path, monkeypatch, stream):
    """Every double of results.csv is written as the shortest text that reads back as itself: the file parsed
    by numpy (Python's float) and by pandas (its round-trip parser) gives the time and every signal of the
    run exactly, for a run saved from memory and one streamed to disk as it goes."""
    import pandas as pd

    scen = "ch3-steplike-mass-a"
    kept = api.simulate(scen, stop_time=1.0, backend="core", record_all=True, plot=False)
    if stream:
        monkeypatch.setattr(api, "KEEP_IN_MEMORY_BYTES", 0)
        api.simulate(scen, stop_time=1.0, backend="core", record_all=True, plot=False, out=tmp_path)
    else:
        kept.save(tmp_path)
    path = tmp_path / "results.csv"
    header = path.read_text().splitlines()[0].split(",")
    assert header[0] == "time" and header[1:] == kept.recorded_columns() and len(header) > 20
    rows = np.loadtxt(path, delimiter=",", skiprows=1)
    frame = pd.read_csv(path, float_precision="round_trip")  # pandas 3's default; 2.x parses faster, inexactly
    assert np.array_equal(rows[:, 0], kept.time) and np.array_equal(frame["time"].to_numpy(), kept.time)
    for j, name in enumerate(header[1:], start=1):
        assert np.array_equal(rows[:, j], kept[name]) and np.array_equal(frame[name].to_numpy(), kept[name]), name
    # the digits a fixed 15 significant digits lose are there: the file differs from the %.15g text
    assert any(len(v.lstrip("-").split("e")[0].replace(".", "").lstrip("0")) > 15
               for v in path.read_text().splitlines()[-1].split(","))


@pytest.mark.parametrize("n", [2, 7, 129, 1000, 20011])
@pytest.mark.parametrize("window", [1, 8, 333, 4096])
def test_streaming_indices_are_the_whole_array_indices(n, window):
    rng = np.random.default_rng(n)
    t0, h = 0.25, 1 / 2500
    t = t0 + np.arange(n) * h
    x = np.cumsum(rng.standard_normal(n)) * 1e-6
    x_ref = np.minimum(np.arange(n), n // 3) * 1e-7  # moves, then holds: a step-like reference
    e, u = x - x_ref, rng.standard_normal(n)
    valid, m_star = (np.arange(n) >= n // 2).astype(float), rng.uniform(1.0, 5.0, n)
    acc = metrics.StreamingIndices(n, t0, h, mass=True, steplike=True)
    for a in range(0, n, window):
        s = slice(a, a + window)
        acc.add(e[s], u[s], valid=valid[s], m_star=m_star[s], x=x[s], x_ref=x_ref[s])
    assert acc.indices() == metrics.indices(t, e, u)  # bit for bit: numpy's pairwise sums, walked in order
    assert acc.mass_switch() == metrics.mass_switch(t, e, valid, m_star, x, x_ref)


def test_pairwise_sum_is_numpys():
    values = np.random.default_rng(0).uniform(0.0, 1e3, 100_003) ** 2
    acc = metrics.PairwiseSum(len(values))
    for a in range(0, len(values), 997):
        acc.add(values[a:a + 997])
    assert acc.value() == np.sum(values)
    partial = metrics.PairwiseSum(10)  # fewer values than announced (a run that stopped): their sum
    partial.add(values[:6])
    assert partial.value() == np.sum(values[:6])


def test_a_record_too_large_for_memory_is_refused_before_the_run():
    t0 = time.monotonic()
    with pytest.raises(api.ConfigurationError, match=r"would take \d.* GB in memory .* give an output folder "
                                                     r"\(out=, on the command line --out\)"):
        api.simulate("ch2-p2p-pid", stop_time=1e5, backend="core")
    assert time.monotonic() - t0 < 30  # refused, not run


def test_a_long_streamed_run_stays_small(tmp_path):
    """200 s (500 001 rows): in memory the record alone would take ~100 MB; streamed, the process stays
    well below 200 MB."""
    # VmHWM, the peak of this process's own memory (ru_maxrss would include the forking test process's)
    code = ("from orchestrate import api; "
            f"res = api.simulate('ch2-p2p-pid', stop_time=200.0, backend='core', out={str(tmp_path)!r}); "
            "assert res.streamed is not None; "
            "print(next(line.split()[1] for line in open('/proc/self/status') if line.startswith('VmHWM')))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    peak_mb = int(p.stdout.split()[-1]) / 1024
    assert peak_mb < 200, f"peak RSS {peak_mb:.0f} MB"
    assert len((tmp_path / "results.csv").read_text().splitlines()) == 1 + 500_001


# -- size-like parameters bounded, memory running out said so -------------------------------------------

def test_a_huge_batch_window_is_refused_before_anything_is_allocated(tmp_path, capsys):
    toml = "orchestrate/scenarios/bench/ch2-p2p-sdcarc-estimator.toml"
    code = main(["run", toml, "--backend", "core", "--stop-time", "0.01", "--out", str(tmp_path / "o"),
                 "--set", "estimator.batch_mode=auto", "--set", "estimator.auto_settle_window=200000000",
                 "--set", "estimator.auto_stride=1"])
    err = capsys.readouterr().err
    # refused by the checks before the run (a user error: exit 2), so no row is allocated
    assert code == 2 and "parameter 'auto_settle_window' = 200000000 is invalid: allowed a finite integer " \
        "in [1, 10000000]" in err and "Traceback" not in err
    assert not (tmp_path / "o" / "results.csv").exists()
    code = main(["run", toml, "--backend", "core", "--stop-time", "0.01", "--out", str(tmp_path / "p"),
                 "--set", "estimator.batch_mode=auto", "--set", "estimator.auto_settle_window=10000000",
                 "--set", "estimator.auto_stride=1"])
    err = capsys.readouterr().err
    assert code == 2 and "at most 4096 checkpoints of the running m per window (MAX_CHECKPOINTS)" in err


def test_running_out_of_memory_in_a_component_says_what_ran_out(tmp_path, capsys, monkeypatch):
    from fmus.registry import FMUS

    cls = FMUS["Plant"].core_class()

    def exhausted(self, t, h):
        raise MemoryError()

    monkeypatch.setattr(cls, "step", exhausted)
    code = main(["run", "ch2-p2p-pid", "--backend", "core", "--stop-time", "0.01", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    failure = json.loads((tmp_path / "o" / "failure.json").read_text())
    assert code == 1 and failure["component"] == "plant"
    assert "the process ran out of memory in this call (MemoryError)" in failure["message"], failure
    assert "Traceback" not in err
