"""SDCARC — saturated desired-compensation ARC (spec §3.3, (2.32)–(2.45)); Ch. 2 SDCARC set of §3.4.

Same sigma1, alpha1, z1, z2 and sigma2 as SARC, but the regressor uses the desired trajectory,
phi_d = [-x2d, -S_f(x2d), 1], in the compensation u_n = -phi_d' theta_hat + a_d + sigma1' sigma1 - sigma2(z2)
and in the adaptation, which is the position-only digital form (2.45) (E15: dot z1):
theta_j <- clip(theta_j + gamma_j (I1 + I2 - I3)) over [t_{i-1}, t_i] with the trapezoidal rule
(PROPOSED): I1 = T/2 [phi_dj sigma1]_{i-1,i}, I2 = [phi_dj z1]_i - [phi_dj z1]_{i-1},
I3 = T/2 [dphi_dj z1]_{i-1,i}, dphi_d = [-a_d, -S_f'(x2d) a_d, 0]. The increment is formed at t_i from
the samples i-1 and i and is used in u_n at t_i already (spec §3.3); at the first sample there is none.
"""
from fmus.common.friction import smooth_sign, smooth_sign_derivative
from fmus.common.saturation import sigma1, sigma2
from fmus.common.state import Bool, Real
from fmus.controller.laws._ch2 import DESIGN_PARAMS, Ch2Law, box_params, sigma_params


class Sdcarc(Ch2Law):
    NAME = "sdcarc"
    DESCRIPTION = "saturated desired-compensation ARC with position-only adaptation (spec §3.3)"
    PARAMS = (sigma_params(L11=25e-6, L12=30e-6, k1=750.0, L21=0.0094, k21=1350.0, k22=1550.0)
              + box_params((500.0, 500.0, 6e4)) + DESIGN_PARAMS)
    #: the estimates and the previous sample the trapezoidal increments use
    STATE = {**Ch2Law.STATE, "_have_prev": Bool(),
             **{n: Real() for n in ("_p1", "_p2", "_dp1", "_dp2", "_z1", "_s1")}}

    def reset(self) -> None:
        super().reset()
        p = self.p
        # the constants output() reads, in one tuple (one attribute load instead of ~20 dict lookups)
        self._c = (p["k1"], p["L11"], p["L12"], p["gamma_B"], p["B_min"], p["B_max"], p["gamma_Fsc"],
                   p["Fsc_min"], p["Fsc_max"], p["gamma_d0"], p["d0_min"], p["d0_max"], p["k21"], p["k22"],
                   p["L21"], p["bounded_sigma2"])
        self._have_prev = False
        # previous sample: phi_d1, phi_d2 (phi_d3 = 1), dphi_d1, dphi_d2 (dphi_d3 = 0), z1, sigma1
        self._p1 = self._p2 = self._dp1 = self._dp2 = self._z1 = self._s1 = 0.0

    def output(self, io, h_prev: float | None) -> float:
        k1, L11, L12, g_B, B_min, B_max, g_F, F_min, F_max, g_d, d_min, d_max, k21, k22, L21, bounded = self._c
        z1 = io.x_meas - io.x_d
        s1, ds1 = sigma1(z1, k1, L11, L12)
        vd, ad = io.v_d, io.a_d
        a1 = vd - s1
        z2 = io.v_meas - a1
        sfd = smooth_sign(vd)
        p1, p2 = -vd, -sfd
        dp1, dp2 = -ad, -smooth_sign_derivative(vd) * ad
        th1, th2, th3 = self.th1, self.th2, self.th3
        if self._have_prev:
            # the trapezoid over the interval [t_i-1, t_i] that ended at this sample
            hh = 0.5 * h_prev
            q1, q2, z1o, s1o = self._p1, self._p2, self._z1, self._s1
            inc1 = hh * (p1 * s1 + q1 * s1o) + (p1 * z1 - q1 * z1o) - hh * (dp1 * z1 + self._dp1 * z1o)
            inc2 = hh * (p2 * s1 + q2 * s1o) + (p2 * z1 - q2 * z1o) - hh * (dp2 * z1 + self._dp2 * z1o)
            inc3 = hh * (s1 + s1o) + (z1 - z1o)
            x = th1 + g_B * inc1
            th1 = B_min if x < B_min else B_max if x > B_max else x
            x = th2 + g_F * inc2
            th2 = F_min if x < F_min else F_max if x > F_max else x
            x = th3 + g_d * inc3
            th3 = d_min if x < d_min else d_max if x > d_max else x
        self._pend = (th1, th2, th3, p1, p2, dp1, dp2, z1, s1)
        u_n = (th1 * vd + th2 * sfd - th3 + ad + ds1 * s1
               - sigma2(z2, k21, k22, L21, self.L22, bounded))
        io.z1, io.z2 = z1, z2
        io.theta_hat_1, io.theta_hat_2, io.theta_hat_3 = th1, th2, th3
        return self.scale * u_n

    def advance(self, io, h: float) -> None:
        # the estimate formed at t_i (used in this sample's command already) and the sample, for the next
        (self.th1, self.th2, self.th3, self._p1, self._p2, self._dp1, self._dp2, self._z1,
         self._s1) = self._pend
        self._have_prev = True
