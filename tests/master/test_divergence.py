"""The divergence check's rule on hand-made series (orchestrate.cosim.divergence), and the ranges the
project's cores state for their outputs."""
from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest

from fmus.controller.block import Controller
from fmus.estimator.block import Estimator
from fmus.plant.model import LinearMotor
from orchestrate.cosim.components import Binding
from orchestrate.cosim.divergence import (FLOOR, GROWTH_STEPS, LIMIT, SCAN_ROWS, Divergence, DivergenceError, Range,
                                          Watch)
from orchestrate.cosim.plan import Plan

H = 1.0 / 2500.0


def _watch(outputs: dict[str, tuple[str, ...]], ranges: dict | None = None, factors: dict | None = None,
           record_every: int = 1) -> tuple[Watch, ctypes.Array]:
    """A watch over components with these outputs (no inputs), every output unbounded of scale 1 unless
    ``ranges`` ({(component, output): Range}) says otherwise."""
    bindings, offset = {}, 0
    for name, outs in outputs.items():
        bindings[name] = Binding(inputs=(), outputs=outs, offset=offset, routes=())
        offset += len(outs)
    plan = Plan(components={}, parameters={}, feedthrough=(), others=tuple(outputs), columns=tuple(
        f"{n}.{o}" for n, outs in outputs.items() for o in outs), bindings=bindings, events=(), start_time=0.0,
        step_size=H, n_steps=10 ** 6, jacobi=False, factors=factors, record_every=record_every)
    given = ranges or {}
    cur = (ctypes.c_double * offset)()
    return Watch(plan, cur, {n: {o: given.get((n, o), Range()) for o in outs} for n, outs in outputs.items()}), cur


def _feed(watch: Watch, cur: ctypes.Array, series: np.ndarray) -> int | None:
    """Run ``series`` (one row per grid instant) through the watch as the loop does; the grid instant of
    the verdict, or None."""
    try:
        for k, row in enumerate(series):
            cur[:] = list(row)
            watch.rows[k - watch.base] = cur
            if k + 1 == watch.scan_at:
                watch.scan(k + 1)
        watch.scan(len(series))
    except DivergenceError as e:
        return e.divergence.tick
    return None


def _one(values, rng: Range | None = None) -> int | None:
    w, cur = _watch({"c": ("y",)}, {("c", "y"): rng} if rng else None)
    return _feed(w, cur, np.asarray(values, dtype=float)[:, None])


def test_an_estimate_adapting_from_zero_is_not_a_divergence():
    # the series that stopped ch2-p2p-sdcarc-tuned at 1.2 ms: 0, -3.3e-6, -5.4e-5, -0.363, then settling
    theta = [0.0, -3.3e-6, -5.4e-5, -0.362673, -0.37, -0.38, -0.375] * 3
    assert _one(theta) is None
    assert _one(theta, Range(-10.0, 10.0, 10.0, "model")) is None


def test_an_output_inside_its_range_never_diverges_whatever_it_does():
    x = 1e-3 * 2.5 ** np.arange(30)  # 2.5-fold per step for 30 steps, to 3.5e8
    assert _one(x, Range(-1e9, 1e9, 1e9, "model")) is None
    assert _one(x) is not None, "the same series without a range is growth"


def test_a_value_beyond_its_range_stops_at_that_step():
    w, cur = _watch({"c": ("u",)}, {("c", "u"): Range(-10.0, 10.0, 10.0, "model")})
    series = np.r_[np.full(2000, 10.0), 10.5, np.zeros(10)][:, None]
    with pytest.raises(DivergenceError) as e:
        for k, row in enumerate(series):
            cur[0] = row[0]
            w.rows[k - w.base] = cur
            if k + 1 == w.scan_at:
                w.scan(k + 1)
        w.scan(len(series))
    d = e.value.divergence
    assert (d.tick, d.kind, d.value) == (2000, "beyond its range", 10.5)
    assert "outside [-10, 10], the range its model keeps it in" in e.value.failure["message"]


def test_a_non_finite_value_stops_at_that_step():
    assert _one(np.r_[np.ones(1500), np.nan, np.ones(5)]) == 1500
    assert _one(np.r_[np.ones(5), np.inf], Range(-10.0, 10.0, 10.0, "model")) == 5


def test_geometric_growth_stops_at_the_step_that_ends_the_run_beyond_the_limit():
    # fourfold per step from 1e-4 (below the floor, not counted) : 4e-4, 1.6e-3 (first counted), ...
    x = 1e-4 * 4.0 ** np.arange(30)
    first = int(np.argmax(x >= FLOOR))  # growth counts from the step after it
    tick = _one(np.r_[np.zeros(3), x])
    run_end = first + GROWTH_STEPS
    end = max(run_end, int(np.argmax(x > LIMIT)))
    assert tick == 3 + end


@pytest.mark.parametrize("start", [SCAN_ROWS - 3, SCAN_ROWS - 1, SCAN_ROWS, 2 * SCAN_ROWS - 6])
def test_a_growth_run_across_scans_is_found_at_the_same_step(start):
    x = 0.01 * 3.0 ** np.arange(20)
    series = np.r_[np.full(start, 0.01), x, np.zeros(5)]
    expected = start + int(np.argmax((np.arange(20) >= GROWTH_STEPS) & (x > LIMIT)))
    assert _one(series) == expected


def test_signals_that_rise_and_fall_are_not_divergences():
    t = np.arange(20000) * H
    assert _one(1e4 * np.sin(2 * np.pi * 3.0 * t)) is None  # large, through zero, no declared scale
    assert _one(1e9 * t ** 3) is None  # a cubic rise from rest to 8e9
    # a stick-slip acceleration: tenfold per step for three steps, back to values it had before
    a = np.tile(np.r_[50.0, 1e-5, 1e-4, 1e-3, 1e-2, 50.0, 40.0], 500)
    assert _one(a) is None


def test_a_slower_component_is_judged_on_its_own_steps():
    """Every 4 grid instants a step of ``slow``, its outputs held between: growing threefold per step
    of it is growth, although the rows show it unchanged three times out of four."""
    w, cur = _watch({"fast": ("y",), "slow": ("y",)}, factors={"fast": 1, "slow": 4})
    steps = 0.01 * 3.0 ** np.arange(20)
    held = np.repeat(steps, 4)
    series = np.c_[np.ones(len(held)), held]
    tick = _feed(w, cur, series)
    j = int(np.argmax((np.arange(20) >= GROWTH_STEPS) & (steps > LIMIT)))
    assert tick == 4 * j
    # the same rows for a component stepping at every instant: ratio 1 three times out of four
    w, cur = _watch({"fast": ("y",), "other": ("y",)})
    assert _feed(w, cur, series) is None


def test_the_rows_kept_end_at_the_verdict_whatever_the_record_rate():
    w, _ = _watch({"c": ("y",)}, record_every=10)
    d = Divergence("c", "y", 57, 57 * H, "growth", 2e3, Range())
    assert w.rows_through(d) == 6, "rows 0..5 (instants 0..50) lie at or before instant 57"


def test_the_cores_state_the_ranges_their_projections_and_limits_keep():
    assert LinearMotor(u_max=7.5).output_bounds() == {"u_amp": (-7.5, 7.5)}
    c = Controller(law="sdcarc", u_limit=9.0, **{"sdcarc.d0_min": -3.0, "sdcarc.d0_max": 4.0})
    b = c.output_bounds()
    assert b["u"] == (-9.0, 9.0) and b["theta_hat_3"] == (-3.0, 4.0) and "theta_hat_4" not in b
    assert "theta_hat_4" in Controller(law="lugre_arc", **{"lugre_arc.use_d0": True}).output_bounds()
    assert "theta_hat_4" not in Controller(law="lugre_arc").output_bounds()
    assert Controller(law="pid").output_bounds().keys() == {"u", "stage"}
    e = Estimator().output_bounds()
    assert e["m_star"][0] < e["m_star"][1] and e["m_star_valid"] == (0.0, 1.0)
    assert all(math.isfinite(x) for lo_hi in b.values() for x in lo_hi)


@pytest.mark.fmu
@pytest.mark.parametrize("name, sets, record_rate", [
    ("ch2-p2p-sdcarc-tuned", {"plant.m": 3.0, "plant.noise_seed": 5}, None),  # theta_hat_3 adapting from 0
    ("ch2-p2p-sdcarc-tuned", {"plant.noise_seed": 6}, None),
    ("ch2-p2p-pid", {}, 1250.0),  # rows spanning two steps each
    ("ch2-p2p-sdcarc", {}, 1250.0),
])
def test_the_runs_that_were_stopped_run_on(fmu_dir, name, sets, record_rate):
    from orchestrate import api

    res = api.simulate(api.load(name).set_many(sets), stop_time=0.5, backend="core", fmu_dir=fmu_dir,
                       record_rate=record_rate, plot=False)
    assert res.failure is None and res.time[-1] == pytest.approx(0.5)


def test_the_ranges_come_from_the_model_description_and_our_cores():
    from types import SimpleNamespace as V

    from orchestrate.cosim.components import Interface
    from orchestrate.cosim.divergence import output_ranges

    def iface(model, variables):
        return Interface(path=None, model_name=model, guid="", model_identifier=model, variables=variables,
                         inputs=(), outputs=tuple(variables), input_deps=frozenset())

    third = iface("Amp", {"y": V(min="-1", max="1", nominal=None), "z": V(min=None, max=None, nominal="50"),
                          "w": V(min=None, max=None, nominal=None), "bad": V(min="abc", max="-3", nominal="nan")})
    plant = iface("Plant", {o.name: V(min=None, max=None, nominal=None) for o in LinearMotor.OUTPUTS})
    bindings = {"amp": Binding((), tuple(third.outputs), 0, ()), "plant": Binding((), plant.outputs, 4, ())}
    plan = Plan(components={"amp": third, "plant": plant}, parameters={"amp": {}, "plant": {"u_max": 6.0}},
                feedthrough=(), others=("amp", "plant"), columns=(), bindings=bindings, events=(), start_time=0.0,
                step_size=H, n_steps=1, jacobi=False)
    r = output_ranges(plan)
    assert r["amp"]["y"] == Range(-1.0, 1.0, 1.0, "declared")
    assert r["amp"]["z"] == Range(scale=50.0) and r["amp"]["w"] == Range()
    assert r["amp"]["bad"] == Range(-math.inf, -3.0, 3.0, "declared"), "an unreadable bound is no bound"
    assert r["plant"]["u_amp"] == Range(-6.0, 6.0, 6.0, "model") and r["plant"]["x"] == Range()


def test_a_one_sided_range_is_a_bound_on_that_side():
    assert _one(np.r_[np.ones(10), -0.5], Range(0.0, math.inf, 1.0, "declared")) == 10
    assert _one(np.r_[np.ones(10), 1e30 * np.ones(3)], Range(0.0, math.inf, 1.0, "declared")) is None
