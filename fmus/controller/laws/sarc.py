"""SARC with known mass (spec §3.1, (2.3)–(2.12)); Ch. 2 SARC parameter set of §3.4.

Per sample: z1 = x1m - x1d; alpha1 = x2d - sigma1(z1); z2 = x2m - alpha1; bounded regressor
phi_b = [-alpha1, -S_f(x2m), 1];
u_n = -phi_b' theta_hat + a_d + sigma1'(z1) sigma1(z1) - sigma2(z2);  u_c = m u_n / K_f;
theta_hat <- clip(theta_hat + T Gamma phi_b z2) (forward Euler, used from the next sample, §0.4).

Diagnostics: z1, z2, theta_hat_1..3 = [B_m, F_scm, d_0m] used in this sample's command.
"""
from fmus.controller.laws._ch2 import DESIGN_PARAMS, Ch2Law, box_params, sigma_params


class Sarc(Ch2Law):
    NAME = "sarc"
    DESCRIPTION = "saturated adaptive robust control, known mass (spec §3.1)"
    PARAMS = (sigma_params(L11=50e-6, L12=70e-6, k1=500.0, L21=0.015, k21=1100.0, k22=1300.0)
              + box_params((200.0, 200.0, 3e4)) + DESIGN_PARAMS)

    def output(self, io, h_prev: float | None) -> float:
        u_n, _ = self._sarc_output(io, full_regressor=False)  # bounded regressor phi_b
        return self.scale * u_n

    def advance(self, io, h: float) -> None:
        self._sarc_advance(h)
