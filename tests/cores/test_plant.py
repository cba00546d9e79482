"""Plant core: accuracy against an independent stiff solver, sensor model, parameter checks."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmus.common.contract import ParameterError
from fmus.common.friction import smooth_sign
from fmus.plant.model import LinearMotor

H = 1.0 / 2500.0


def square_wave(t, amp=1.0, period=0.5):
    return amp if math.fmod(t, period) < period / 2 else -amp


def simulate_core(params, stop=2.0):
    p = LinearMotor(encoder_resolution=0.0, **params)
    p.initialize(0.0)
    n = int(round(stop / H))
    xs = np.empty(n + 1)
    xs[0] = p.x
    for k in range(n):
        t = k * H
        p.u = square_wave(t)
        p.step(t, H)
        xs[k + 1] = p.x
    return xs


def reference(params, stop=2.0):
    """solve_ivp Radau (rtol 1e-10) on each interval where the square-wave input is constant."""
    c = LinearMotor(**params).cfg
    lugre = c.friction_model == "lugre"

    def rhs(t, s, u):
        x, v, z = s
        f = c.Kf * u + c.d0
        if lugre:
            g = c.alpha0 + c.alpha1 * math.exp(-(v / c.v_s) ** 2)
            dz = v - abs(v) * z / g
            f -= c.sigma0 * z + c.sigma1 * dz + c.alpha2 * v
        else:
            dz = 0.0
            f -= c.B * v + c.Fsc * smooth_sign(v)
        return [v, f / c.m, dz]

    period, n = 0.5, int(round(stop / H))
    times = np.arange(n + 1) * H
    xs = np.empty(n + 1)
    s = [0.0, 0.0, 0.0]
    xs[0] = 0.0
    per_half = int(round(period / 2 / H))
    for seg in range(int(math.ceil(n / per_half))):
        k0, k1 = seg * per_half, min((seg + 1) * per_half, n)
        u = square_wave(times[k0] + 1e-9)
        sol = solve_ivp(rhs, (times[k0], times[k1]), s, method="Radau", rtol=1e-10, atol=1e-13,
                        t_eval=times[k0:k1 + 1], args=(u,))
        xs[k0:k1 + 1] = sol.y[0]
        s = sol.y[:, -1]
    return xs


@pytest.mark.parametrize("model", ["coulomb_viscous", "lugre"])
def test_plant_matches_stiff_reference(model):
    params = {"friction_model": model}
    err = np.max(np.abs(simulate_core(params) - reference(params)))
    # measured: 4.4e-11 m (Coulomb–viscous), 5.3e-11 m (LuGre, 10 sub-steps refined 8x at reversals)
    assert err <= 1e-10, f"{model}: max |dx| = {err:.3e} m over 2 s"


def test_lugre_reversal_refinement_is_where_the_accuracy_comes_from():
    """Uniform 10 sub-steps lose two orders at the |v| kink; refining only the sub-steps that straddle a
    reversal recovers them (4x refined = uniform 40, sub-step for sub-step at the reversals)."""
    ref = reference({"friction_model": "lugre"})

    def err(**kw):
        return np.max(np.abs(simulate_core({"friction_model": "lugre", **kw}) - ref))

    uniform10, uniform40 = err(reversal_refine=1), err(reversal_refine=1, substeps=40)
    refined4 = err(reversal_refine=4)
    assert uniform10 > 3 * uniform40
    assert refined4 == pytest.approx(uniform40, rel=0.05)
    p = LinearMotor(friction_model="lugre", encoder_resolution=0.0)
    p.initialize(0.0)
    taken = []
    for k in range(2500):
        p.u = square_wave(k * H)
        p.step(k * H, H)
        taken.append(p.substeps_taken)
    assert min(taken) == 10 and max(taken) > 10  # refined only at some steps
    assert np.mean(taken) < 20


def test_lugre_with_physical_stiffness_stays_bounded():
    """sigma0 = 1e6 N/m would break fixed RK4 x10 at 0.4 ms; the adaptive sub-step count must hold."""
    p = LinearMotor(friction_model="lugre", sigma0=1e6, alpha0=7.6e-6, alpha1=3.8e-6, encoder_resolution=0.0)
    p.initialize(0.0)
    zmax = p.cfg.alpha0 + p.cfg.alpha1
    for k in range(2500):
        p.u = square_wave(k * H, amp=2.0)
        p.step(k * H, H)
        assert abs(p.z) <= zmax * (1 + 1e-6) and math.isfinite(p.v)


def test_encoder_quantizes_and_noise_is_seeded():
    p = LinearMotor(encoder_resolution=1e-6)
    p.initialize(0.0)
    p.x = 1.23456789e-3
    p._publish()
    assert p.x_meas == pytest.approx(1.235e-3, abs=1e-15)

    def trace(seed):
        q = LinearMotor(noise_std=2e-6, noise_seed=seed)
        q.initialize(0.0)
        out = []
        for k in range(200):
            q.u = 1.0
            q.step(k * H, H)
            out.append(q.x_meas)
        return out

    assert trace(1) == trace(1)
    assert trace(1) != trace(2)


def test_amplifier_limit_applies_to_command_plus_disturbance():
    p = LinearMotor()
    p.initialize(0.0)
    p.u, p.u_dist = 8.0, 6.0
    p.step(0.0, H)
    assert p.u_amp == 10.0


@pytest.mark.parametrize("name,value", [("m", 0.0), ("m", -1.0), ("m", float("nan")), ("B", float("inf")),
                                        ("friction_model", "dahl"), ("substeps", 2.5)])
def test_bad_parameters_are_refused_by_name(name, value):
    with pytest.raises(ParameterError) as e:
        LinearMotor(**{name: value})
    assert e.value.name == name and "allowed" in str(e.value)


def test_unknown_parameter_is_refused():
    with pytest.raises(ParameterError, match="mass"):
        LinearMotor(mass=3.0)


def test_lugre_initial_bristle_outside_bound_is_refused():
    with pytest.raises(ParameterError, match="z0"):
        LinearMotor(friction_model="lugre", z0=1.0)
