"""Offline identification cores (spec §4.5 Chapter 4 LS, §4.6 LuGre)."""
from __future__ import annotations

import numpy as np
import pytest

from orchestrate.identify import procedures as idf
from fmus.plant.model import LinearMotor

H = idf.H
UNLOADED = dict(m=3.34, B=49.63, Fsc=7.615, d0=-1.536)
LOADED = dict(m=12.40, B=37.82, Fsc=10.29, d0=-0.496)  # §1.5 reference plant, 20 lb load
#: LuGre plant used for §4.6 (the plant defaults: sigma0 1e5 N/m, sigma1 500 N.s/m, alpha2 49.63 N.s/m,
#: F_c = sigma0 alpha0 = 7.615 N, F_s = sigma0 (alpha0 + alpha1) = 11.415 N, v_s = 0.01 m/s) on the
#: nm stage of §1.4 (1 nm encoder), where the pre-sliding response of ~10 µm is resolved.
LUGRE = dict(friction_model="lugre", encoder_resolution=1e-9)
LUGRE_TRUE = dict(Fc=7.615, Fs=7.615 + 3.8, v_s=0.01, alpha2=49.63, sigma0=1e5, sigma1=500.0,
                  alpha0=7.615e-5, alpha1=3.8e-5)


def test_square_waves_of_table_4_1():
    t = np.array([0.0, 0.2, 0.3, 0.6, 4.0, 6.0])
    np.testing.assert_array_equal(idf.square_wave("normal", t), [1, 1, -1, 1, 1, 1])
    np.testing.assert_array_equal(idf.square_wave("one_direction", t), [0.8, 0.8, 0.8, 0.8, 0.8, 0])
    with pytest.raises(ValueError):
        idf.square_wave("fast", t)


def test_stepper_accepts_instance_or_parameters():
    step, x0 = idf.stepper(LinearMotor(encoder_resolution=0.0))
    assert x0 == 0.0 and step(1.0) > 0.0
    with pytest.raises(TypeError):
        idf.stepper(LinearMotor(), m=3.0)


def test_chapter4_recovers_coulomb_viscous_parameters_and_kf():
    """§4.5 with the 'normal' input, 1 µm encoder, 6 s records fitted on 1–6 s (five 1 s segments)."""
    r = idf.chapter4(idf.factory(**UNLOADED), idf.factory(**LOADED), dm=LOADED["m"] - UNLOADED["m"],
                     inputs=("normal",), duration=6.0, fit=(1.0, 6.0))
    assert r["Kf"] == pytest.approx(27.79, rel=0.05)
    for got, true in ((r["unloaded"], UNLOADED), (r["loaded"], LOADED)):
        for k, v in true.items():
            assert got[k] == pytest.approx(v, rel=0.05), (k, got[k], v)
    rec = r["records"][("unloaded", "normal")]
    assert rec["theta_k_segments"].shape == (5, 4)
    # LHS sign convention of d0k (§0.3): positive for the canonical d0 = -1.536 N
    assert rec["theta_k"][3] > 0
    assert rec["delta_bound"] < 0.05  # V; the plant has no unmodelled terms here


@pytest.mark.slow
def test_chapter4_full_procedure_all_inputs():
    """All four Table 4.1 inputs, 32 s records fitted on 22–32 s, as §4.5 proposes."""
    r = idf.chapter4(idf.factory(**UNLOADED), idf.factory(**LOADED), dm=LOADED["m"] - UNLOADED["m"])
    assert r["Kf"] == pytest.approx(27.79, rel=0.05)
    for load, true in (("unloaded", UNLOADED), ("loaded", LOADED)):
        for k, (lo, hi) in r["ranges"][load].items():
            assert lo <= r[load][k] <= hi
            assert true[k] == pytest.approx(r[load][k], rel=0.05)
    lumped = r["records"][("unloaded", "one_direction")]["theta_k"]
    assert lumped.shape == (3,)


def test_lugre_identification_within_20_percent():
    r = idf.lugre(idf.factory(**LUGRE), Kf=27.79, speeds=idf.speed_grid(1e-3, 1.0, 16))
    nom = r["nominal"]
    for k, v in LUGRE_TRUE.items():
        assert nom[k] == pytest.approx(v, rel=0.20), (k, nom[k], v)
        lo, hi = r["range"][k]
        assert lo <= nom[k] <= hi
    assert r["nominal"]["d0"] == pytest.approx(-1.536, rel=0.05)
    # the static curve alone is much better than 20 %
    for d in ("positive", "negative"):
        fit = r["static"][d]
        for k in ("Fc", "Fs", "v_s", "alpha2"):
            assert fit[k] == pytest.approx(LUGRE_TRUE[k], rel=0.02), (d, k, fit[k])


def test_stribeck_fit_on_exact_curve():
    v = idf.speed_grid(1e-4, 1.0, 30)
    F = 5.0 + 2.0 * np.exp(-(v / 0.02) ** 2) + 30.0 * v
    fit = idf.fit_stribeck(v, F)
    assert fit["Fc"] == pytest.approx(5.0, rel=1e-6) and fit["Fs"] == pytest.approx(7.0, rel=1e-6)
    assert fit["v_s"] == pytest.approx(0.02, rel=1e-5) and fit["alpha2"] == pytest.approx(30.0, rel=1e-6)
    with pytest.raises(ValueError):
        idf.fit_stribeck(-v, F)


def test_presliding_fit_on_linear_plant():
    """A linear mass-spring-damper stepped exactly (ZOH) is fitted exactly."""
    m, c, k, Kf = 3.34, 550.0, 1e5, 27.79
    A = np.array([[0.0, 1.0], [-k / m, -c / m]])
    # exact ZOH discretization via the matrix exponential of the augmented matrix
    M = np.zeros((3, 3))
    M[:2, :2], M[1, 2] = A * H, Kf / m * H
    from numpy.linalg import eig
    w, V = eig(M)
    E = (V @ np.diag(np.exp(w)) @ np.linalg.inv(V)).real
    Ad, Bd = E[:2, :2], E[:2, 2]
    s = np.zeros(2)

    def step(u):
        s[:] = Ad @ s + Bd * u
        return float(s[0])

    r = idf.presliding_step(step, 0.0, 0.0, 0.2)
    assert Kf / r["gain"] == pytest.approx(k, rel=1e-6)
    assert r["omega_n"] == pytest.approx(np.sqrt(k / m), rel=1e-6)
    assert 2 * r["zeta"] * r["omega_n"] * m == pytest.approx(c, rel=1e-6)
