"""Shared pieces of the Chapter 2 (known-mass, normalized) laws: SARC, SDCARC and the direct ARC.

Parameters in normalized units (spec §1.1 (2.2)): theta = [B_m, F_scm, d_0m] = [B, F_sc, d_0]/m, the
input u_n = K_f u / m. The design-dependent constants (M1, u_abd, M2, L22) are computed once at reset
from the parameters, the controller's m, K_f, u_limit and the design-trajectory limits v_d_max, a_d_max.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fmus.common.contract import Param, ParameterError, bounded, box
from fmus.common.friction import smooth_sign
from fmus.common.state import Real
from fmus.common.saturation import sigma1, sigma1_m1, sigma2, sigma2_l22
from fmus.controller.guub import DesignReport, ch2_report
from fmus.controller.laws.law import THETA_HAT, Z1, Z2, Law


def sigma_params(L11, L12, k1, L21, k21, k22) -> tuple[Param, ...]:
    return (
        Param("L11", L11, "m", "sigma1 linear-region half-width L11", min=0.0, open_min=True, max=1.0),
        Param("L12", L12, "m", "sigma1 saturation onset L12 (> L11)", min=0.0, open_min=True, max=1.0),
        Param("k1", k1, "1/s", "sigma1 slope k1 (position-loop gain)", min=0.0, open_min=True, max=1e6),
        Param("L21", L21, "m/s", "sigma2 first-slope width L21", min=0.0, open_min=True, max=100.0),
        Param("k21", k21, "1/s", "sigma2 first slope k21 (normal-operation gain)", min=0.0, open_min=True,
              max=1e7),
        Param("k22", k22, "1/s", "sigma2 second slope k22 (transient gain)", min=0.0, open_min=True, max=1e7),
        Param("M2", 0.0, "m/s2", "sigma2 plateau M2; 0 = 0.99 (u_bd - u_abd) (spec §3.4)", min=0.0, max=1e6),
        Param("bounded_sigma2", False, "", "use the bounded sigma2 (plateau M2 beyond L22) instead of the "
              "unbounded hardware variant (spec §2.2)"),
    )


#: why an initial estimate must lie in its box (added to the error message)
_PROJECTION = "projection, §2.3"


def box_params(gammas, gamma_units=("1/m2", "1/s2", "1/s2")) -> tuple[Param, ...]:
    g1, g2, g3 = gammas
    return box(
        bounded(("B_min", "B_max", "B_0"), (2.0, 20.0, 11.0), "1/s",
                ("lower bound of B_m = B/m", "upper bound of B_m", "initial estimate of B_m"),
                min=-1e6, max=1e6, note=_PROJECTION),
        bounded(("Fsc_min", "Fsc_max", "Fsc_0"), (0.3, 4.7, 2.5), "m/s2",
                ("lower bound of F_scm = F_sc/m", "upper bound of F_scm", "initial estimate of F_scm"),
                min=-1e6, max=1e6, note=_PROJECTION),
        bounded(("d0_min", "d0_max", "d0_0"), (-10.0, 10.0, 0.0), "m/s2",
                ("lower bound of d_0m = d_0/m (canonical + sign)", "upper bound of d_0m",
                 "initial estimate of d_0m"), min=-1e6, max=1e6, note=_PROJECTION),
    ) + (
        Param("gamma_B", g1, gamma_units[0], "adaptation rate of B_m", min=0.0, max=1e12),
        Param("gamma_Fsc", g2, gamma_units[1], "adaptation rate of F_scm", min=0.0, max=1e12),
        Param("gamma_d0", g3, gamma_units[2], "adaptation rate of d_0m (acts as the integral gain)", min=0.0,
              max=1e12),
    )


DESIGN_PARAMS = (
    Param("v_d_max", 1.0, "m/s", "design-trajectory speed limit max|x2d| used in u_abd (spec §2.4)", min=0.0,
          max=100.0),
    Param("a_d_max", 12.0, "m/s2", "design-trajectory acceleration limit max|a_d| used in u_abd", min=0.0,
          max=1e6),
    Param("h_design", 5.0, "m/s2", "design bound h of the z2-channel mismatch, for check (c) only (spec §2.5)",
          min=0.0, max=1e6),
)


def check_sigma(p: dict, bounded: bool, M2: float, L22: float) -> None:
    if p["L12"] <= p["L11"]:
        raise ParameterError("L12", p["L12"], f"> L11 = {p['L11']:g} m")
    if bounded and not L22 > p["L21"]:
        raise ParameterError("M2", M2, f"> k21 L21 = {p['k21'] * p['L21']:g} m/s2 for the bounded sigma2 "
                             f"(its second slope must reach M2; L22 = {L22:g} m/s <= L21)")


class Ch2Law(Law):
    """Common constants of the known-mass laws; subclasses implement ``output`` and ``advance``."""

    OUTPUTS = (Z1, Z2) + THETA_HAT[:3]
    BOUNDS = {"theta_hat_1": ("B_min", "B_max"), "theta_hat_2": ("Fsc_min", "Fsc_max"),
              "theta_hat_3": ("d0_min", "d0_max")}
    #: the adapted estimates; the constants follow from the parameters
    STATE = {"th1": Real(), "th2": Real(), "th3": Real()}

    @classmethod
    def design(cls, params: Mapping[str, Any], common: Mapping[str, Any],
               h: float | None = None) -> DesignReport:
        p = params
        return ch2_report(cls.NAME, k1=p["k1"], L11=p["L11"], L12=p["L12"], L21=p["L21"], k21=p["k21"],
                          k22=p["k22"], theta_min=(p["B_min"], p["Fsc_min"], p["d0_min"]),
                          theta_max=(p["B_max"], p["Fsc_max"], p["d0_max"]), v_d_max=p["v_d_max"],
                          a_d_max=p["a_d_max"], u_bd=common["Kf"] * common["u_limit"] / common["m"],
                          h=p["h_design"], M2=p["M2"])

    @classmethod
    def validate(cls, p: dict, common: dict) -> None:
        rep = cls.design(p, common)
        check_sigma(p, p["bounded_sigma2"], rep.derived["M2"], rep.derived["L22"])

    def reset(self) -> None:
        p = self.p
        rep = self.design(p, vars(self.common))
        self.report = rep
        self.M1 = sigma1_m1(p["k1"], p["L11"], p["L12"])
        self.M2 = rep.derived["M2"]
        self.L22 = sigma2_l22(p["k21"], p["k22"], p["L21"], self.M2)
        self.th1, self.th2, self.th3 = p["B_0"], p["Fsc_0"], p["d0_0"]
        self.scale = self.common.m / self.common.Kf

    def _sarc_output(self, io, full_regressor: bool) -> tuple[float, float]:
        """One sample of (2.4)–(2.12) in the normalized input: returns (u_n, z2).

        The regressor's first entry is -x2m (the full regressor of the direct ARC (2.7)) or -alpha1 (the
        bounded phi_b of SARC). The estimate used in u_n is the current one; the clipped gradient update
        theta_hat <- clip(theta_hat + T Gamma phi z2), (2.8)/(2.9), is :meth:`_sarc_advance`'s and takes
        effect from the next sample.
        """
        p = self.p
        z1 = io.x_meas - io.x_d
        s1, ds1 = sigma1(z1, p["k1"], p["L11"], p["L12"])
        a1 = io.v_d - s1
        x2 = io.v_meas
        z2 = x2 - a1
        sf = smooth_sign(x2)
        v_reg = x2 if full_regressor else a1
        th1, th2, th3 = self.th1, self.th2, self.th3
        u_n = (th1 * v_reg + th2 * sf - th3 + io.a_d + ds1 * s1
               - sigma2(z2, p["k21"], p["k22"], p["L21"], self.L22, p["bounded_sigma2"]))
        io.z1, io.z2 = z1, z2
        io.theta_hat_1, io.theta_hat_2, io.theta_hat_3 = th1, th2, th3
        self._pend = (v_reg, sf, z2)
        return u_n, z2

    def _sarc_advance(self, h: float) -> None:
        p = self.p
        v_reg, sf, z2 = self._pend
        x = self.th1 - h * p["gamma_B"] * v_reg * z2
        self.th1 = p["B_min"] if x < p["B_min"] else p["B_max"] if x > p["B_max"] else x
        x = self.th2 - h * p["gamma_Fsc"] * sf * z2
        self.th2 = p["Fsc_min"] if x < p["Fsc_min"] else p["Fsc_max"] if x > p["Fsc_max"] else x
        x = self.th3 + h * p["gamma_d0"] * z2
        self.th3 = p["d0_min"] if x < p["d0_min"] else p["d0_max"] if x > p["d0_max"] else x

    def warnings(self, h: float) -> list[str]:
        return [f"{self.NAME}: GUUB constraint {c.id} {c.text} not met (lhs {c.lhs:.6g}, rhs {c.rhs:.6g})"
                for c in self.report.failed()]
