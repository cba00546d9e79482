"""sigma1 / sigma2 (spec §2.1, §2.2): the required properties over dense grids."""
import numpy as np
import pytest

from fmus.common.saturation import sigma1, sigma1_m1, sigma2, sigma2_l22

SETS1 = {"sarc": (500.0, 50e-6, 70e-6), "sdcarc": (750.0, 25e-6, 30e-6)}


def _s1(z, k1, L11, L12):
    vals = np.array([sigma1(x, k1, L11, L12) for x in z])
    return vals[:, 0], vals[:, 1]


@pytest.mark.parametrize("name", SETS1)
def test_sigma1_properties(name):
    k1, L11, L12 = SETS1[name]
    M1 = sigma1_m1(k1, L11, L12)
    z = np.linspace(-4 * L12, 4 * L12, 40001)
    s, ds = _s1(z, k1, L11, L12)
    lin = np.abs(z) < L11
    assert np.array_equal(s[lin], k1 * z[lin])                          # (i)
    nz = z != 0.0
    assert np.all(z[nz] * s[nz] > 0.0)                                  # (ii)
    assert np.all(np.abs(s) <= M1 * (1 + 1e-15))                        # (iii)
    inner = np.abs(z) < L12
    assert np.all(np.abs(ds[inner]) <= k1) and np.all(ds[~inner] == 0.0)  # (iv)
    assert np.all(np.diff(s) >= 0.0)                                    # non-decreasing
    # C1: the returned derivative is the derivative of the returned value (central differences)
    dz = z[1] - z[0]
    fd = (s[2:] - s[:-2]) / (2 * dz)
    assert np.max(np.abs(fd - ds[1:-1])) < 1e-3 * k1
    # continuity of value and slope at the knots
    for a in (L11, L12):
        lo, hi = sigma1(a * (1 - 1e-12), k1, L11, L12), sigma1(a * (1 + 1e-12), k1, L11, L12)
        assert abs(lo[0] - hi[0]) < 1e-12 and abs(lo[1] - hi[1]) < 1e-6 * k1
    # odd symmetry
    s_neg, ds_neg = _s1(-z, k1, L11, L12)
    assert np.allclose(s_neg, -s) and np.allclose(ds_neg, ds)


def test_sigma1_reproduces_thesis_M1():
    # SARC: M1 = 1.2 k1 L11 = 0.030; SDCARC: printed 0.0206 (§3.4)
    assert sigma1_m1(*SETS1["sarc"]) == pytest.approx(1.2 * 500 * 50e-6, rel=1e-12)
    assert sigma1_m1(*SETS1["sarc"]) == pytest.approx(0.030, rel=1e-12)
    assert round(sigma1_m1(*SETS1["sdcarc"]), 4) == 0.0206
    for k1, L11, L12 in SETS1.values():
        assert sigma1(1.0, k1, L11, L12)[0] == pytest.approx(sigma1_m1(k1, L11, L12), rel=1e-15)


SETS2 = {"sarc": (1100.0, 1300.0, 0.015, 20.69), "sdcarc": (1350.0, 1550.0, 0.0094, 20.84)}


@pytest.mark.parametrize("name", SETS2)
@pytest.mark.parametrize("bounded", [False, True])
def test_sigma2_properties(name, bounded):
    k21, k22, L21, M2 = SETS2[name]
    L22 = sigma2_l22(k21, k22, L21, M2)
    assert L21 < L22
    z = np.linspace(-3 * L22, 3 * L22, 30001)
    s = np.array([sigma2(x, k21, k22, L21, L22, bounded) for x in z])
    lin = np.abs(z) < L21
    assert np.allclose(s[lin], k21 * z[lin], rtol=1e-15, atol=0)       # (i)
    mid = (np.abs(z) >= L21) & (np.abs(z) <= L22)
    slope = np.diff(s) / np.diff(z)
    mids = mid[:-1] & mid[1:]
    assert np.all(slope[mids] >= k21 * (1 - 1e-9))                      # (ii) slope
    for sgn in (1.0, -1.0):
        assert sigma2(sgn * L22, k21, k22, L21, L22, bounded) == pytest.approx(sgn * M2, rel=1e-12)  # (ii)
    out = np.abs(z) > L22
    assert np.all(np.abs(s[out]) >= M2 * (1 - 1e-12))                   # (iii)
    if bounded:
        assert np.allclose(np.abs(s[out]), M2, rtol=1e-12)
    else:
        assert np.all(slope[out[:-1] & out[1:]] == pytest.approx(k22, rel=1e-6))
    # continuity: no jump larger than the steepest slope allows
    assert np.max(np.abs(np.diff(s))) <= k22 * (z[1] - z[0]) * (1 + 1e-6)
    assert np.allclose([sigma2(-x, k21, k22, L21, L22, bounded) for x in z], -s)
