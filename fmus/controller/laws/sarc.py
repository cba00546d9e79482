"""SARC with known mass (spec §3.1, (2.3)–(2.12)); Ch. 2 SARC parameter set of §3.4.

Per sample: z1 = x1m - x1d; alpha1 = x2d - sigma1(z1); z2 = x2m - alpha1; bounded regressor
phi_b = [-alpha1, -S_f(x2m), 1];
u_n = -phi_b' theta_hat + a_d + sigma1'(z1) sigma1(z1) - sigma2(z2);  u_c = m u_n / K_f;
theta_hat <- clip(theta_hat + T Gamma phi_b z2) (forward Euler, used from the next sample, §0.4).

Diagnostics: z1, z2, theta_hat_1..3 = [B_m, F_scm, d_0m] used in this sample's command.
"""
from fmus.common.friction import smooth_sign
from fmus.common.saturation import sigma1, sigma2
from fmus.controller.laws._ch2 import DESIGN_PARAMS, Ch2Law, box_params, sigma_params


class Sarc(Ch2Law):
    NAME = "sarc"
    DESCRIPTION = "saturated adaptive robust control, known mass (spec §3.1)"
    PARAMS = (sigma_params(L11=50e-6, L12=70e-6, k1=500.0, L21=0.015, k21=1100.0, k22=1300.0)
              + box_params((200.0, 200.0, 3e4)) + DESIGN_PARAMS)

    def update(self, io, h: float) -> float:
        p = self.p
        z1 = io.x_meas - io.x_d
        s1, ds1 = sigma1(z1, p["k1"], p["L11"], p["L12"])
        a1 = io.v_d - s1
        x2 = io.v_meas
        z2 = x2 - a1
        sf = smooth_sign(x2)
        th1, th2, th3 = self.th1, self.th2, self.th3
        u_n = (th1 * a1 + th2 * sf - th3 + io.a_d + ds1 * s1
               - sigma2(z2, p["k21"], p["k22"], p["L21"], self.L22, p["bounded_sigma2"]))
        io.z1, io.z2 = z1, z2
        io.theta_hat_1, io.theta_hat_2, io.theta_hat_3 = th1, th2, th3
        # tau = phi_b z2, clipped to the box (2.8)/(2.9)
        x = th1 - h * p["gamma_B"] * a1 * z2
        self.th1 = p["B_min"] if x < p["B_min"] else p["B_max"] if x > p["B_max"] else x
        x = th2 - h * p["gamma_Fsc"] * sf * z2
        self.th2 = p["Fsc_min"] if x < p["Fsc_min"] else p["Fsc_max"] if x > p["Fsc_max"] else x
        x = th3 + h * p["gamma_d0"] * z2
        self.th3 = p["d0_min"] if x < p["d0_min"] else p["d0_max"] if x > p["d0_max"] else x
        return self.scale * u_n
