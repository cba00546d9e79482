"""SARC-family laws (spec §3.1, §3.3, §3.6, §3.7, §3.8): projection, (2.45), GUUB, closed-loop checks."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from fmus.common.contract import ParameterError, bounded, box
from fmus.common.friction import smooth_sign
from fmus.common.saturation import sigma1
from fmus.controller.block import Controller
from fmus.controller.guub import Ch3Box, design_ch3
from fmus.controller.laws import LAWS
from fmus.plant.model import LinearMotor
from fmus.trajectory.profiles import Trajectory
from conftest import H, run_cores


def _ctrl(law: str, **params) -> Controller:
    c = Controller(law=law, **{(k if k in ("m", "Kf", "u_limit", "velocity_source") else f"{law}.{k}"): v
                               for k, v in params.items()}, **({} if "velocity_source" in params
                                                               else {"velocity_source": "input"}))
    c.initialize(0.0)
    return c


def test_registry_and_thesis_defaults():
    assert {"pid", "sarc", "sdcarc", "darc", "sarc_um", "lugre_arc"} <= set(LAWS)
    d = {n: {p.name: p.default for p in LAWS[n].PARAMS} for n in LAWS}
    assert (d["sarc"]["k1"], d["sarc"]["k21"], d["sarc"]["k22"], d["sarc"]["L21"]) == (500, 1100, 1300, 0.015)
    assert (d["sdcarc"]["k1"], d["sdcarc"]["k21"], d["sdcarc"]["k22"], d["sdcarc"]["L21"]) == (750, 1350, 1550, 0.0094)
    assert (d["sdcarc"]["gamma_B"], d["sdcarc"]["gamma_d0"]) == (500, 6e4)
    assert (d["lugre_arc"]["k"], d["lugre_arc"]["k_s"], d["lugre_arc"]["gamma1"]) == (400, 400, 2000)
    assert d["sarc_um"]["gamma_dl"] == 2e5 and d["sarc_um"]["h_design"] == 10.0
    for n in LAWS:
        for p in LAWS[n].PARAMS:
            assert p.description, f"{n}.{p.name} has no description"


# -- parameter families and declared outputs ----------------------------------------------------------

@pytest.mark.parametrize("law, params, name, text", [
    ("sarc", {"B_0": 30.0}, "sarc.B_0", "within [sarc.B_min, sarc.B_max] = [2, 20] 1/s (projection, §2.3)"),
    ("sdcarc", {"d0_min": 10.0}, "sdcarc.d0_max", "> sdcarc.d0_min = 10 m/s2 (its lower bound)"),
    ("darc", {"b_0": 0.5}, "darc.b_0", "within [darc.b_min, darc.b_max] = [1, 10] m/(s2.V)"),
    ("sarc_um", {"m_l": 5.0}, "sarc_um.m_u", "> sarc_um.m_l = 5 kg"),
    ("sarc_um", {"dl_0": 11.0}, "sarc_um.dl_0", "[sarc_um.dl_min, sarc_um.dl_max] = [-10, 10] N"),
    ("lugre_arc", {"th2_min": 0.1}, "lugre_arc.th2_max", "> lugre_arc.th2_min = 0.1 V.s/m"),
    ("lugre_arc", {"th4_max": -0.2}, "lugre_arc.th4_max", "> lugre_arc.th4_min = -0.1 V"),
])
def test_law_families_refuse_inconsistent_boxes(law, params, name, text):
    with pytest.raises(ParameterError) as e:
        Controller(law=law, **{f"{law}.{k}": v for k, v in params.items()})
    assert e.value.name == name and text in str(e.value)


def test_only_the_selected_laws_families_are_checked():
    Controller(law="pid", **{"sarc.B_min": 30.0}).initialize(0.0)
    with pytest.raises(ParameterError):
        Controller(law="sarc", **{"sarc.B_min": 30.0})


def test_bounded_declares_params_with_their_family():
    lo, hi, x0 = bounded(("a_min", "a_max", "a_0"), (1.0, 3.0, 2.0), "m", ("low", "high", "start"), min=0.0)
    assert (lo.name, hi.name, x0.name) == ("a_min", "a_max", "a_0") and lo.family is hi.family is x0.family
    assert x0.unit == "m" and x0.min == 0.0 and x0.description == "start"
    assert [p.name for p in box((lo, hi, x0), bounded(("b_l", "b_u"), (0.0, 1.0), "", ("l", "u")))] == \
        ["a_min", "a_max", "b_l", "b_u", "a_0"]
    with pytest.raises(ParameterError, match="'a_0' = 5.0 is invalid: allowed within \\[a_min, a_max\\]"):
        bounded(("a_min", "a_max", "a_0"), (1.0, 3.0, 5.0), "m", ("low", "high", "start"))
    with pytest.raises(TypeError, match="names, defaults and descriptions"):
        bounded(("a_min", "a_max"), (1.0, 3.0, 2.0), "m", ("low", "high"))


def test_controller_outputs_are_the_common_ones_and_every_laws():
    assert [p.name for p in Controller.OUTPUTS] == [
        "u", "u_demand", "v_meas", "z1", "z2", "theta_hat_1", "theta_hat_2", "theta_hat_3", "theta_hat_4",
        "f_hat", "zf_hat1", "zf_hat2", "m_used", "stage"]


@pytest.mark.parametrize("name", sorted(LAWS))
def test_each_law_writes_exactly_the_outputs_it_declares(name):
    c = _ctrl(name)
    own = {"u", "u_demand", "v_meas", "m_used", "stage"}
    for port in Controller.OUTPUTS:
        setattr(c, port.name, math.nan)
    c.x_meas, c.x_d, c.v_d, c.a_d, c.v_true = 1e-5, 0.0, 0.1, 1.0, 0.05
    c.step(0.0, H)
    written = {p.name for p in Controller.OUTPUTS if not math.isnan(getattr(c, p.name))} - own
    assert written == {p.name for p in LAWS[name].OUTPUTS}


# -- projection ---------------------------------------------------------------------------------------

def _estimates(c: Controller):
    """(value, lo, hi) of every projected estimate of the law."""
    law, p = c.law, c.law.p
    name = law.NAME
    if name in ("sarc", "sdcarc", "darc"):
        out = [(law.th1, p["B_min"], p["B_max"]), (law.th2, p["Fsc_min"], p["Fsc_max"]),
               (law.th3, p["d0_min"], p["d0_max"])]
        if name == "darc":
            out.append((law.b, p["b_min"], p["b_max"]))
        return out
    if name == "sarc_um":
        return [(law.dl, p["dl_min"], p["dl_max"])]
    if name == "lugre_arc":
        zm = p["z_max"]
        return [(law.th1, p["th1_min"], p["th1_max"]), (law.th2, p["th2_min"], p["th2_max"]),
                (law.th3, p["th3_min"], p["th3_max"]), (law.th4, p["th4_min"], p["th4_max"]),
                (law.zh1, -zm, zm), (law.zh2, -zm, zm)]
    raise KeyError(name)


@pytest.mark.parametrize("law,extra", [("sarc", {}), ("sdcarc", {}), ("darc", {"adapt_b": True, "gamma_b": 2e4}),
                                       ("sarc_um", {}), ("lugre_arc", {"use_d0": True})])
def test_projection_keeps_estimates_in_box(law, extra):
    c = _ctrl(law, **extra)
    rng = random.Random(7)
    n_est = len(_estimates(c))
    hit_lo, hit_hi = [False] * n_est, [False] * n_est
    for k in range(16000):
        # blocks with one sign of the error, one direction of motion and small or large errors (all eight
        # combinations) drive the estimates into both ends of their boxes; wild random samples in between
        blk = (k // 500) % 8
        s_err, s_v, small = (1.0, -1.0)[blk % 2], (1.0, -1.0)[(blk // 2) % 2], blk >= 4
        if rng.random() < 0.2:
            s_err, s_v, small = rng.choice((1.0, -1.0)), rng.choice((1.0, -1.0)), False
        c.x_d = rng.uniform(-1, 1)
        c.v_d, c.a_d = s_v * rng.uniform(20.0, 100.0), s_v * rng.uniform(0.0, 500.0)
        c.x_meas = c.x_d + s_err * 10 ** (rng.uniform(-6, -4.5) if small else rng.uniform(-6, 0))
        c.v_true = c.v_d + s_err * 10 ** (rng.uniform(-5, -2) if small else rng.uniform(-5, 1))
        c.m_hat, c.B_hat, c.Fsc_hat, c.d0_hat = rng.uniform(0, 20), rng.uniform(-100, 100), 5.0, 0.0
        c.step(k * H, H)
        for i, (v, lo, hi) in enumerate(_estimates(c)):
            assert lo <= v <= hi, (law, i, v, lo, hi)
            hit_lo[i] |= v == lo
            hit_hi[i] |= v == hi
        assert math.isfinite(c.u)
    assert all(hit_lo) and all(hit_hi), (hit_lo, hit_hi)   # the excitation really was adversarial


# -- (2.45) position-only adaptation -------------------------------------------------------------------

def _signals(t):
    """Smooth desired trajectory and an actual motion with a tracking error spanning sigma1's regions."""
    w, w1 = 2 * math.pi * 1.0, 2 * math.pi * 3.0
    xd, vd, ad = 0.05 * math.sin(w * t), 0.05 * w * math.cos(w * t), -0.05 * w * w * math.sin(w * t)
    z1 = 40e-6 * math.sin(w1 * t) + 10e-6 * math.cos(0.5 * w1 * t)
    dz1 = 40e-6 * w1 * math.cos(w1 * t) - 5e-6 * w1 * math.sin(0.5 * w1 * t)
    return xd, vd, ad, xd + z1, vd + dz1


def _sdcarc_increment(T, t_end=0.5):
    big = 1e6
    c = _ctrl("sdcarc", B_min=-big, B_max=big, Fsc_min=-big, Fsc_max=big, d0_min=-big, d0_max=big)
    th0 = (c.law.th1, c.law.th2, c.law.th3)
    n = int(round(t_end / T))
    for k in range(n + 1):
        c.x_d, c.v_d, c.a_d, c.x_meas, c.v_true = _signals(k * T)
        c.step(k * T, T)
    return np.array([c.law.th1, c.law.th2, c.law.th3]) - np.array(th0)


def _gradient_reference(t_end=0.5, n=400001):
    """gamma_j * integral of phi_dj z2 dt with the exact velocity, z2 = dz1 + sigma1(z1) (fine trapezoid)."""
    p = {q.name: q.default for q in LAWS["sdcarc"].PARAMS}
    t = np.linspace(0.0, t_end, n)
    vals = np.empty((n, 3))
    for i, ti in enumerate(t):
        xd, vd, ad, x1, x2 = _signals(ti)
        s1, _ = sigma1(x1 - xd, p["k1"], p["L11"], p["L12"])
        z2 = (x2 - vd) + s1
        vals[i] = (-vd * z2, -smooth_sign(vd) * z2, z2)
    integ = np.trapezoid(vals, t, axis=0)
    return integ * np.array([p["gamma_B"], p["gamma_Fsc"], p["gamma_d0"]])


def test_position_only_adaptation_converges_to_gradient_law():
    ref = _gradient_reference()
    errs = []
    for T in (2e-3, 1e-3, 5e-4, 2.5e-4):
        errs.append(np.abs(_sdcarc_increment(T) - ref) / np.abs(ref))
    errs = np.array(errs)
    assert np.all(np.diff(errs, axis=0) < 0.0), errs         # error shrinks with T, every component
    assert np.all(errs[-1] < 1e-3), errs
    # trapezoid + exact parts: at least first order (observed about second order)
    assert np.all(errs[-2] / errs[-1] > 1.8), errs


# -- GUUB: entry into Omega_c from large initial errors with the input saturated ------------------------

def _guub_run(law, x0, v0, stop=5.0, **ctrl):
    return run_cores(plant=dict(x0=x0, v0=v0),
                     ctrl=dict(law=law, velocity_source="input", **{f"{law}.{k}": v for k, v in ctrl.items()}),
                     stop_time=stop)


def _omega_c(law):
    c = Controller(law=law)
    c.initialize(0.0)
    return c.law.p["L11"], c.law.L22, c.law


def _initial_conditions(n, seed):
    rng = random.Random(seed)
    return [(rng.uniform(-0.1, 0.1), rng.uniform(-1.0, 1.0)) for _ in range(n)]


@pytest.mark.parametrize("law", ["sarc", "sdcarc"])
def test_guub_enters_and_stays_in_omega_c(law):
    L11, L22, _ = _omega_c(law)
    for x0, v0 in _initial_conditions(4, seed={"sarc": 1, "sdcarc": 2}[law]) + [(0.1, -1.0), (-0.1, -1.0)]:
        o = _guub_run(law, x0, v0, stop=8.0)
        assert np.max(np.abs(o["u"])) == pytest.approx(10.0)        # the input saturates
        inside = (np.abs(o["z1"]) <= L11) & (np.abs(o["z2"]) <= L22)
        assert inside[-1], (x0, v0)
        k_last_out = np.nonzero(~inside)[0].max()
        # once in, it stays: Omega_c is entered for good at k_last_out + 1 and the rest is inside
        assert np.all(inside[k_last_out + 1:])
        assert o["t"][k_last_out + 1] < 6.5, (x0, v0)     # leaves >= 1.5 s of observed invariance


def test_guub_reaching_time_bounds_fixed_estimates():
    """Theorem 2.2.1 bounds (2.15)–(2.27) for SARC with frozen estimates (a bounded-estimate law).

    With Gamma = 0 the mismatch is -phi_b' theta_tilde (Delta = 0 in the reference plant), bounded along the
    run by h = |B_tilde| max|alpha1| + |F_tilde| + |d_tilde|; epsilons as in the proof.
    """
    law = "sarc"
    L11, L22, lw = _omega_c(law)
    p = lw.p
    k1, L12, M1, M2 = p["k1"], p["L12"], lw.M1, lw.M2
    theta = (49.63 / 3.34, 7.615 / 3.34, -1.536 / 3.34)
    est = (p["B_0"], p["Fsc_0"], p["d0_0"])
    eps1 = 1e-3
    for x0, v0 in _initial_conditions(5, seed=3):
        o = _guub_run(law, x0, v0, gamma_B=0.0, gamma_Fsc=0.0, gamma_d0=0.0)
        t, z1, z2 = o["t"], o["z1"], o["z2"]
        a1 = o["v_d"] - np.array([sigma1(z, k1, L11, L12)[0] for z in z1])
        h = np.max(np.abs(-(est[0] - theta[0]) * (-a1) + (est[2] - theta[2])) + abs(est[1] - theta[1]))
        eps2 = M2 - h - k1 * (M1 + eps1) - 1e-9
        eps3 = k1 * L11 - L22 - 1e-12
        assert eps2 > 0 and eps3 > 0      # (c1) holds for the actual mismatch
        slack = 2 * H
        # phase A: reach Omega_1 = {|z2| <= M1 + eps1}
        zs0, zp0 = z2[0], z1[0]
        if abs(zs0) > M1 + eps1:
            t21 = (abs(zs0) - (M1 + eps1)) / (M2 - h)
            if abs(zp0) <= L12:                              # Omega_3 first
                t21 += abs(L12 * math.copysign(1, zs0) - zp0) / eps1
            k1_in = int(np.argmax(np.abs(z2) <= M1 + eps1))
            assert t[k1_in] <= t21 + slack
        else:
            k1_in = 0
        # phase B: |z2| to L22 (2.15), then |z1| to L11 (2.17)
        k5 = k1_in + int(np.argmax(np.abs(z2[k1_in:]) <= L22))
        assert t[k5] - t[k1_in] <= max(0.0, (abs(z2[k1_in]) - L22) / eps2) + slack
        inside = (np.abs(z1) <= L11) & (np.abs(z2) <= L22)
        kc = k5 + int(np.argmax(inside[k5:]))
        assert inside[kc]
        assert t[kc] - t[k5] <= max(0.0, (abs(z1[k5]) - L11) / eps3) + slack
        assert np.all(inside[kc:])                          # invariant


# -- asymptotic tracking with Delta = 0 ----------------------------------------------------------------

@pytest.mark.parametrize("law", ["sarc", "sdcarc"])
def test_asymptotic_tracking_trend_without_uncertain_nonlinearity(law):
    """Theorems 2.2.2 / 2.3.2: plant inside the parameterization (S_f, d0 matched), no quantization."""
    period = 2 * (Trajectory(**{}).cfg.dwell + 0.5667)
    n_per = 5
    o = run_cores(plant=dict(encoder_resolution=0.0), ctrl=dict(law=law, velocity_source="input"),
                  stop_time=n_per * period)
    e, t = np.abs(o["x"] - o["x_d"]), o["t"]
    per_max = [e[(t >= i * period) & (t < (i + 1) * period)].max() for i in range(n_per)]
    per_rms = [np.sqrt(np.mean(e[(t >= i * period) & (t < (i + 1) * period)] ** 2)) for i in range(n_per)]
    assert np.all(np.diff(per_max) < 0.0) and np.all(np.diff(per_rms) < 0.0), (per_max, per_rms)
    # at the end of every dwell the error has decayed to (numerically) zero
    k_end_dwell = [int(round(((i + 0.5) * period) / H)) - 1 for i in range(n_per)]
    assert np.max(e[k_end_dwell]) < 1e-9


# -- sarc_um: stage switch -----------------------------------------------------------------------------

def _run_um(ctrl, traj, est, stop, t_sw, m_star, valid_until=None):
    pl, tr, c = LinearMotor(), Trajectory(**traj), Controller(law="sarc_um", **ctrl)
    for b in (pl, tr, c):
        b.initialize(0.0)
    n = int(round(stop / H))
    rec = {k: np.empty(n) for k in ("t", "e", "u", "stage", "dl", "m_used")}
    for k in range(n):
        t = k * H
        c.x_meas, c.x_d, c.v_d, c.a_d = pl.x_meas, tr.x_d, tr.v_d, tr.a_d
        c.B_hat, c.Fsc_hat, c.d0_hat, c.m_hat = est
        c.m_star = m_star
        c.m_star_valid = 1.0 if (t >= t_sw and (valid_until is None or t < valid_until)) else 0.0
        c.step(t, H)
        pl.u = c.u
        for key, val in (("t", t), ("e", pl.x_meas - tr.x_d), ("u", c.u), ("stage", c.stage),
                         ("dl", c.theta_hat_4), ("m_used", c.m_used)):
            rec[key][k] = val
        pl.step(t, H)
        tr.step(t, H)
    return rec, c


RANGE_A = {"sarc_um.m_l": 3.2, "sarc_um.m_u": 12.4, "sarc_um.v_d_max": 0.8, "sarc_um.a_d_max": 4.0}
TRAJ_A = dict(distance=0.4, v_max=0.8, a_max=4.0)


def test_sarc_um_switches_once_at_sample_boundary_and_keeps_dl():
    est = (49.63, 7.615, -1.536, 7.8)
    rec, c = _run_um(RANGE_A, TRAJ_A, est, stop=2.0, t_sw=1.0, m_star=3.27, valid_until=1.5)
    k_sw = int(round(1.0 / H))
    assert np.all(rec["stage"][:k_sw] == 1.0) and np.all(rec["stage"][k_sw:] == 2.0)   # no switch back
    assert np.all(rec["m_used"][:k_sw] == 7.8) and np.all(rec["m_used"][k_sw:] == 3.27)
    # dl_hat is continuous across the switch (one adaptation step, not a reset)
    step_sizes = np.abs(np.diff(rec["dl"]))
    assert step_sizes[k_sw - 1] <= 5 * np.median(step_sizes[k_sw - 50:k_sw + 50]) + 1e-12
    g_ref, _ = design_ch3(3.27, u_bd=277.9, v_d_max=0.8, a_d_max=4.0, box=Ch3Box(), stage=2)
    assert c.law.gains == g_ref and c.law.gains.k1 == 500 and round(c.law.gains.k21) == 3597
    assert [r.law for r in c.law.reports] == ["sarc_um stage 1", "sarc_um stage 2"]
    assert c.law.t_switch == pytest.approx(1.0)
    assert c.law.reports[0].derived["k1"] == 250 and c.law.reports[0].ok and c.law.reports[1].ok


def test_sarc_um_clips_m_star_and_applies_margin():
    c = Controller(law="sarc_um", **RANGE_A, **{"sarc_um.mu": 0.1})
    c.initialize(0.0)
    c.law.switch(1.0)                         # below m_l: clipped to 3.2
    assert c.law.m_star == 3.2
    g_ref, _ = design_ch3(1.1 * 3.2, u_bd=277.9, v_d_max=0.8, a_d_max=4.0, box=Ch3Box(), stage=2)
    assert c.law.gains == g_ref


def test_sarc_um_tracks_and_improves_after_identification():
    est = (49.63, 7.615, -1.536, 7.8)
    rec, _ = _run_um(RANGE_A, TRAJ_A, est, stop=6.0, t_sw=1.0, m_star=3.27)
    before = np.abs(rec["e"][rec["t"] < 1.0]).max()
    after = np.abs(rec["e"][rec["t"] >= 1.0]).max()
    assert after < before and after < 20e-6 and before < 100e-6


# -- Appendix A closed-loop checks -----------------------------------------------------------------------

def _indices(o):
    e, u = o["x_meas"] - o["x_d"], o["u"]
    L2u = float(np.sqrt(np.mean(u ** 2)))
    return dict(eM=float(np.abs(e).max()), L2e=float(np.sqrt(np.mean(e ** 2))), L2u=L2u,
                Cu=float(np.sqrt(np.mean(np.diff(u) ** 2)) / L2u))


@pytest.mark.slow
def test_ch2_p2p_sarc_sdcarc_plausible():
    r = {law: _indices(run_cores(ctrl=dict(law=law), stop_time=12.0)) for law in ("pid", "sarc", "sdcarc")}
    # Appendix A: SARC eM 4.2 µm, L2[e] 0.96 µm; SDCARC 2.4 µm, 0.50 µm; PID 17.2 µm; L2[u] 0.97 V
    assert 2e-6 < r["sarc"]["eM"] < 8e-6 and 1e-6 < r["sdcarc"]["eM"] < 5e-6
    assert r["sdcarc"]["eM"] < r["sarc"]["eM"] < r["pid"]["eM"]              # Table 2.1 ordering of SDCARC
    assert r["sdcarc"]["L2e"] < r["sarc"]["L2e"] < r["pid"]["L2e"]
    for v in r.values():
        assert v["L2u"] == pytest.approx(0.97, abs=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("law", ["sarc", "sdcarc"])
def test_strike_recovers_to_two_counts(law):
    o = run_cores(traj=dict(distance=0.1, v_max=0.02, a_max=0.1),
                  ctrl={"law": law, "u_limit": 4.0, f"{law}.v_d_max": 0.02, f"{law}.a_d_max": 0.1},
                  stop_time=12.0, u_dist=lambda t: 6.0 if 3.0 <= t < 3.1 else 0.0)
    e, em, t = o["x"] - o["x_d"], o["x_meas"] - o["x_d"], o["t"]
    assert 0.02 < np.abs(e).max() < 0.1                       # "tens of mm" (thesis: just over 0.05 m)
    assert o["u"].min() == pytest.approx(-4.0)                # saturates at the software limit
    w = (t >= 6.0)
    assert np.abs(em[w]).max() <= 2e-6 + 1e-12                # back within 2 encoder counts


@pytest.mark.parametrize("law", ["sarc", "sdcarc"])
def test_step_reference_bang_bang_settles_inside_10um(law):
    o = run_cores(traj=dict(profile="step"), ctrl=dict(law=law), stop_time=0.3)
    em, t = o["x_meas"] - o["x_d"], o["t"]
    assert o["u"].max() == pytest.approx(10.0) and o["u"].min() == pytest.approx(-10.0)
    out = np.nonzero(np.abs(em) > 10e-6)[0]
    assert t[out[-1] + 1] < 0.2                               # thesis ≈0.12 s, Appendix A 0.17 s (SARC)
    assert np.abs(em[-250:]).max() <= 2e-6                   # final error at the resolution


CH5_PLANT = dict(friction_model="lugre", Kf=1.0, m=0.1472, sigma0=10.0, sigma1=0.01, alpha2=0.1, alpha0=0.011,
                 alpha1=0.009, v_s=0.02, d0=0.01, encoder_resolution=1e-9)
CH5_CTRL = dict(law="lugre_arc", velocity_source="input", Kf=1.0, m=0.1472)
SET2 = {"lugre_arc.k_s": 800.0, "lugre_arc.gamma1": 1e5, "lugre_arc.gamma2": 100.0, "lugre_arc.gamma3": 500.0,
        "lugre_arc.use_d0": True}


@pytest.mark.slow
def test_lugre_set1_within_1um_at_2k5():
    o = run_cores(plant=CH5_PLANT, ctrl=CH5_CTRL, stop_time=12.0)
    assert np.abs(o["x"] - o["x_d"]).max() < 1e-6


@pytest.mark.slow
def test_lugre_set2_within_0p1um_at_10k():
    o = run_cores(plant=CH5_PLANT, ctrl={**CH5_CTRL, **SET2}, stop_time=6.0, h=1e-4)
    assert np.abs(o["x"] - o["x_d"]).max() < 0.1e-6


def test_lugre_observers_and_friction_estimate_short_run():
    pl, tr, c = LinearMotor(**CH5_PLANT), Trajectory(), Controller(**CH5_CTRL)
    for b in (pl, tr, c):
        b.initialize(0.0)
    zmax = 0.0
    fmax = 0.0
    for k in range(int(2.0 / H)):
        t = k * H
        c.x_meas, c.x_d, c.v_d, c.a_d, c.v_true = pl.x_meas, tr.x_d, tr.v_d, tr.a_d, pl.v
        c.step(t, H)
        zmax = max(zmax, abs(c.zf_hat1 - pl.z), abs(c.zf_hat2 - pl.z))
        fmax = max(fmax, abs(c.f_hat - pl.F_fric))
        pl.u = c.u
        pl.step(t, H)
        tr.step(t, H)
    assert zmax <= 0.04 and fmax < 0.4          # thesis Figs. 5.4/5.5: observers within ±0.02 of z, f_hat close


def test_lugre_set2_at_2k5_is_a_saturated_limit_cycle():
    """§3.8.6: k_s T/m = 2.17 > 1 — the sampled p-loop is unstable; only the ±10 V amplifier limit bounds it."""
    o = run_cores(plant=CH5_PLANT, ctrl={**CH5_CTRL, **SET2}, stop_time=0.5)
    late = o["t"] > 0.25
    du = np.diff(o["u"][late])
    assert np.abs(o["u"][late]).max() == pytest.approx(10.0)
    assert np.mean(du[1:] * du[:-1] < 0) > 0.5          # sample-to-sample alternation of the command
    assert np.abs(o["x"] - o["x_d"]).max() > 1e-6       # an order of magnitude worse than at 10 kHz
