"""Estimator block and methods (spec §4.1–§4.4, §8.1)."""
from __future__ import annotations

import math
import random
import zipfile

import numpy as np
import pytest

from fmus.common.contract import ParameterError
from fmus.controller.block import Controller
from orchestrate.identify import procedures as idf
from fmus.estimator.block import Estimator
from fmus.estimator.methods.batch_mass import BatchMass
from fmus.estimator.methods.rls import Rls
from fmus.estimator.regressors import FilteredRegressors
from fmus.plant.model import LinearMotor
from fmus.trajectory.profiles import Trajectory

H = 1.0 / 2500.0
TRUE = {"m": 3.34, "B": 49.63, "Fsc": 7.615, "d0": -1.536}
TRUE_VT = {"theta1": 49.63 / 3.34, "theta2": 7.615 / 3.34, "theta3": -1.536 / 3.34, "b": 27.79 / 3.34}
#: ranges of §5.5: (D, V, A, m_l, m_u)
RANGES = {"a": (0.4, 0.8, 4.0, 3.2, 12.4), "b": (0.4, 1.0, 8.0, 1.5, 6.0), "c": (0.4, 1.0, 12.0, 1.0, 4.0)}
WIDE = dict(m_l=1.0, m_u=12.4, m_0=5.0)


def open_loop(q: float, duration: float):
    """Open-loop 'normal' square wave of Table 4.1 (persistently exciting)."""
    t = np.arange(int(round(duration / H))) * H
    step, x0 = idf.stepper(encoder_resolution=q)
    u = idf.square_wave("normal", t)
    return u, idf.record_open_loop(step, u, x0)


@pytest.fixture(scope="module")
def data_ideal():
    return open_loop(0.0, 20.0)


@pytest.fixture(scope="module")
def data_quantized():
    return open_loop(1e-6, 8.0)


def feed(params: dict, u, x, v_d=1.0, a_d=1.0, n=None, z2=0.0) -> Estimator:
    e = Estimator(**params)
    e.initialize(0.0)
    for k in range(len(u) if n is None else n):
        e.u, e.x_meas, e.v_d, e.a_d, e.z2 = u[k], x[k], v_d, a_d, z2
        e.step(k * H, H)
    return e


def closed_loop(traj: dict, est: dict, stop: float, plant: dict | None = None, t_traj=None):
    """Plant + trajectory + PID controller cores, the estimator stepped like a state block (after the
    controller, reading its command u(k)); returns the estimator and the recorded m_star_valid."""
    p, tr, c, e = LinearMotor(**(plant or {})), Trajectory(**traj), Controller(), Estimator(**est)
    for b in (p, tr, c, e):
        b.initialize(0.0)
    n = int(round(stop / H))
    valid = np.empty(n)
    for k in range(n):
        t = k * H
        c.x_meas, c.x_d, c.v_d, c.a_d = p.x_meas, tr.x_d, tr.v_d, tr.a_d
        c.step(t, H)
        e.u, e.x_meas, e.x_d, e.v_d, e.a_d, e.z2 = c.u, p.x_meas, tr.x_d, tr.v_d, tr.a_d, c.z2
        e.step(t, H)
        valid[k] = e.m_star_valid
        p.u = c.u
        p.step(t, H)
        tr.step(t, H)
    return e, valid


def physical(e):
    return {"m": e.m_hat, "B": e.B_hat, "Fsc": e.Fsc_hat, "d0": e.d0_hat}


def vartheta(e):
    return {"theta1": e.theta1_hat, "theta2": e.theta2_hat, "theta3": e.theta3_hat, "b": e.b_hat}


def assert_within(est: dict, true: dict, rel: dict | float):
    for k, v in true.items():
        tol = rel[k] if isinstance(rel, dict) else rel
        assert est[k] == pytest.approx(v, rel=tol), (k, est[k], v)


# --- recovery on noise-free data -------------------------------------------------------------------
@pytest.mark.parametrize("form", ["mass", "vartheta"])
@pytest.mark.parametrize("method", ["rls", "diarc"])
def test_rls_recovers_true_parameters_noise_free(data_ideal, method, form):
    u, x = data_ideal
    e = feed(dict(method=method, form=form, gating=False, batch_mode="off", **WIDE), u, x, n=int(4 / H))
    assert_within(physical(e), TRUE, 0.01)
    assert_within(vartheta(e), TRUE_VT, 0.01)


def test_gradient_recovers_true_parameters_noise_free(data_ideal):
    """Prediction-error gradient; Gamma_i = g / E[phi_i^2] (diagonal preconditioning), g = 25 1/s."""
    u, x = data_ideal
    g = 25.0
    e = feed(dict(method="gradient", gating=False, batch_mode="off", gamma_1=g / 23.6, gamma_2=g / 0.089,
                  gamma_3=g / 0.96, gamma_4=g, **WIDE), u, x)
    assert_within(physical(e), TRUE, 0.01)


def test_rls_with_1um_quantization(data_quantized):
    """Stated bounds with the 1 µm encoder: 1% on m, B, Fsc; 3% on the small d0 (1.5 N)."""
    u, x = data_quantized
    for form in ("mass", "vartheta"):
        e = feed(dict(method="rls", form=form, gating=False, batch_mode="off", **WIDE), u, x)
        assert_within(physical(e), TRUE, {"m": 0.01, "B": 0.01, "Fsc": 0.01, "d0": 0.03})


def test_gated_rls_converges_in_closed_loop():
    """P2P range (c) with the PID baseline, gating on (the §3.7 thresholds), 1 µm encoder."""
    D, V, A, ml, mu = RANGES["c"]
    e, _ = closed_loop(dict(distance=D, v_max=V, a_max=A), dict(method="rls", batch_mode="off", m_l=ml,
                                                                 m_u=mu, m_0=0.5 * (ml + mu)), 5.0)
    assert_within(physical(e), TRUE, {"m": 0.01, "B": 0.01, "Fsc": 0.02, "d0": 0.02})
    assert 0.0 < e.P_trace < 1.0


# --- gating, projection, validation -------------------------------------------------------------------
def test_gating_freezes_inactive_parameters(data_ideal):
    u, x = data_ideal
    n = int(1.0 / H)
    base = dict(method="rls", batch_mode="off", **WIDE)
    e0 = Estimator(**base)
    e0.initialize(0.0)
    start = physical(e0)
    # reference at rest: nothing is exciting, nothing moves although the data are rich
    frozen = feed(base, u, x, v_d=0.0, a_d=0.0, n=n)
    assert physical(frozen) == start
    assert frozen.P_trace == e0.P_trace
    # only the acceleration gate: the mass moves, B, Fsc and d0 stay at their initial values
    acc = feed(base, u, x, v_d=0.0, a_d=5.0, n=n)
    got = physical(acc)
    assert got["m"] != start["m"]
    assert (got["B"], got["Fsc"], got["d0"]) == (start["B"], start["Fsc"], start["d0"])


def test_projection_and_positive_covariance_under_adversarial_data():
    rng = random.Random(7)
    lo, hi = [1.0, 6.7, 1.0, -33.0], [12.4, 67.0, 16.0, 33.0]
    r = Rls([5.0, 30.0, 5.0, 0.0], [1.0, 1e3, 1e2, 1e2], lo, hi)
    sets = [(), (0,), (1, 2, 3), (0, 1, 2, 3), (0, 3), (2,)]
    for _ in range(20000):
        phi = [rng.choice([-1, 1]) * 10 ** rng.uniform(-6, 4) for _ in range(4)]
        y = rng.choice([-1, 1]) * 10 ** rng.uniform(-3, 7)
        r.update(phi, y, rng.choice(sets))
        assert all(lo[i] <= r.theta[i] <= hi[i] for i in range(4))
    P = np.array(r.P)
    np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-9 * np.abs(P).max())
    assert np.linalg.eigvalsh(P).min() > 0.0


def test_estimator_outputs_stay_in_box_on_garbage_inputs():
    e = Estimator(method="diarc", batch_mode="auto", m_l=3.2, m_u=12.4)
    e.initialize(0.0)
    rng = random.Random(3)
    for k in range(5000):
        e.u, e.x_meas = rng.uniform(-10, 10), rng.uniform(-1, 1)
        e.v_d, e.a_d, e.z2 = 1.0, 10.0, rng.uniform(-1, 1)
        e.step(k * H, H)
        assert 3.2 <= e.m_hat <= 12.4 and 6.7 <= e.B_hat <= 67 and 1 <= e.Fsc_hat <= 16
        assert -33 <= e.d0_hat <= 33 and -10 <= e.dl_hat <= 10
        assert 3.2 <= e.m_star <= 12.4


def test_diarc_direct_constant_integrates_z2_and_is_projected():
    z2 = 1e-4
    e = feed(dict(method="diarc", dl_gamma=2e5, dl_max=10.0, batch_mode="off"), [0.0] * 250, [0.0] * 250,
             z2=z2)
    assert e.dl_hat == pytest.approx(250 * H * 2e5 * z2, rel=1e-9)
    e = feed(dict(method="diarc", dl_gamma=2e5, dl_max=10.0, batch_mode="off"), [0.0] * 5000, [0.0] * 5000,
             z2=-1.0)
    assert e.dl_hat == -10.0


def test_tracking_gradient_is_the_darc_law():
    """One step of d(theta)/dt = Gamma phi_a z2 with phi_a = [-alpha1, -S_f(x2), 1, u_c] (§3.7)."""
    e = Estimator(method="gradient", form="vartheta", gradient_source="tracking", batch_mode="off")
    e.initialize(0.0)
    e.u, e.x_meas, e.z2 = 2.0, 0.0, 1e-3
    e.step(0.0, H)  # x2m(0) = 0, so alpha1 = -z2, S_f = 0
    g = (200.0, 200.0, 3e4, 200.0)
    phi = (1e-3, 0.0, 1.0, 2.0)
    expect = [th0 + H * gi * p * 1e-3 for th0, gi, p in zip((11.0, 2.5, 0.0, 5.5), g, phi)]
    assert vartheta(e) == pytest.approx(dict(zip(("theta1", "theta2", "theta3", "b"), expect)), rel=1e-12)


@pytest.mark.parametrize("params, name", [
    (dict(m_l=5.0, m_u=4.0, m_0=4.5), "m_u"),
    (dict(B_min=70.0), "B_max"),
    (dict(m_0=20.0), "m_0"),
    (dict(theta1_0=30.0), "theta1_0"),
    (dict(method="gradient", gradient_source="tracking"), "gradient_source"),
    (dict(method="newton"), "method"),
    (dict(N=0), "N"),
    (dict(auto_stride=600, auto_settle_window=500), "auto_stride"),
])
def test_parameter_validation(params, name):
    with pytest.raises(ParameterError) as err:
        Estimator(**params)
    assert err.value.name == name


def test_parameter_family_messages_name_the_range():
    with pytest.raises(ParameterError, match=r"'m_0' = 20.0 is invalid: allowed within \[m_l, m_u\] = "
                                             r"\[3.2, 12.4\] kg"):
        Estimator(m_0=20.0)
    with pytest.raises(ParameterError, match=r"'B_max' = 67.0 is invalid: allowed > B_min = 70 N.s/m"):
        Estimator(B_min=70.0)


def test_regressors_pair_with_previous_command():
    """A command given at sample k must not reach the regression before sample k+1 (§0.4 item 6)."""
    reg = FilteredRegressors(2.0 * math.pi * 30.0, 0.707, H)
    assert reg.step(0.0, 5.0, H)[-1] == 0.0     # u_f(0) filters u(-1) = 0
    assert reg.step(0.0, 0.0, H)[-1] > 0.0      # u(0) = 5 arrives at sample 1
    eps = []
    for u0 in (5.0, 0.0):
        e = Estimator(gating=False, batch_mode="off")
        e.initialize(0.0)
        e.u, e.x_meas = u0, 0.0
        e.step(0.0, H)
        e.u = 0.0
        first = e.eps
        e.step(H, H)
        eps.append((first, e.eps))
    assert eps[0][0] == eps[1][0] and eps[0][1] != eps[1][1]


# --- batch mass m* --------------------------------------------------------------------------------
def test_batch_matches_direct_solution_of_3_32(data_quantized):
    u, x = data_quantized
    n = 2500
    e = feed(dict(gating=False, batch_mode="fixed", N=n, **WIDE), u, x, n=n)
    phi, uf = idf.filtered_regressors(u[:n], x[:n])
    from fmus.common.filters import HighPass1
    cols = []
    for sig in (phi[:, 0], phi[:, 1], 27.79 * uf):
        f = HighPass1(0.1, H)
        cols.append(np.array([f.step(float(s)) for s in sig]))
    (m, B), *_ = np.linalg.lstsq(np.c_[cols[0], cols[1]], cols[2], rcond=None)
    assert e.m_star_valid == 1.0 and e.m_star == pytest.approx(m, rel=1e-9)
    assert e.t_m_star == pytest.approx(n * H)


@pytest.mark.parametrize("rng_name", list(RANGES))
def test_batch_mass_p2p_closed_loop_fixed_and_auto(rng_name):
    D, V, A, ml, mu = RANGES[rng_name]
    res = {}
    for mode in ("fixed", "auto"):
        e, valid = closed_loop(dict(distance=D, v_max=V, a_max=A),
                               dict(batch_mode=mode, N=2500, m_l=ml, m_u=mu, m_0=0.5 * (ml + mu)), 3.0)
        assert e.m_star_valid == 1.0
        assert e.m_star == pytest.approx(3.34, rel=0.10)
        # latched: once valid it stays valid with the same value
        k = int(np.argmax(valid))
        assert valid[k:].min() == 1.0 and e.t_m_star == pytest.approx((k + 1) * H)
        res[mode] = (e.m_star, e.t_m_star)
    assert res["fixed"][1] == pytest.approx(1.0)


@pytest.mark.parametrize("noise", [0.0, 2e-6])
def test_auto_batch_never_valid_at_standstill(noise):
    """Reference at rest (motion starts after the run), sensor noise and force noise on: no m*."""
    e, valid = closed_loop(dict(start_time=100.0), dict(batch_mode="auto"), 4.0,
                           plant=dict(noise_std=noise, force_noise_std=2.0 if noise else 0.0))
    assert valid.max() == 0.0 and e.m_star == e.cfg.m_u


def test_batch_core_auto_rejects_uninformative_data():
    """Pure noise fed with the gate open: the energy floors, not the gate, must refuse it."""
    b = BatchMass("auto", 2500, 1.0, 12.4, 0.1, H)
    rng = random.Random(5)
    for _ in range(25000):
        b.update(rng.gauss(0, 0.05), rng.gauss(0, 1e-3), rng.gauss(0, 0.5), gate=True)
    assert not b.valid
    # collinear data (a proportional to v) is never informative, however energetic
    b = BatchMass("auto", 2500, 1.0, 12.4, 0.1, H, balance=0.0)
    for k in range(25000):
        s = math.sin(0.01 * k)
        b.update(10 * s, s, 5 * s, gate=True)
    assert not b.valid


def test_fixed_mode_retries_when_singular():
    b = BatchMass("fixed", 100, 1.0, 12.4, 0.1, H)
    for _ in range(250):
        b.update(0.0, 0.0, 0.0)
    assert not b.valid and b._next == 300


@pytest.mark.fmu
def test_estimator_fmu_builds_validates_and_runs(tmp_path):
    from fmpy import simulate_fmu
    from fmpy.validation import validate_fmu

    from fmubuild.build import build_isolated

    (path,) = build_isolated(tmp_path, ["Estimator"])
    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as z:
        shipped = z.namelist()
    assert any(n.startswith("resources/fmus_") and n.endswith("/estimator/regressors.py") for n in shipped)
    assert not [n for n in shipped if "identif" in n or "orchestrate" in n]
    u, x = open_loop(1e-6, 1.0)
    t = np.arange(len(u)) * H
    sig = np.zeros(len(t), dtype=[("time", float), ("u", float), ("x_meas", float), ("v_d", float),
                                  ("a_d", float)])
    sig["time"], sig["u"], sig["x_meas"], sig["v_d"], sig["a_d"] = t, u, x, 1.0, 1.0
    r = simulate_fmu(str(path), stop_time=0.8, step_size=H, output_interval=H, input=sig, output=["m_hat", "B_hat"],
                     start_values={"gating": False, "batch_mode": "off", "m_l": 1.0, "m_0": 5.0})
    # same numbers as the core fed the same samples
    e = feed(dict(gating=False, batch_mode="off", m_l=1.0, m_0=5.0), u, x, n=len(r) - 1)
    assert r["m_hat"][-1] == pytest.approx(e.m_hat, rel=1e-9)
