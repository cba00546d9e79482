"""ARC with LuGre dynamic-friction compensation (spec §3.8, (5.12)–(5.20)); set-1 defaults of §3.8.5.

Normalized by the input gain (§1.6): forces in V, m_n = m / K_f with the controller's m, K_f (the Ch. 5
scenarios use K_f = 1, m = 0.1472). Per sample (§3.8.7):
e = x1m - x1d, de = x2m - x2d, p = de + k e; r = |x2m| / g(x2m) with the nominal alpha0, alpha1, v_s;
phi = [-zh1, r zh2, -x2m] (+ [1] with use_d0);
u = f_hat + m_n (a_d - k de) - theta4_hat - k_s p + u_s2, f_hat = th1 zh1 - th2 r zh2 + th3 x2m;
u_s2 = -(h_s^2/(4 eps0) + delta^2/(4 eps1)) p, h_s = sum_j |th_j,max - th_j,min| |phi_j|
       + th1_max (z_max - z_min) + th2_max r (z_max - z_min)            (PROPOSED, §3.8.2);
theta_hat <- clip(theta_hat + T Gamma phi p);   (theta4: + T gamma4 p)
zh1 <- clip(zh1 + T (x2m - r zh1 - gamma_z1 p)), zh2 <- clip(zh2 + T (x2m - r zh2 + gamma_z2 r p)), to
[-z_max, z_max] (dual observers (5.20) with projection). Set 2: k_s = 800, Gamma = diag(1e5, 100, 500),
use_d0 = true, gamma4 = 1.5e5 (scenarios override). Sampling (§3.8.6): ``warnings(h)`` reports
k_s h / m_n > 1 (the ZOH pole of the p-loop leaves the unit circle near there).

Diagnostics: z1 = e, z2 = p, theta_hat_1..4, f_hat (V), zf_hat1, zf_hat2.
"""
from collections.abc import Mapping
from typing import Any

from fmus.common.contract import Param, Port, bounded, box
from fmus.common.friction import stribeck_g
from fmus.common.state import Real
from fmus.controller.guub import DesignReport, lugre_report
from fmus.controller.laws.law import THETA_HAT, Z1, Z2, Law


class LugreArc(Law):
    NAME = "lugre_arc"
    DESCRIPTION = "ARC with LuGre friction compensation and dual bristle-state observers (spec §3.8)"
    PARAMS = (
        Param("k", 400.0, "1/s", "sliding-variable corner k, p = de + k e", min=0.0, open_min=True, max=1e6),
        Param("k_s", 400.0, "V.s/m", "linear robust gain k_s (set 2: 800)", min=0.0, max=1e9),
        Param("eps0", 5e3, "V.m/s", "robust-term tolerance epsilon0 of (5.16) (E10)", min=0.0, open_min=True,
              max=1e12),
        Param("eps1", 5e3, "m/(s.V)", "robust-term tolerance epsilon1 of (5.16) (E10)", min=0.0, open_min=True,
              max=1e12),
        Param("delta", 1.0, "", "known bound function delta of the uncertain nonlinearity (constant)", min=0.0,
              max=1e6),
        Param("alpha0", 0.011, "m", "nominal LuGre alpha0 in g(v)", min=0.0, open_min=True, max=10.0),
        Param("alpha1", 0.009, "m", "nominal LuGre alpha1 in g(v)", min=0.0, max=10.0),
        Param("v_s", 0.02, "m/s", "nominal Stribeck velocity", min=0.0, open_min=True, max=100.0),
        Param("z_max", 0.02, "m", "observer bound: zh in [-z_max, z_max] (alpha0 + alpha1)", min=0.0,
              open_min=True, max=10.0),
        Param("gamma_z1", 1.0, "", "correction gain of observer 1", min=0.0, max=1e9),
        Param("gamma_z2", 1.0, "s", "correction gain of observer 2", min=0.0, max=1e9),
        *box(bounded(("th1_min", "th1_max", "th1_0"), (0.0, 20.0, 5.0), "V/m",
                     ("lower bound of theta1 = sigma0", "upper bound of theta1", "initial theta1"),
                     min=-1e9, max=1e9),
             bounded(("th2_min", "th2_max", "th2_0"), (0.0, 0.05, 0.02), "V.s/m",
                     ("lower bound of theta2 = sigma1 rho", "upper bound of theta2", "initial theta2"),
                     min=-1e9, max=1e9),
             bounded(("th3_min", "th3_max", "th3_0"), (0.0, 0.2, 0.05), "V.s/m",
                     ("lower bound of theta3 = sigma1 + alpha2", "upper bound of theta3", "initial theta3"),
                     min=-1e9, max=1e9)),
        Param("gamma1", 2000.0, "V/m3", "adaptation rate of theta1 (set 2: 1e5)", min=0.0, max=1e15),
        Param("gamma2", 200.0, "V.s2/m3", "adaptation rate of theta2 (set 2: 100)", min=0.0, max=1e15),
        Param("gamma3", 100.0, "V.s2/m3", "adaptation rate of theta3 (set 2: 500)", min=0.0, max=1e15),
        Param("use_d0", False, "", "add theta4 = d0 (second design, §3.8.5)"),
        *bounded(("th4_min", "th4_max", "th4_0"), (-0.1, 0.1, 0.0), "V",
                 ("lower bound of theta4 = d0 (PROPOSED)", "upper bound of theta4", "initial theta4"),
                 min=-1e9, max=1e9),
        Param("gamma4", 1.5e5, "V/m", "adaptation rate of theta4", min=0.0, max=1e15),
    )
    OUTPUTS = (Z1, Z2) + THETA_HAT + (
        Port("f_hat", "N", "friction-force estimate (LuGre ARC)"),
        Port("zf_hat1", "m", "first bristle-state observer (LuGre ARC)"),
        Port("zf_hat2", "m", "second bristle-state observer (LuGre ARC)"),
    )
    BOUNDS = {"theta_hat_1": ("th1_min", "th1_max"), "theta_hat_2": ("th2_min", "th2_max"),
              "theta_hat_3": ("th3_min", "th3_max")}
    #: the estimates and the two bristle-state observers
    STATE = {n: Real() for n in ("th1", "th2", "th3", "th4", "zh1", "zh2")}

    @classmethod
    def design(cls, params: Mapping[str, Any], common: Mapping[str, Any],
               h: float | None = None) -> DesignReport:
        return lugre_report(m_n=common["m"] / common["Kf"], k_s=params["k_s"], h=h)

    @classmethod
    def bounds(cls, params: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
        zm = params["z_max"]
        # theta_hat_4 is the projected d0 with use_d0, else 0
        extra = {"theta_hat_4": (params["th4_min"], params["th4_max"])} if params["use_d0"] else {}
        return {**super().bounds(params), "zf_hat1": (-zm, zm), "zf_hat2": (-zm, zm), **extra}

    def reset(self) -> None:
        p = self.p
        self.m_n = self.common.m / self.common.Kf
        self.th1, self.th2, self.th3 = p["th1_0"], p["th2_0"], p["th3_0"]
        self.th4 = p["th4_0"] if p["use_d0"] else 0.0
        self.zh1 = self.zh2 = 0.0
        zr = 2.0 * p["z_max"]
        self._c0 = p["th1_max"] * zr + (abs(p["th4_max"] - p["th4_min"]) if p["use_d0"] else 0.0)
        self._c_r = p["th2_max"] * zr
        self._d1 = abs(p["th1_max"] - p["th1_min"])
        self._d2 = abs(p["th2_max"] - p["th2_min"])
        self._d3 = abs(p["th3_max"] - p["th3_min"])
        self._q0 = 0.25 / p["eps0"]
        self._q1 = 0.25 * p["delta"] ** 2 / p["eps1"]

    def output(self, io, h_prev: float | None) -> float:
        p = self.p
        x2 = io.v_meas
        e = io.x_meas - io.x_d
        de = x2 - io.v_d
        k = p["k"]
        s = de + k * e
        r = abs(x2) / stribeck_g(x2, p["alpha0"], p["alpha1"], p["v_s"])
        zh1, zh2 = self.zh1, self.zh2
        th1, th2, th3, th4 = self.th1, self.th2, self.th3, self.th4
        f_hat = th1 * zh1 - th2 * r * zh2 + th3 * x2
        phi1, phi2, phi3 = -zh1, r * zh2, -x2
        hs = (self._d1 * abs(phi1) + self._d2 * abs(phi2) + self._d3 * abs(phi3) + self._c0 + self._c_r * r)
        u = f_hat + self.m_n * (io.a_d - k * de) - th4 - p["k_s"] * s - (hs * hs * self._q0 + self._q1) * s
        io.z1, io.z2 = e, s
        io.theta_hat_1, io.theta_hat_2, io.theta_hat_3, io.theta_hat_4 = th1, th2, th3, th4
        io.f_hat, io.zf_hat1, io.zf_hat2 = f_hat, zh1, zh2
        self._pend = (phi1, phi2, phi3, s, r, x2)
        return u

    def advance(self, io, h: float) -> None:
        p = self.p
        phi1, phi2, phi3, s, r, x2 = self._pend
        th1, th2, th3, th4, zh1, zh2 = self.th1, self.th2, self.th3, self.th4, self.zh1, self.zh2
        x = th1 + h * p["gamma1"] * phi1 * s
        self.th1 = p["th1_min"] if x < p["th1_min"] else p["th1_max"] if x > p["th1_max"] else x
        x = th2 + h * p["gamma2"] * phi2 * s
        self.th2 = p["th2_min"] if x < p["th2_min"] else p["th2_max"] if x > p["th2_max"] else x
        x = th3 + h * p["gamma3"] * phi3 * s
        self.th3 = p["th3_min"] if x < p["th3_min"] else p["th3_max"] if x > p["th3_max"] else x
        if p["use_d0"]:
            x = th4 + h * p["gamma4"] * s
            self.th4 = p["th4_min"] if x < p["th4_min"] else p["th4_max"] if x > p["th4_max"] else x
        zm = p["z_max"]
        x = zh1 + h * (x2 - r * zh1 - p["gamma_z1"] * s)
        self.zh1 = -zm if x < -zm else zm if x > zm else x
        x = zh2 + h * (x2 - r * zh2 + p["gamma_z2"] * r * s)
        self.zh2 = -zm if x < -zm else zm if x > zm else x

    def warnings(self, h: float) -> list[str]:
        rep = self.design(self.p, vars(self.common), h)
        return [f"lugre_arc: k_s T / m = {c.lhs:.3g} > 1 at T = {h:g} s: the sampled p-loop has little or no "
                f"stability margin (spec §3.8.6; use a smaller communication step)" for c in rep.failed()]
