"""SARC with unknown mass (spec §3.6, (3.2)–(3.28)); forces in N, u_c = u_F / K_f.

Per sample (§3.6 algorithm):
1. z1, sigma1, sigma1', alpha1 = x2d - sigma1(z1), z2 = x2m - alpha1 with the current stage's gains;
2. m_c = m_hat (stage 1, clipped to [m_l, m_u]; (m_l + m_u)/2 while the input is still <= 0) or m* (stage 2);
3. u_F = B_hat alpha1 + Fsc_hat S_f(x2m) - d0_hat - dl_hat + m_c (a_d + sigma1' sigma1) - sigma2(z2)   (3.7)/(3.27)
   with theta_hat = [B_hat, Fsc_hat, d0_hat] taken from the estimator inputs (RLS, §4.2), clipped to the box;
4. dl_hat <- clip(dl_hat + T gamma_dl z2, [dl_min, dl_max])   (3.28), forward Euler.

Gains: stage 1 from the §3.6 design rule with m_d = m_u (fmus.controller.guub.design_ch3); when the
input ``m_star_valid`` rises (>= 0.5) the law switches, once, at that sample boundary: m* is clipped to
[m_l, m_u], the gains are recomputed with the design mass (1 + mu) m* (mass margin, PROPOSED option of §3.6)
and u_abd recomputed, and from that same sample on (3.27) uses m_c = m* (the clipped estimate itself).

Bumpless behaviour (our choice; the thesis describes an instantaneous switch): sigma1 and sigma2 are
static functions, so there is no filter or integrator state to re-initialize; dl_hat is KEPT (it is an
estimate of a physical constant force and provides the integral action, which would otherwise have to
be rebuilt — the thesis credits it with the zero dwell error), and the RLS estimates come from the
estimator unchanged. The command therefore jumps only by the change of m_c and of the gains, i.e. the
thesis' instantaneous switch. A later fall of m_star_valid does not switch back.

Diagnostics: theta_hat_1..3 = the estimator's [B, F_sc, d0] used, theta_hat_4 = dl_hat, m_used = m_c,
stage = 1 or 2. ``reports`` holds the stage design reports (a3)–(d3), then (a4)–(d4).
"""
from collections.abc import Mapping
from typing import Any

from fmus.common.contract import Param, ParameterError, bounded
from fmus.common.friction import smooth_sign
from fmus.common.saturation import sigma1, sigma2
from fmus.common.state import Integer, Real, StateError
from fmus.controller.guub import Ch3Box, DesignReport, design_ch3
from fmus.controller.laws.law import THETA_HAT, Z1, Z2, Law


class SarcUm(Law):
    NAME = "sarc_um"
    DESCRIPTION = "SARC with unknown mass: RLS + batch mass estimate, gain switch (spec §3.6)"
    PARAMS = (
        *bounded(("m_l", "m_u"), (1.0, 4.0), "kg",
                 ("lower mass bound m_l", "upper mass bound m_u (stage-1 design mass)"), min=0.0, open_min=True,
                 max=1e4),
        *bounded(("B_min", "B_max"), (6.7, 67.0), "N.s/m",
                 ("lower bound of B (box for the estimator and u_abd)", "upper bound of B"), min=-1e6, max=1e6),
        *bounded(("Fsc_min", "Fsc_max"), (1.0, 16.0), "N", ("lower bound of F_sc", "upper bound of F_sc"),
                 min=-1e6, max=1e6),
        *bounded(("d0_min", "d0_max"), (-33.0, 33.0), "N",
                 ("lower bound of d0 (canonical + sign)", "upper bound of d0"), min=-1e6, max=1e6),
        *bounded(("dl_min", "dl_max", "dl_0"), (-10.0, 10.0, 0.0), "N",
                 ("lower bound of the directly adapted d_l", "upper bound of d_l", "initial dl_hat"),
                 min=-1e6, max=1e6),
        Param("gamma_dl", 2e5, "N/m", "adaptation rate of dl_hat (3.28)", min=0.0, max=1e12),
        Param("h_design", 10.0, "N", "uncertainty bound used by the gain design rule (spec §2.5, §3.6)",
              min=0.0, max=1e6),
        Param("mu", 0.0, "", "mass margin: stage-2 gains designed for (1 + mu) m*", min=0.0, max=10.0),
        Param("L11", 50e-6, "m", "sigma1 L11 of the design rule", min=0.0, open_min=True, max=1.0),
        Param("L12", 70e-6, "m", "sigma1 L12 of the design rule (> L11)", min=0.0, open_min=True, max=1.0),
        Param("v_d_max", 1.0, "m/s", "design-trajectory speed limit used in u_abd", min=0.0, max=100.0),
        Param("a_d_max", 12.0, "m/s2", "design-trajectory acceleration limit used in u_abd", min=0.0, max=1e6),
        Param("bounded_sigma2", False, "", "use the bounded sigma2 instead of the unbounded variant"),
    )
    BOUNDS = {"theta_hat_1": ("B_min", "B_max"), "theta_hat_2": ("Fsc_min", "Fsc_max"),
              "theta_hat_3": ("d0_min", "d0_max"), "theta_hat_4": ("dl_min", "dl_max")}
    #: besides these, the law sets the controller's own m_used and stage
    OUTPUTS = (Z1, Z2) + THETA_HAT
    #: the stage, m* once switched (the stage-2 gains are designed from it: state_restored), d_l and the
    #: time since initialization
    STATE = {"stage": Integer(1, 2), "m_star": Real(optional=True), "t_switch": Real(optional=True),
             "dl": Real(), "_t": Real()}

    @classmethod
    def validate(cls, p: dict, common: dict) -> None:
        if p["L12"] <= p["L11"]:
            raise ParameterError("L12", p["L12"], f"> L11 = {p['L11']:g} m")

    @staticmethod
    def _box(p: Mapping[str, Any]) -> Ch3Box:
        return Ch3Box(p["B_max"], p["Fsc_max"], max(abs(p["d0_min"]), abs(p["d0_max"])),
                      max(abs(p["dl_min"]), abs(p["dl_max"])))

    @classmethod
    def design(cls, params: Mapping[str, Any], common: Mapping[str, Any],
               h: float | None = None) -> DesignReport:
        """The stage-1 report: the §3.6 gain design for m_d = m_u."""
        p = params
        _, rep = design_ch3(p["m_u"], u_bd=common["Kf"] * common["u_limit"], v_d_max=p["v_d_max"],
                            a_d_max=p["a_d_max"], box=cls._box(p), h_design=p["h_design"], stage=1,
                            L11=p["L11"], L12=p["L12"])
        return rep

    def _gains(self, m_d: float, stage: int):
        p = self.p
        return design_ch3(m_d, u_bd=self.common.Kf * self.common.u_limit, v_d_max=p["v_d_max"],
                          a_d_max=p["a_d_max"], box=self._box(p), h_design=p["h_design"], stage=stage,
                          L11=p["L11"], L12=p["L12"])

    def _use(self, g, rep) -> None:
        self.gains = g
        self.reports.append(rep)
        self._k1, self._L11, self._L12 = g.k1, g.L11, g.L12
        self._k21, self._k22, self._L21, self._L22 = g.k21, g.k22, g.L21, g.L22

    def reset(self) -> None:
        p = self.p
        self.reports = []
        self._use(*self._gains(p["m_u"], 1))
        self.stage = 1
        self.m_star = None
        self.t_switch = None
        self.dl = p["dl_0"]
        self._m_mid = 0.5 * (p["m_l"] + p["m_u"])
        self._t = 0.0   # time since initialization, for t_switch (laws are not given t)
        #: (m* input, clipped m*, gains, report) of a switch the current sample would make (see output)
        self._switch_to = None

    def _clip_mass(self, m_star: float) -> float:
        p = self.p
        return p["m_l"] if m_star < p["m_l"] else p["m_u"] if m_star > p["m_u"] else m_star

    def state_restored(self) -> None:
        """After a state was written (fmus.common.state): the gains of its stage."""
        if self.stage == 2:
            m, lo, hi = self.m_star, self.p["m_l"], self.p["m_u"]
            if m is None or not lo <= m <= hi:
                raise StateError("m_star", f"{m!r} at stage 2: allowed the batch estimate m* the gains were "
                                 f"designed with, within [m_l, m_u] = [{lo:g}, {hi:g}] kg")
            self.reports = self.reports[:1]
            self._use(*self._gains((1.0 + self.p["mu"]) * self.m_star, 2))

    def switch(self, m_star: float, t: float | None = None) -> None:
        """Stage 2 with the batch estimate m* (clipped to [m_l, m_u]); gains for (1 + mu) m*."""
        m = self._clip_mass(m_star)
        self._commit_switch(m, *self._gains((1.0 + self.p["mu"]) * m, 2), t)

    def _commit_switch(self, m: float, g, rep, t: float | None) -> None:
        self.m_star = m
        self._use(g, rep)
        self.stage = 2
        self.t_switch = t

    def output(self, io, h_prev: float | None) -> float:
        p = self.p
        if self.stage == 1 and io.m_star_valid >= 0.5:
            # this sample switches: its command already uses stage 2 (the switch itself is the advance's);
            # the design for this m* is kept, as a get repeated at one instant asks for it again
            pending = self._switch_to
            if pending is None or pending[0] != io.m_star:
                m = self._clip_mass(io.m_star)
                pending = self._switch_to = (io.m_star, m, *self._gains((1.0 + p["mu"]) * m, 2))
            _, m_c, g = pending[:3]
            k1, L11, L12, k21, k22, L21, L22 = g.k1, g.L11, g.L12, g.k21, g.k22, g.L21, g.L22
            stage = 2
        else:
            pending = None
            if self.stage == 1:
                m = io.m_hat
                m_c = self._m_mid if m <= 0.0 else p["m_l"] if m < p["m_l"] else p["m_u"] if m > p["m_u"] else m
            else:
                m_c = self.m_star
            k1, L11, L12 = self._k1, self._L11, self._L12
            k21, k22, L21, L22 = self._k21, self._k22, self._L21, self._L22
            stage = self.stage
        z1 = io.x_meas - io.x_d
        s1, ds1 = sigma1(z1, k1, L11, L12)
        a1 = io.v_d - s1
        x2 = io.v_meas
        z2 = x2 - a1
        dl = self.dl
        # the estimator projects already; clipping again keeps u_abd a valid bound if it is not wired
        B, Fsc, d0 = io.B_hat, io.Fsc_hat, io.d0_hat
        B = p["B_min"] if B < p["B_min"] else p["B_max"] if B > p["B_max"] else B
        Fsc = p["Fsc_min"] if Fsc < p["Fsc_min"] else p["Fsc_max"] if Fsc > p["Fsc_max"] else Fsc
        d0 = p["d0_min"] if d0 < p["d0_min"] else p["d0_max"] if d0 > p["d0_max"] else d0
        u_F = (B * a1 + Fsc * smooth_sign(x2) - d0 - dl + m_c * (io.a_d + ds1 * s1)
               - sigma2(z2, k21, k22, L21, L22, p["bounded_sigma2"]))
        io.z1, io.z2 = z1, z2
        io.theta_hat_1, io.theta_hat_2, io.theta_hat_3, io.theta_hat_4 = B, Fsc, d0, dl
        io.m_used, io.stage = m_c, float(stage)
        self._pend = (z2, pending)
        return u_F / self.common.Kf

    def advance(self, io, h: float) -> None:
        p = self.p
        z2, pending = self._pend
        if pending is not None:
            self._commit_switch(*pending[1:], self._t)
            self._switch_to = None
        x = self.dl + h * p["gamma_dl"] * z2
        self.dl = p["dl_min"] if x < p["dl_min"] else p["dl_max"] if x > p["dl_max"] else x
        self._t += h

    def warnings(self, h: float) -> list[str]:
        out = []
        for rep in self.reports:
            for c in rep.failed():
                out.append(f"{self.NAME} {rep.law}: GUUB constraint {c.id} {c.text} not met "
                           f"(lhs {c.lhs:.6g}, rhs {c.rhs:.6g})")
        return out
