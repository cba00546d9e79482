"""Trajectories of spec §5: limits, continuity, periodicity."""
import numpy as np
import pytest

from fmus.trajectory.profiles import SineSquaredMove, Trajectory

H = 1.0 / 2500.0


def sample(**params):
    tr = Trajectory(**params)
    tr.initialize(0.0)
    n = int(round(6.0 / H))
    out = np.empty((n, 3))
    for k in range(n):
        out[k] = tr.x_d, tr.v_d, tr.a_d
        tr.step(k * H, H)
    return out


@pytest.mark.parametrize("D,V,A,Tm", [(0.4, 1.0, 12.0, 0.5667), (0.1, 0.02, 0.1, 5.4), (0.4, 0.8, 4.0, 0.9),
                                      (0.4, 1.0, 8.0, 0.65), (0.4, 1.0, 5.0, 0.8)])
def test_move_times_match_spec_table(D, V, A, Tm):
    assert SineSquaredMove(D, V, A).Tm == pytest.approx(Tm, abs=1e-4)


def test_p2p_limits_continuity_and_consistency():
    s = sample()
    x, v, a = s.T
    assert x.min() >= -1e-12 and x.max() <= 0.4 + 1e-12
    assert np.abs(v).max() <= 1.0 + 1e-9 and np.abs(a).max() <= 12.0 + 1e-9
    # continuous position, velocity and acceleration: no jumps beyond what the limits allow in one step
    assert np.abs(np.diff(x)).max() <= 1.0 * H * 1.0001
    assert np.abs(np.diff(v)).max() <= 12.0 * H * 1.0001
    # v and a are the derivatives of x and v
    assert np.allclose(np.gradient(x, H)[5:-5], v[5:-5], atol=2e-4)
    assert np.allclose(np.gradient(v, H)[5:-5], a[5:-5], atol=0.05)


def test_p2p_is_periodic_back_and_forth():
    tr = Trajectory()
    tr.initialize(0.0)
    period = 2 * (SineSquaredMove(0.4, 1.0, 12.0).Tm + 1.5)
    for t in (0.01, 0.3, 1.0, 2.2, 2.5, 3.9):
        tr._publish(t)
        first = (tr.x_d, tr.v_d, tr.a_d)
        tr._publish(t + 3 * period)
        assert np.allclose(first, (tr.x_d, tr.v_d, tr.a_d), atol=1e-9)
    tr._publish(1.0)
    assert tr.x_d == pytest.approx(0.4)
    tr._publish(period / 2 + 0.3)
    assert tr.v_d < 0.0


def test_step_reference():
    s = sample(profile="step")
    assert s[0, 0] == pytest.approx(0.1) and s[0, 1] == pytest.approx(1.36)
    k = int(round(0.08 / H))
    assert s[k, 1] == 0.0 and np.all(s[:, 2] == 0.0)
