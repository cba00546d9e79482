"""Discrete regressor filters (spec §4.4): Tustin H_f1 with [y, dy] states and Tustin H_f2."""
import math

import numpy as np
import pytest

from fmus.common.filters import HighPass1, LowPass2

H = 1.0 / 2500.0
W = 2.0 * math.pi * 30.0


def run(f, x):
    ys, dys = [], []
    for v in x:
        f.step(float(v))
        ys.append(f.y)
        dys.append(getattr(f, "dy", 0.0))
    return np.array(ys), np.array(dys)


def test_lowpass_dc_gain_and_consistent_derivative():
    f = LowPass2(W, 0.707, H)
    rng = np.random.default_rng(1)
    y, dy = run(f, np.r_[np.ones(3000), rng.normal(size=2000)])
    assert y[2999] == pytest.approx(1.0, abs=1e-9) and abs(dy[2999]) < 1e-9
    # trapezoidal integration of the state equation: dy is exactly the derivative of y in the Tustin sense
    np.testing.assert_allclose(np.diff(y), 0.5 * H * (dy[1:] + dy[:-1]), rtol=0, atol=1e-12)


@pytest.mark.parametrize("freq", [5.0, 30.0, 200.0])
def test_lowpass_frequency_response_is_the_warped_continuous_one(freq):
    f = LowPass2(W, 0.707, H)
    n = 20000
    t = np.arange(n) * H
    y, dy = run(f, np.sin(2 * math.pi * freq * t))
    wa = 2.0 / H * math.tan(math.pi * freq * H)  # bilinear frequency warping
    s = 1j * wa
    Hc = W**2 / (s * s + 2 * 0.707 * W * s + W**2)
    tail = slice(n // 2, n)
    # least-squares amplitude/phase of the steady-state output
    basis = np.c_[np.sin(2 * math.pi * freq * t), np.cos(2 * math.pi * freq * t)][tail]
    a, b = np.linalg.lstsq(basis, y[tail], rcond=None)[0]
    assert complex(a, b) == pytest.approx(Hc, rel=1e-6, abs=1e-9)
    a, b = np.linalg.lstsq(basis, dy[tail], rcond=None)[0]
    assert complex(a, b) == pytest.approx(s * Hc, rel=1e-6, abs=1e-6)


def test_highpass_blocks_dc_and_decays_with_tau():
    tau = 0.1
    f = HighPass1(tau, H)
    y, _ = run(f, np.ones(int(1.0 / H)))
    assert y[0] == pytest.approx(1.0, rel=2e-3)  # Tustin step response starts at c/(c+1)
    k = int(round(tau / H))
    assert y[k] == pytest.approx(math.exp(-1.0), rel=2e-3)
    assert abs(y[-1]) < 1e-4


@pytest.mark.parametrize("args", [(0.0, 0.7, H), (W, -1.0, H), (W, 0.7, 0.0), (math.inf, 0.7, H)])
def test_lowpass_rejects_bad_arguments(args):
    with pytest.raises(ValueError):
        LowPass2(*args)


def test_highpass_rejects_bad_arguments():
    with pytest.raises(ValueError):
        HighPass1(0.0, H)
    with pytest.raises(ValueError):
        HighPass1(0.1, -H)
