"""Direct ARC (spec §3.1 (2.7), §3.7 structure): the unsaturated-regressor baseline of the SARC family.

Same sigma1/alpha1/z1/z2/sigma2 and Ch. 2 SARC gains as SARC, but with the full regressor of (2.7),
phi = [-x2m, -S_f(x2m), 1] (measured velocity, unbounded), in the compensation and in the projection
adaptation tau = phi z2. ``regressor = "bounded"`` uses alpha1 instead of x2m (the §3.7 choice).

``adapt_b`` (§3.7, certainty equivalence in b = K_f/m): u_c = u_n / b_hat, b_hat adapted with the extra
regressor u (tau_4 = u z2; DERIVED in §3.7) within [b_min, b_max]; u is the command after the software
limit (the input that actually acts). Without it (default) u_c = (m/K_f) u_n with the controller's m, K_f.
Parameter defaults = §3.4 SARC set = §3.7 DARC set (Gamma = diag(200, 200, 3e4[, 200]), §1.5 box and
initial values). Diagnostics: theta_hat_1..3 = [B_m, F_scm, d_0m], theta_hat_4 = b_hat (adapt_b) or K_f/m.
"""
from collections.abc import Mapping
from typing import Any

from fmus.common.contract import Param, bounded
from fmus.common.state import Real
from fmus.controller.laws.law import THETA_HAT
from fmus.controller.laws._ch2 import DESIGN_PARAMS, Ch2Law, box_params, sigma_params


class Darc(Ch2Law):
    NAME = "darc"
    DESCRIPTION = "direct adaptive robust control with the full (unbounded) regressor (spec (2.7), §3.7)"
    PARAMS = (sigma_params(L11=50e-6, L12=70e-6, k1=500.0, L21=0.015, k21=1100.0, k22=1300.0)
              + box_params((200.0, 200.0, 3e4)) + DESIGN_PARAMS + (
        Param("regressor", "full", description="velocity in the regressor: measured x2m (full, (2.7)) or "
              "alpha1 (bounded, §3.7)", choices=("full", "bounded")),
        Param("adapt_b", False, "", "adapt the input gain b = K_f/m (certainty equivalence, §3.7)"),
        *bounded(("b_min", "b_max", "b_0"), (1.0, 10.0, 5.5), "m/(s2.V)",
                 ("lower bound of b (keeps 1/b_hat finite)", "upper bound of b", "initial estimate of b"),
                 min=0.0, open_min=True, max=1e6),
        Param("gamma_b", 200.0, "1/(s2.V2)", "adaptation rate of b", min=0.0, max=1e12),
    ))
    OUTPUTS = Ch2Law.OUTPUTS + THETA_HAT[3:]
    STATE = {**Ch2Law.STATE, "b": Real()}

    @classmethod
    def bounds(cls, params: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
        # theta_hat_4 is the projected b_hat when adapted, else the constant K_f/m
        extra = {"theta_hat_4": (params["b_min"], params["b_max"])} if params["adapt_b"] else {}
        return {**super().bounds(params), **extra}

    def reset(self) -> None:
        super().reset()
        self.b = self.p["b_0"]
        self._full = self.p["regressor"] == "full"

    def output(self, io, h_prev: float | None) -> float:
        u_n, z2 = self._sarc_output(io, full_regressor=self._full)
        if self.p["adapt_b"]:
            b = self.b
            u = u_n / b
            io.theta_hat_4 = b
            self._pend_b = (u, z2)
            return u
        io.theta_hat_4 = 1.0 / self.scale
        return self.scale * u_n

    def advance(self, io, h: float) -> None:
        self._sarc_advance(h)
        p = self.p
        if p["adapt_b"]:
            u, z2 = self._pend_b
            lim = self.common.u_limit
            ua = lim if u > lim else -lim if u < -lim else u
            x = self.b + h * p["gamma_b"] * ua * z2
            self.b = p["b_min"] if x < p["b_min"] else p["b_max"] if x > p["b_max"] else x
