"""Step-like (bang–coast–bang) trajectory with online replanning (spec §5.4)."""
from __future__ import annotations

import numpy as np
import pytest

from fmus.common.contract import ParameterError
from fmus.controller.block import Controller
from fmus.estimator.block import Estimator
from fmus.plant.model import LinearMotor
from fmus.trajectory.profiles import Trajectory
from fmus.trajectory.steplike import BangCoastBang

H = 1.0 / 2500.0
U_BD, M_U, V, D = 277.9, 12.4, 1.36, 0.4


def run_traj(m_star=None, t_valid=None, stop=0.5, **params):
    tr = Trajectory(profile="steplike", **params)
    tr.initialize(0.0)
    n = int(round(stop / H))
    out = np.empty((n, 3))
    for k in range(n):
        t = k * H
        out[k] = tr.x_d, tr.v_d, tr.a_d
        if m_star is not None and t >= t_valid:
            tr.m_star, tr.m_star_valid = m_star, 1.0
        tr.step(t, H)
    return out, tr


def test_plan_before_identification():
    out, tr = run_traj()
    x, v, a = out.T
    A = U_BD / M_U
    assert np.abs(a).max() == pytest.approx(A)
    assert v.max() == pytest.approx(V) and v.min() >= 0.0
    assert x[-1] == pytest.approx(D, abs=1e-12) and v[-1] == 0.0
    assert np.abs(np.diff(x)).max() <= V * H * (1 + 1e-9)
    assert np.abs(np.diff(v)).max() <= A * H * (1 + 1e-9)
    assert tr.replanned_at is None
    assert tr.limits() == (V, pytest.approx(A))


def test_bang_coast_bang_distance_and_times():
    p = BangCoastBang(0.0, 0.0, 0.0, D, V, U_BD / M_U)
    assert p.at(p.t_end)[0] == pytest.approx(D)
    assert p.T1 == pytest.approx(V / (U_BD / M_U)) and p.T1 == pytest.approx(p.T3)
    short = BangCoastBang(0.0, 0.0, 0.0, 0.01, V, 10.0)  # no room to reach V: triangle
    assert short.T2 == pytest.approx(0.0, abs=1e-12) and short.Vp == pytest.approx(np.sqrt(10.0 * 0.01))
    assert short.at(short.t_end + 1.0) == (0.01, 0.0, 0.0)


@pytest.mark.parametrize("t_valid", [0.03, 0.1])  # during the acceleration / during the cruise
def test_replanning_is_continuous_and_faster(t_valid):
    m_star = 3.5
    base, _ = run_traj()
    out, tr = run_traj(m_star, t_valid)
    assert tr.replanned_at == pytest.approx(t_valid, abs=H)
    k = int(round(tr.replanned_at / H))
    x, v, a = out.T
    A_new = U_BD / m_star
    # identical up to the replanning instant, continuous x_d and v_d across it
    np.testing.assert_array_equal(out[:k + 1], base[:k + 1])
    assert abs(x[k + 1] - x[k]) <= V * H * (1 + 1e-9)
    assert abs(v[k + 1] - v[k]) <= A_new * H * (1 + 1e-9)
    assert np.abs(np.diff(x)).max() <= V * H * (1 + 1e-9)
    assert np.abs(np.diff(v)).max() <= A_new * H * (1 + 1e-9)
    assert np.abs(a[k + 1:]).max() == pytest.approx(A_new)
    assert x[-1] == pytest.approx(D, abs=1e-12) and v[-1] == 0.0
    t_end_base = np.argmax(base[:, 0] >= D - 1e-12) * H
    t_end = np.argmax(x >= D - 1e-12) * H
    assert t_end < t_end_base


def test_no_replanning_when_clipped_or_braking():
    base, _ = run_traj()
    out, tr = run_traj(M_U, 0.03)  # m* clipped at the upper bound
    assert tr.replanned_at is None
    np.testing.assert_array_equal(out, base)
    t_dec = BangCoastBang(0.0, 0.0, 0.0, D, V, U_BD / M_U).t_decel
    out, tr = run_traj(3.5, t_dec + 0.01)  # deceleration already started
    assert tr.replanned_at is None
    np.testing.assert_array_equal(out, base)


def test_replanning_can_be_disabled_and_uses_x_start():
    base, _ = run_traj(x_start=0.2)
    out, tr = run_traj(3.5, 0.03, x_start=0.2, replan=False)
    assert tr.replanned_at is None
    np.testing.assert_array_equal(out, base)
    assert base[-1, 0] == pytest.approx(0.2 + D)


def test_existing_profiles_ignore_the_new_inputs():
    for prof in ("p2p", "step"):
        a, b = Trajectory(profile=prof), Trajectory(profile=prof)
        a.initialize(0.0)
        b.initialize(0.0)
        b.m_star, b.m_star_valid = 3.3, 1.0
        for k in range(500):
            a.step(k * H, H)
            b.step(k * H, H)
            assert (a.x_d, a.v_d, a.a_d) == (b.x_d, b.v_d, b.a_d)


def test_steplike_parameter_validation():
    with pytest.raises(ParameterError):
        Trajectory(profile="steplike", kappa=1.5)
    with pytest.raises(ParameterError):
        Trajectory(profile="steplike", m_u=0.0)


def test_closed_loop_replanning_with_batch_mass_N175():
    """Step-like run (range (a) design mass) with PID and the fixed N = 175 batch estimate: m* arrives at
    0.07 s, before braking, and the trajectory replans from that sample on."""
    p, tr, c = LinearMotor(), Trajectory(profile="steplike", m_u=M_U), Controller()
    e = Estimator(batch_mode="fixed", N=175, m_l=3.2, m_u=M_U, m_0=7.8)
    for b in (p, tr, c, e):
        b.initialize(0.0)
    xs = []
    for k in range(int(0.6 / H)):
        t = k * H
        c.x_meas, c.x_d, c.v_d, c.a_d = p.x_meas, tr.x_d, tr.v_d, tr.a_d
        c.step(t, H)
        # state blocks (estimator, trajectory, plant) all read their inputs at t_k, then step (as the master)
        e.u, e.x_meas, e.x_d, e.v_d, e.a_d = c.u, p.x_meas, tr.x_d, tr.v_d, tr.a_d
        tr.m_star, tr.m_star_valid = e.m_star, e.m_star_valid
        e.step(t, H)
        xs.append((tr.x_d, tr.v_d))
        p.u = c.u
        p.step(t, H)
        tr.step(t, H)
    assert e.m_star_valid == 1.0 and e.t_m_star == pytest.approx(175 * H)
    assert e.m_star == pytest.approx(3.34, rel=0.25)
    assert tr.replanned_at == pytest.approx(e.t_m_star)
    xs = np.array(xs)
    assert np.abs(np.diff(xs[:, 0])).max() <= V * H * (1 + 1e-9)
    assert xs[-1, 0] == pytest.approx(D)
