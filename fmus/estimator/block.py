"""The estimator block: online parameter estimation (gradient, gated RLS, DIARC) and the batch mass m*.

Per sample k (spec §0.4, §4.2–§4.4):

* x2m(k) = (x_meas(k) - x_meas(k-1))/h, x2m(0) = 0 (the controller's backward difference);
* the regressors are built from samples up to k and paired with the command applied over the previous
  interval, u_cmd(k-1), which the block keeps (§0.4 item 6: x2m(k) represents t_k - h/2, where
  u_cmd(k-1) acts). ``u`` must be the command after the software limit (u_cmd), never the amplifier
  voltage;
* every regressor signal goes through the same low-pass H_f1 (state-space Tustin, giving x2f and the
  pseudo-acceleration dx2f without a second difference); this chain, :mod:`fmus.estimator.regressors`,
  is also the one the offline identification fits.

Two parameterizations (``form``):

* ``mass`` (Ch. 3, (3.30)): m dx2f + B x2f + Fsc S_ff - d0 1_f = u_Ff, phi = [dx2f, x2f, S_ff, -1_f],
  y = K_f u_f [N], theta = [m, B, Fsc, d0];
* ``vartheta`` (Ch. 4, §3.7): dx2f = b u_f - theta1 x2f - theta2 S_ff + theta3 1_f,
  phi = [-x2f, -S_ff, 1_f, u_f], y = dx2f, vartheta = [theta1, theta2, theta3, b].

Both sets of outputs are always published, converted through ``Kf`` (m = Kf/b, B = theta1 m, ...).

Gating (§4.2): the mass (or b) is updated while |a_d| > ``gate_a``, the other parameters while
|v_d| > ``gate_v`` (absolute thresholds, the §3.7 values by default; §4.2's relative rule with the
trajectory maxima of §5 gives similar numbers). ``gating = false`` updates everything every sample.

Methods: ``rls`` (§4.2), ``diarc`` (§4.3: RLS plus d_l_hat adapted by gamma_dl z2 from the ``z2`` input),
``gradient`` (§4.1) driven either by the prediction error of the same filtered regression
(``gradient_source = prediction``) or by the controller's z2 with the DARC regressor
phi_a = [-alpha1, -S_f(x2), 1, u_c], alpha1 = x2m - z2 (``tracking``, vartheta form only, §3.7). The
direct law pairs z2(k) with the command u_c(k) of the same sample, as the continuous law does.

Timing — deliberately a *state-type* block (``FEEDTHROUGH = False``): ``step(t_k, h)`` reads the sample at
t_k (including the controller's command u_cmd(k) and z2(k), which it stores for the next sample) and
publishes the estimates updated with it, which the controller uses from t_k+1 on. This is exactly the
per-sample order of §3.6 (control with the current estimates, then update; §0.4 item 5) and it keeps the
controller -> estimator -> controller connection free of an algebraic loop (the master refuses a cycle
of feed-through components): the controller reads m_hat and the estimator reads u, so a feed-through
estimator would close one.

Batch mass m* (§4.4, §8.1): :mod:`fmus.estimator.methods.batch_mass`, ``batch_mode`` off | fixed | auto.
In auto mode only samples with a moving reference (|v_d| > gate_v or |a_d| > gate_a), or at most
``auto_holdover`` after one, are accumulated. The auto defaults suit P2P runs (they wait for a braking
phase); for step-like runs, where m* must arrive before braking, use ``auto_balance = 0`` and a short
``auto_settle_window`` (e.g. 125 samples), or the fixed N = 175 of §4.4.
"""
from __future__ import annotations

import math

from fmus.common.contract import Block, Param, ParameterError, Port, bounded, box
from fmus.common.state import Nested, Real, StateError, Vector
from fmus.estimator.methods.batch_mass import MAX_CHECKPOINTS, MAX_SETTLE_WINDOW, BatchMass
from fmus.estimator.methods.diarc import DirectConstant
from fmus.estimator.methods.gradient import Gradient
from fmus.estimator.methods.rls import Rls
from fmus.estimator.regressors import FilteredRegressors

__all__ = ["Estimator"]

_BIG = 1e6

#: the parameter box of each form, in theta order: (lower bound, upper bound, initial value) families
_MASS_BOX = (
    bounded(("m_l", "m_u", "m_0"), (3.2, 12.4, 7.8), "kg",
            ("lower mass bound (also clips m*)", "upper mass bound (also clips m*)",
             "initial mass estimate ((m_l + m_u)/2 for the default range)"), min=0.0, open_min=True, max=1e4),
    bounded(("B_min", "B_max", "B_0"), (6.7, 67.0, 30.0), "N.s/m",
            ("lower bound of B", "upper bound of B", "initial B estimate"), min=-_BIG, max=_BIG),
    bounded(("Fsc_min", "Fsc_max", "Fsc_0"), (1.0, 16.0, 5.0), "N",
            ("lower bound of Fsc", "upper bound of Fsc", "initial Fsc estimate"), min=-_BIG, max=_BIG),
    bounded(("d0_min", "d0_max", "d0_0"), (-33.0, 33.0, 0.0), "N",
            ("lower bound of d0", "upper bound of d0", "initial d0 estimate"), min=-_BIG, max=_BIG),
)
_VARTHETA_BOX = (
    bounded(("theta1_min", "theta1_max", "theta1_0"), (2.0, 20.0, 11.0), "1/s",
            ("lower bound of theta1 = B/m", "upper bound of theta1", "initial theta1"), min=-_BIG, max=_BIG),
    bounded(("theta2_min", "theta2_max", "theta2_0"), (0.3, 4.7, 2.5), "m/s2",
            ("lower bound of theta2 = Fsc/m", "upper bound of theta2", "initial theta2"), min=-_BIG, max=_BIG),
    bounded(("theta3_min", "theta3_max", "theta3_0"), (-10.0, 10.0, 0.0), "m/s2",
            ("lower bound of theta3 = d0/m", "upper bound of theta3", "initial theta3"), min=-_BIG, max=_BIG),
    bounded(("b_min", "b_max", "b_0"), (1.0, 10.0, 5.5), "m/(s2.V)",
            ("lower bound of b = Kf/m (> 0)", "upper bound of b", "initial b"), min=0.0, open_min=True,
            max=_BIG),
)
_BOXES = {form: tuple(fam[0].family for fam in families)
          for form, families in (("mass", _MASS_BOX), ("vartheta", _VARTHETA_BOX))}
_P0 = {"mass": ("P0_m", "P0_B", "P0_Fsc", "P0_d0"), "vartheta": ("P0_vartheta",) * 4}


class Estimator(Block):
    """Online estimates of the plant parameters and the batch mass estimate m* (spec §4)."""

    PARAMS = (
        Param("method", "rls", description="online estimator", choices=("gradient", "rls", "diarc")),
        Param("form", "mass", description="parameterization: mass = [m, B, Fsc, d0] (Ch. 3); vartheta = "
              "[theta1, theta2, theta3, b] (Ch. 4)", choices=("mass", "vartheta")),
        Param("Kf", 27.79, "N/V", "force constant used to form u_F = Kf u and to convert between forms",
              min=0.0, open_min=True, max=1e5),
        Param("omega_f", 2.0 * math.pi * 30.0, "rad/s", "H_f1 natural frequency", min=0.0, open_min=True,
              max=1e6),
        Param("zeta_f", 0.707, "", "H_f1 damping ratio", min=0.0, open_min=True, max=100.0),
        Param("tau_f", 0.1, "s", "H_f2 (high-pass) time constant", min=0.0, open_min=True, max=1e4),
        Param("gating", True, "", "update a parameter only while its regressor is predicted active (§4.2)"),
        Param("gate_v", 0.05, "m/s", "velocity-type parameters active while |v_d| exceeds this", min=0.0,
              max=100.0),
        Param("gate_a", 0.5, "m/s2", "mass (or b) active while |a_d| exceeds this", min=0.0, max=1e5),
        Param("lam", 1.0, "", "RLS forgetting factor", min=0.0, open_min=True, max=1.0),
        Param("P_trace_max", 1e9, "", "upper bound on tr P under forgetting", min=0.0, open_min=True, max=1e300),
        # mass form box, initial estimates, covariance (§3.6, §4.2)
        *box(*_MASS_BOX),
        Param("P0_m", 1.0, "", "initial covariance of m", min=0.0, open_min=True, max=1e12),
        Param("P0_B", 1e3, "", "initial covariance of B", min=0.0, open_min=True, max=1e12),
        Param("P0_Fsc", 1e2, "", "initial covariance of Fsc", min=0.0, open_min=True, max=1e12),
        Param("P0_d0", 1e2, "", "initial covariance of d0", min=0.0, open_min=True, max=1e12),
        # vartheta form (§1.5, §3.7)
        *box(*_VARTHETA_BOX),
        Param("P0_vartheta", 10.0, "", "initial covariance (all four vartheta components)", min=0.0,
              open_min=True, max=1e12),
        # gradient (§4.1, §3.7)
        Param("gradient_source", "prediction", description="gradient driven by the regression's prediction "
              "error, or by the controller's z2 (DARC, vartheta form)", choices=("prediction", "tracking")),
        Param("gamma_1", 200.0, "", "adaptation rate of the first parameter (form order)", min=0.0, max=1e12),
        Param("gamma_2", 200.0, "", "adaptation rate of the second parameter", min=0.0, max=1e12),
        Param("gamma_3", 3e4, "", "adaptation rate of the third parameter", min=0.0, max=1e12),
        Param("gamma_4", 200.0, "", "adaptation rate of the fourth parameter", min=0.0, max=1e12),
        # DIARC (§4.3)
        Param("dl_gamma", 2e5, "", "rate gamma_dl of d_l_hat (N/m in mass form, 1/s2 in vartheta form)",
              min=0.0, max=1e12),
        Param("dl_max", 10.0, "", "|d_l_hat| bound (N in mass form, m/s2 in vartheta form)", min=0.0, max=1e6),
        # batch mass (§4.4, §8.1)
        Param("batch_mode", "fixed", description="batch mass estimate: off, fixed N, or automatic",
              choices=("off", "fixed", "auto")),
        Param("N", 2500, "", "fixed mode: samples from time zero (2500 P2P, 175 step-like)", min=1, max=10**9),
        Param("cond_max", 1e8, "", "fixed mode: largest accepted condition number of the 2x2 matrix",
              min=1.0, max=1e300),
        Param("auto_energy_a", 0.05, "", "auto: minimum int a_ff^2 dt [m2/s3]", min=0.0, max=1e12),
        Param("auto_energy_v", 1e-3, "", "auto: minimum int v_ff^2 dt [m2/s]", min=0.0, max=1e12),
        Param("auto_info_min", 0.05, "", "auto: minimum lambda_min/trace of the scaled information matrix",
              min=0.0, max=0.5),
        Param("auto_settle_tol", 0.01, "", "auto: maximum relative spread of the running m over the window",
              min=0.0, open_min=True, max=10.0),
        Param("auto_settle_window", 500, "", "auto: settling window in samples", min=1, max=MAX_SETTLE_WINDOW),
        Param("auto_balance", 0.4, "", "auto: minimum share of sum a^2 from each sign of the acceleration "
              "(0 = off; use 0 for step-like runs)", min=0.0, max=0.5),
        Param("auto_holdover", 0.5, "s", "auto: keep accumulating this long after the reference stops moving",
              min=0.0, max=1e6),
        Param("auto_stride", 25, "", "auto: samples between checkpoints of the running m", min=1,
              max=MAX_SETTLE_WINDOW),
    )
    INPUTS = (
        Port("u", "V", "command actually applied, u_cmd (after the software limit)"),
        Port("x_meas", "m", "measured position"),
        Port("x_d", "m", "desired position (reserved for gating rules)"),
        Port("v_d", "m/s", "desired velocity (gating)"),
        Port("a_d", "m/s2", "desired acceleration (gating)"),
        Port("z2", "m/s", "controller's second error variable (DIARC d_l, tracking gradient)"),
    )
    OUTPUTS = (
        Port("m_hat", "kg", "mass estimate"),
        Port("B_hat", "N.s/m", "viscous-friction estimate"),
        Port("Fsc_hat", "N", "Coulomb-friction estimate"),
        Port("d0_hat", "N", "constant-disturbance estimate (canonical + sign)"),
        Port("theta1_hat", "1/s", "B/m estimate"),
        Port("theta2_hat", "m/s2", "Fsc/m estimate"),
        Port("theta3_hat", "m/s2", "d0/m estimate"),
        Port("b_hat", "m/(s2.V)", "Kf/m estimate"),
        Port("dl_hat", "", "directly adapted constant d_l (DIARC; N in mass form, m/s2 in vartheta form)"),
        Port("m_star", "kg", "batch mass estimate, clipped to [m_l, m_u] (m_u until valid)"),
        Port("m_star_valid", "", "1 once m_star is valid (latched)"),
        Port("m_star_running", "kg", "running unclipped batch solution (diagnostic; 0 while undefined)"),
        Port("t_m_star", "s", "time from which m_star is valid (0 until then)"),
        Port("P_trace", "", "trace of the RLS covariance (health)"),
        Port("eps", "", "a-priori prediction error of the regression (N or m/s2)"),
    )
    FEEDTHROUGH = False
    VARIABLE_STEP = False  # the Tustin filters are discretized once, at the first step
    # the method's state (``_theta`` is the method's own list, not a field of its own), the regressor
    # scratch, the filters and the batch sums (made at the first step, with h) and the last moving time
    # (-inf before any)
    STATE = {"_rls": Nested(optional=True), "_grad": Nested(optional=True), "_dl": Nested(optional=True),
             "_phi": Vector(), "_h": Real(optional=True), "_regressors": Nested(optional=True),
             "_batch": Nested(optional=True), "_t_moving": Real(finite=False)}

    def validate(self, p: dict) -> None:
        if p["method"] == "gradient" and p["gradient_source"] == "tracking" and p["form"] != "vartheta":
            raise ParameterError("gradient_source", "tracking", "'prediction' unless form = 'vartheta' (the "
                                 "DARC regressor of §3.7 exists only in the vartheta form)")
        if p["auto_stride"] > p["auto_settle_window"]:
            raise ParameterError("auto_stride", p["auto_stride"],
                                 f"<= auto_settle_window = {p['auto_settle_window']}")
        # the window holds window // stride + 1 checkpoints, all kept and compared at every checkpoint
        if p["auto_settle_window"] // p["auto_stride"] + 1 > MAX_CHECKPOINTS:
            low = -(-p["auto_settle_window"] // (MAX_CHECKPOINTS - 1))
            raise ParameterError("auto_stride", p["auto_stride"],
                                 f">= {low} with auto_settle_window = {p['auto_settle_window']}: at most "
                                 f"{MAX_CHECKPOINTS} checkpoints of the running m per window (MAX_CHECKPOINTS)")

    def output_bounds(self) -> dict[str, tuple[float, float]]:
        c = self.cfg
        return {"m_star": (c.m_l, c.m_u), "m_star_valid": (0.0, 1.0)}

    def initialize(self, t0: float) -> None:
        c = self.cfg
        cfg = c._asdict()
        self._mass = c.form == "mass"
        box = _BOXES[c.form]
        theta0 = [cfg[f.initial] for f in box]
        lo = [cfg[f.lower] for f in box]
        hi = [cfg[f.upper] for f in box]
        p0 = [cfg[n] for n in _P0[c.form]]
        self._rls = self._grad = self._dl = None
        if c.method == "gradient":
            self._grad = Gradient(theta0, (c.gamma_1, c.gamma_2, c.gamma_3, c.gamma_4), lo, hi)
            self._theta = self._grad.theta
            self._tracking = c.gradient_source == "tracking"
        else:
            self._rls = Rls(theta0, p0, lo, hi, c.lam, c.P_trace_max)
            self._theta = self._rls.theta
            if c.method == "diarc":
                self._dl = DirectConstant(c.dl_gamma, -c.dl_max, c.dl_max)
        # active sets by (velocity gate, acceleration gate)
        acc, vel = ((0,), (1, 2, 3)) if self._mass else ((3,), (0, 1, 2))
        if c.gating:
            self._active = {(False, False): (), (True, False): vel, (False, True): acc,
                            (True, True): tuple(sorted(vel + acc))}
        else:
            self._active = {k: (0, 1, 2, 3) for k in ((False, False), (True, False), (False, True), (True, True))}
        self._phi = [0.0, 0.0, 0.0, 0.0]
        self._regressors = None  # built on the first step, when h is known
        self._h = None
        self._batch = None
        self._t_moving = -math.inf
        self.dl_hat = 0.0
        self._publish_theta()
        self.m_star = c.m_u
        self.m_star_valid = 0.0
        self.m_star_running = 0.0
        self.t_m_star = 0.0
        self.P_trace = self._rls.trace() if self._rls else 0.0

    def prepare_state(self, values) -> None:
        """A state saved after the first step has the filters and batch sums made then, with its h."""
        h = values.get("_h")
        if h is None:
            return
        if type(h) is not float or not 0.0 < h < math.inf:
            raise StateError("_h", f"{h!r}: allowed none or a finite step > 0 s")
        try:
            self._start(h)
        except ValueError as err:
            raise StateError("_h", f"{h!r}: {err}") from None

    def _start(self, h: float) -> None:
        c = self.cfg
        self._h = h
        self._consts = (c.Kf, c.gate_v, c.gate_a, c.auto_holdover)
        self._regressors = FilteredRegressors(c.omega_f, c.zeta_f, h)
        self._batch = BatchMass(c.batch_mode, c.N, c.m_l, c.m_u, c.tau_f, h, c.cond_max, c.auto_energy_a,
                                c.auto_energy_v, c.auto_info_min, c.auto_settle_tol, c.auto_settle_window,
                                c.auto_stride, c.auto_balance)

    def step(self, t: float, h: float) -> None:
        if self._regressors is None:
            self._start(h)
        elif abs(h - self._h) > 1e-9 * self._h:
            raise ValueError(f"communication step h = {h!r} s differs from the first step {self._h!r} s; the "
                             "estimator's discrete filters assume a fixed step")
        Kf, gate_v, gate_a, holdover = self._consts
        v, sf, vf, af, sff, one, uf = self._regressors.step(self.x_meas, self.u, h)
        phi = self._phi
        if self._mass:
            phi[0], phi[1], phi[2], phi[3] = af, vf, sff, -one
            y = Kf * uf
        else:
            phi[0], phi[1], phi[2], phi[3] = -vf, -sff, one, uf
            y = af
        vd, ad = self.v_d, self.a_d
        va = vd > gate_v or vd < -gate_v
        aa = ad > gate_a or ad < -gate_a
        active = self._active[(va, aa)]
        if self._rls is not None:
            self.eps = self._rls.update(phi, y, active)
            if self._dl is not None:
                self.dl_hat = self._dl.update(self.z2, h)
            self.P_trace = self._rls.trace()
        elif self._tracking:
            z2 = self.z2
            phi_a = self._phi
            phi_a[0], phi_a[1], phi_a[2], phi_a[3] = -(v - z2), -sf, 1.0, self.u
            self._grad.update_direct(phi_a, z2, h)
        else:
            self.eps = self._grad.update_prediction(phi, y, active, h)
        self._publish_theta()
        b = self._batch
        if va or aa:
            self._t_moving = t
        if b.update(af, vf, Kf * uf, t - self._t_moving <= holdover):
            self.m_star, self.m_star_valid, self.t_m_star = b.m_star, 1.0, t + h
        mr = b.m_running
        self.m_star_running = mr if math.isfinite(mr) else 0.0

    def _publish_theta(self) -> None:
        th, Kf = self._theta, self.cfg.Kf
        if self._mass:
            m, B, F, d = th
            self.m_hat, self.B_hat, self.Fsc_hat, self.d0_hat = m, B, F, d
            self.theta1_hat, self.theta2_hat, self.theta3_hat, self.b_hat = B / m, F / m, d / m, Kf / m
        else:
            t1, t2, t3, b = th
            m = Kf / b
            self.theta1_hat, self.theta2_hat, self.theta3_hat, self.b_hat = t1, t2, t3, b
            self.m_hat, self.B_hat, self.Fsc_hat, self.d0_hat = m, t1 * m, t2 * m, t3 * m
