"""Offline identification procedures: the Chapter-4 least squares (§4.5) and the LuGre procedure (§4.6).

The plant is driven in-process, one communication step at a time, through a *stepper*: a callable
``step(u) -> x_meas`` that holds the voltage ``u`` over one step and returns the measurement at the end
of it. :func:`stepper` makes one from a :class:`~fmus.plant.model.LinearMotor` instance (or from plant
parameters); anything else with that signature (e.g. a wrapper around the plant FMU) works as well.
Procedures that need several fresh experiments take a *factory* ``() -> (step, x_meas0)``.

numpy only (no scipy): the fits are linear least squares, plus a one-dimensional search over the Stribeck
velocity for the static LuGre curve. The filtered regressors are those of the online estimator
(:mod:`fmus.estimator.regressors`), so offline and online fits see the same signals. Host side only: no
FMU ships this module.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from fmus.estimator.regressors import FilteredRegressors
from fmus.plant.model import LinearMotor

__all__ = ["Factory", "H", "OMEGA_F", "SQUARE_WAVES", "Stepper", "ZETA_F", "chapter4", "factory",
           "filtered_regressors", "fit_stribeck", "identify_record", "ls_fit", "lugre", "physical",
           "presliding_step", "record_open_loop", "speed_grid", "square_wave", "static_lugre", "stepper",
           "velocity_friction_curve"]

H = 1.0 / 2500.0
OMEGA_F = 2.0 * math.pi * 30.0
ZETA_F = 0.707
#: Table 4.1: amplitude [V], frequency [Hz], unipolar
SQUARE_WAVES = {
    "normal": (1.0, 2.0, False),
    "low": (0.4, 1.0, False),
    "high": (2.0, 2.0, False),
    "one_direction": (0.8, 0.1, True),
}

Stepper = Callable[[float], float]
Factory = Callable[[], tuple[Stepper, float]]


def stepper(plant: LinearMotor | None = None, h: float = H, **params) -> tuple[Stepper, float]:
    """(step, x_meas(0)) for a LinearMotor: the given instance (initialized here) or one built from params."""
    if plant is None:
        plant = LinearMotor(**params)
    elif params:
        raise TypeError("give either a LinearMotor instance or its parameters, not both")
    plant.initialize(0.0)
    state = {"t": 0.0, "k": 0}

    def step(u: float) -> float:
        plant.u = u
        plant.step(state["k"] * h, h)
        state["k"] += 1
        return plant.x_meas

    return step, plant.x_meas


def factory(h: float = H, **params) -> Factory:
    """A factory of fresh LinearMotor steppers with the given parameters."""
    return lambda: stepper(None, h, **params)


# --------------------------------------------------------------------------------------------------
# §4.5 Chapter 4: least squares on filtered regressors
# --------------------------------------------------------------------------------------------------
def square_wave(kind: str, t: np.ndarray | float) -> np.ndarray:
    """Table 4.1 input ``kind`` at time(s) ``t`` (PROPOSED: 50 % duty; ±A, or 0/A when unipolar)."""
    if kind not in SQUARE_WAVES:
        raise ValueError(f"square-wave kind {kind!r}: one of {', '.join(SQUARE_WAVES)}")
    amp, freq, unipolar = SQUARE_WAVES[kind]
    high = np.mod(np.asarray(t, dtype=float) * freq, 1.0) < 0.5
    return np.where(high, amp, 0.0 if unipolar else -amp)


def record_open_loop(step: Stepper, u: np.ndarray, x0: float = 0.0) -> np.ndarray:
    """Apply the voltage sequence ``u`` (held over each step); returns x_meas(0..n-1) paired with u."""
    x = np.empty(len(u))
    xm = x0
    for k, uk in enumerate(u):
        x[k] = xm
        xm = step(float(uk))
    return x


def filtered_regressors(u: np.ndarray, x_meas: np.ndarray, h: float = H, omega_f: float = OMEGA_F,
                        zeta_f: float = ZETA_F) -> tuple[np.ndarray, np.ndarray]:
    """(Phi_f, u_f): columns [xdd_f, xd_f, S_f(xd)_f, 1_f] and the filtered input, sample by sample.

    xd = backward difference of x_meas; every column passes through the same H_f1 (xdd_f is its
    pseudo-derivative output); the input paired with sample k is u(k-1) (§0.4 item 6). The chain is the
    estimator's, :class:`~fmus.estimator.regressors.FilteredRegressors`.
    """
    n = len(u)
    reg = FilteredRegressors(omega_f, zeta_f, h)
    phi = np.empty((n, 4))
    uf = np.empty(n)
    for k in range(n):
        _, _, vf, af, sff, one, uf[k] = reg.step(float(x_meas[k]), float(u[k]), h)
        phi[k] = af, vf, sff, one
    return phi, uf


def ls_fit(phi: np.ndarray, uf: np.ndarray, lump: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """theta_k = (Phi^T Phi)^-1 Phi^T u_f and the modelling error Delta_f = u_f - Phi theta_k.

    ``lump``: one-direction data, where S_f is nearly constant: Coulomb and d0 merge into one column
    (the result then has three entries, [m_k, B_k, F_sck + d0k]).
    """
    a = np.column_stack([phi[:, 0], phi[:, 1], phi[:, 3]]) if lump else phi
    theta, *_ = np.linalg.lstsq(a, uf, rcond=None)
    return theta, uf - a @ theta


def identify_record(u: np.ndarray, x_meas: np.ndarray, h: float = H, fit: tuple[float, float] | None = None,
                    segment: float = 1.0, lump: bool = False) -> dict:
    """§4.5 steps (1)–(2) on one record: LS over the fit window and the mean over its ``segment``-long pieces.

    Returns ``theta_k`` (whole window), ``theta_k_segments`` (one row per segment), ``theta_k_mean``
    and ``delta_bound`` = max |Delta_f| over the window (for the ARC design, §4.5).
    """
    phi, uf = filtered_regressors(u, x_meas, h)
    n = len(u)
    i0, i1 = (0, n) if fit is None else (int(round(fit[0] / h)), min(n, int(round(fit[1] / h))))
    if i1 - i0 < 4:
        raise ValueError(f"fit window {fit!r} s holds {i1 - i0} samples; need at least 4")
    theta, delta = ls_fit(phi[i0:i1], uf[i0:i1], lump)
    ns = int(round(segment / h))
    segs = [ls_fit(phi[j:j + ns], uf[j:j + ns], lump)[0] for j in range(i0, i1 - ns + 1, ns)]
    segs = np.array(segs) if segs else np.empty((0, len(theta)))
    return {"theta_k": theta, "theta_k_segments": segs,
            "theta_k_mean": segs.mean(axis=0) if len(segs) else theta,
            "delta_bound": float(np.max(np.abs(delta)))}


def physical(theta_k: Sequence[float], Kf: float) -> dict:
    """[m_k, B_k, F_sck, d0k] (K_f-normalized, LHS d0) -> physical m, B, Fsc, d0 (canonical + sign)."""
    m_k, B_k, F_k, d_k = theta_k
    return {"m": m_k * Kf, "B": B_k * Kf, "Fsc": F_k * Kf, "d0": -d_k * Kf}


def chapter4(make_unloaded: Factory, make_loaded: Factory, dm: float = 9.06, h: float = H,
             inputs: Sequence[str] = tuple(SQUARE_WAVES), duration: float = 32.0,
             fit: tuple[float, float] = (22.0, 32.0)) -> dict:
    """The whole §4.5 procedure: each Table 4.1 input, without and with the added mass ``dm`` [kg].

    K_f = dm / (m_kl - m_k) from the 1 s-segment means of the "normal" records, as in the thesis; then the
    physical parameters of both configurations from their "normal" 1 s-segment means. ``ranges`` gives,
    per configuration, the min/max of each physical parameter over the non-lumped inputs.

    Known limitation of the "one_direction" input (lumped fit): during the 0 V half the stage brakes to
    rest, so S_f(x2) is not constant over the record and the lumped model is biased (on the reference
    plant: B_k 3.02 instead of 1.79 V.s/m over 22–32 s); its 1 s segments contain no velocity change and
    their mean is meaningless. It is therefore left out of ``ranges``.
    """
    if "normal" not in inputs:
        raise ValueError("the 'normal' input is needed for K_f (§4.5 step 5)")
    t = np.arange(int(round(duration / h))) * h
    out: dict = {"records": {}}
    for load, make in (("unloaded", make_unloaded), ("loaded", make_loaded)):
        for kind in inputs:
            step, x0 = make()
            u = square_wave(kind, t)
            x = record_open_loop(step, u, x0)
            out["records"][(load, kind)] = identify_record(u, x, h, fit, lump=SQUARE_WAVES[kind][2])
    mk = out["records"][("unloaded", "normal")]["theta_k_mean"][0]
    mkl = out["records"][("loaded", "normal")]["theta_k_mean"][0]
    Kf = dm / (mkl - mk)
    out["Kf"] = Kf
    out["unloaded"] = physical(out["records"][("unloaded", "normal")]["theta_k_mean"], Kf)
    out["loaded"] = physical(out["records"][("loaded", "normal")]["theta_k_mean"], Kf)
    out["ranges"] = {}
    for load in ("unloaded", "loaded"):
        vals = [physical(out["records"][(load, k)]["theta_k_mean"], Kf) for k in inputs
                if not SQUARE_WAVES[k][2]]
        out["ranges"][load] = {p: (min(v[p] for v in vals), max(v[p] for v in vals)) for p in vals[0]}
    return out


# --------------------------------------------------------------------------------------------------
# §4.6 LuGre: static velocity–friction curve and pre-sliding step response
# --------------------------------------------------------------------------------------------------
def speed_grid(v_min: float = 1e-4, v_max: float = 1.0, n: int = 20) -> np.ndarray:
    """Log-spaced speeds (dense near zero in absolute terms, as §4.6 asks)."""
    return np.geomspace(v_min, v_max, n)


def velocity_friction_curve(step: Stepper, x0: float, speeds: Sequence[float], Kf: float, m: float,
                            h: float = H, omega: float = 200.0, travel: float = 1e-3, t_min: float = 0.3,
                            t_max: float = 30.0, u_limit: float = 10.0) -> dict:
    """Steady-state force K_f u at each constant speed, both directions (§4.6 step A).

    Closed-loop PI velocity control, u = [K_v (v_ref - v_m) + K_i int(v_ref - v_m)]/K_f with
    int(v_ref - v_m) = x_ref - x_m (exact for the backward-difference velocity); K_v = 2 omega m,
    K_i = omega^2 m (double pole at -omega). Each speed is held for max(t_min, travel/|v|) (capped at
    t_max): the bristle state settles over a travel of a few (alpha0 + alpha1), so a fixed travel, not a
    fixed time, is what matters. u and the speed are averaged over the second half of each hold. Speeds
    ascend in each direction (positive sweep first), starting from the current state.

    Returns ``v`` (signed mean speeds) and ``F`` = K_f mean(u) (friction minus d0) per point.
    """
    kv, ki = 2.0 * omega * m, omega * omega * m
    vs, fs = [], []
    xm = x0
    for sign in (1.0, -1.0):
        x_ref = xm
        x_prev = xm
        for sp in speeds:
            v_ref = sign * float(sp)
            n = int(round(min(t_max, max(t_min, travel / abs(v_ref))) / h))
            half = n // 2
            u_sum, x_start = 0.0, None
            for k in range(n):
                v_m = (xm - x_prev) / h
                u = (kv * (v_ref - v_m) + ki * (x_ref - xm)) / Kf
                u = u_limit if u > u_limit else -u_limit if u < -u_limit else u
                if k == half:
                    x_start = xm
                if k >= half:
                    u_sum += u
                x_prev = xm
                xm = step(u)
                x_ref += v_ref * h
            vs.append((xm - x_start) / ((n - half) * h))
            fs.append(Kf * u_sum / (n - half))
    return {"v": np.array(vs), "F": np.array(fs)}


def fit_stribeck(v: np.ndarray, F: np.ndarray, vs_grid: np.ndarray | None = None) -> dict:
    """Fit F = F_c + (F_s - F_c) exp(-(v/v_s)^2) + alpha2 v to positive speeds (6.2).

    Linear least squares in (F_c, F_s - F_c, alpha2) for each v_s of a log grid, then a golden-section
    refinement of log v_s around the best grid point. Returns F_c, F_s, v_s, alpha2 and the rms residual.
    """
    v, F = np.asarray(v, float), np.asarray(F, float)
    if np.any(v <= 0.0):
        raise ValueError("fit_stribeck expects positive speeds (fit each direction on |v|, |F|)")

    def solve(lvs):
        e = np.exp(-(v / math.exp(lvs)) ** 2)
        a = np.column_stack([np.ones_like(v), e, v])
        coef, *_ = np.linalg.lstsq(a, F, rcond=None)
        r = F - a @ coef
        return float(r @ r), coef

    grid = np.log(vs_grid if vs_grid is not None else np.geomspace(v.min() / 10.0, v.max(), 200))
    costs = [solve(g)[0] for g in grid]
    i = int(np.argmin(costs))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    for _ in range(60):
        if solve(c)[0] < solve(d)[0]:
            b = d
        else:
            a = c
        c, d = b - g * (b - a), a + g * (b - a)
    lvs = 0.5 * (a + b)
    cost, (fc, ds, a2) = solve(lvs)
    return {"Fc": float(fc), "Fs": float(fc + ds), "v_s": math.exp(lvs), "alpha2": float(a2),
            "rms": math.sqrt(cost / len(v))}


def static_lugre(curve: dict) -> dict:
    """d0 and per-direction Stribeck fits from a two-direction curve (equal speed sets in both directions).

    With friction odd in v, K_f u(+v) + d0 = f(v) and K_f u(-v) + d0 = -f(v), so
    d0 = -(F(+v) + F(-v))/2 (averaged over the speeds). Asymmetric friction and d0 are not separable from
    this curve: the asymmetric part ends up in d0.
    """
    v, F = curve["v"], curve["F"]
    pos, neg = v > 0, v < 0
    if pos.sum() != neg.sum():
        raise ValueError("static_lugre needs the same number of points in both directions")
    d0 = float(-0.5 * np.mean(F[pos] + F[neg]))
    fit_p = fit_stribeck(v[pos], F[pos] + d0)
    fit_n = fit_stribeck(-v[neg], -(F[neg] + d0))
    return {"d0": d0, "positive": fit_p, "negative": fit_n}


def presliding_step(step: Stepper, x0: float, u_hold: float, u_step: float, h: float = H,
                    duration: float = 0.15, settle: float = 0.05) -> dict:
    """Small open-loop voltage step from rest (6.3) and a second-order fit (§4.6 step B).

    ``u_hold`` (the voltage cancelling d0) is applied for ``settle`` s, then ``u_hold + u_step``. The
    response increments are fitted with the exact ZOH discretization of m x'' + c x' + k x = K_f u, a
    second-order ARX model x_k = -a1 x_k-1 - a2 x_k-2 + b1 u_k-1 + b2 u_k-2 (linear least squares), whose
    poles give omega_n and zeta (s = ln z / h) and whose static gain gives x_ss/u = 1/k_u.

    Returns ``gain`` [m/V], ``omega_n`` [rad/s], ``zeta``.
    """
    n0 = int(round(settle / h))
    n1 = int(round(duration / h))
    xm = x0
    for _ in range(n0):
        xm = step(u_hold)
    base = xm
    x = np.empty(n1 + 1)
    x[0] = 0.0
    for k in range(n1):
        xm = step(u_hold + u_step)
        x[k + 1] = xm - base
    # increments: x_j = 0 and du_j = 0 for j < 0 (at rest under the hold), du_j = u_step for j >= 0
    xe = np.concatenate([[0.0], x])            # xe[j + 1] = x_j, j = -1..n1
    due = np.concatenate([[0.0], np.full(n1 + 1, u_step)])
    k = np.arange(1, n1 + 1)
    a = np.column_stack([-xe[k], -xe[k - 1], due[k], due[k - 1]])
    y = x[1:]
    (a1, a2, b1, b2), *_ = np.linalg.lstsq(a, y, rcond=None)
    gain = (b1 + b2) / (1.0 + a1 + a2)
    roots = np.roots([1.0, a1, a2]).astype(complex)
    s = np.log(roots) / h
    wn = float(np.sqrt(np.prod(np.abs(s))))
    zeta = float(-np.sum(s.real) / (2.0 * wn))
    return {"gain": float(gain), "omega_n": wn, "zeta": zeta}


def lugre(make: Factory, Kf: float, m: float | None = None, h: float = H, speeds: Sequence[float] | None = None,
          step_fraction: float = 0.1, travel: float = 1e-3, m_for_loop: float = 3.34) -> dict:
    """The §4.6 procedure: static curve (both directions) -> F_c, F_s, v_s, alpha2, d0; then ± pre-sliding
    steps of amplitude ``step_fraction`` F_s (PROPOSED 0.1, below §4.6's 0.5 F_s bound: the pre-sliding
    model (6.3) assumes z = x, which holds only while |z| << alpha0 + alpha1) -> sigma0, sigma1.

    ``m``: the mass to use in sigma1 = 2 zeta omega_n m - alpha2 (e.g. from §4.5); None uses the mass
    fitted from the step itself, m = sigma0/omega_n^2. Returns ``nominal`` (means over directions/steps)
    and ``range`` (min, max) of every parameter, plus the raw fits.
    """
    speeds = speed_grid() if speeds is None else np.asarray(speeds, float)
    step, x0 = make()
    curve = velocity_friction_curve(step, x0, speeds, Kf, m_for_loop, h, travel=travel)
    st = static_lugre(curve)
    fits = (st["positive"], st["negative"])
    u_hold = -st["d0"] / Kf
    fs = 0.5 * (fits[0]["Fs"] + fits[1]["Fs"])
    alpha2 = 0.5 * (fits[0]["alpha2"] + fits[1]["alpha2"])
    dyn = []
    for sign in (1.0, -1.0):
        step, x0 = make()
        r = presliding_step(step, x0, u_hold, sign * step_fraction * fs / Kf, h)
        sigma0 = Kf / r["gain"]
        m_used = sigma0 / r["omega_n"] ** 2 if m is None else m
        sigma1 = 2.0 * r["zeta"] * r["omega_n"] * m_used - alpha2
        dyn.append({"sigma0": sigma0, "sigma1": sigma1, "m": sigma0 / r["omega_n"] ** 2, **r})
    per = []
    for f in fits:
        for d in dyn:
            s0 = d["sigma0"]
            per.append({"Fc": f["Fc"], "Fs": f["Fs"], "v_s": f["v_s"], "alpha2": f["alpha2"], "sigma0": s0,
                        "sigma1": d["sigma1"], "alpha0": f["Fc"] / s0, "alpha1": (f["Fs"] - f["Fc"]) / s0})
    keys = per[0].keys()
    return {"nominal": {k: float(np.mean([p[k] for p in per])) for k in keys} | {"d0": st["d0"]},
            "range": {k: (min(p[k] for p in per), max(p[k] for p in per)) for k in keys},
            "static": st, "dynamic": dyn, "curve": curve}
