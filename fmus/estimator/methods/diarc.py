"""Integrated direct/indirect adaptation (spec §4.3): RLS for the physical parameters plus a directly
adapted constant d_l that restores the integral action the indirect scheme lacks.

(3.28): d(d_l_hat)/dt = Proj(gamma_dl z2), realised as d_l_hat <- clip(d_l_hat + h gamma_dl z2,
[d_l_min, d_l_max]) (forward Euler, clipping projection of §2.3). ``z2`` is the controller's second error
variable; the RLS part is :class:`~fmus.estimator.methods.rls.Rls` unchanged.
"""
from __future__ import annotations

from collections.abc import Sequence

from fmus.common.state import Real

from fmus.estimator.methods.rls import Rls


class DirectConstant:
    """The directly adapted constant of (3.28)."""

    STATE = {"value": Real()}

    def __init__(self, gamma: float, lo: float, hi: float, d0: float = 0.0):
        if not lo <= d0 <= hi:
            raise ValueError(f"d_l(0) = {d0!r} is outside [{lo}, {hi}]")
        if not gamma >= 0.0:
            raise ValueError(f"gamma_dl = {gamma!r}: must be >= 0")
        self.gamma, self.lo, self.hi, self.value = gamma, lo, hi, float(d0)

    def update(self, z2: float, h: float) -> float:
        v = self.value + h * self.gamma * z2
        self.value = self.lo if v < self.lo else self.hi if v > self.hi else v
        return self.value


class Diarc:
    """RLS (indirect part) and d_l (direct part), updated together once per sample."""

    def __init__(self, theta0: Sequence[float], p0: Sequence[float], lo: Sequence[float], hi: Sequence[float],
                 gamma_dl: float, dl_lo: float, dl_hi: float, lam: float = 1.0, trace_max: float = 1e12):
        self.rls = Rls(theta0, p0, lo, hi, lam, trace_max)
        self.dl = DirectConstant(gamma_dl, dl_lo, dl_hi)
        self.theta = self.rls.theta
        self.P = self.rls.P

    @property
    def eps(self) -> float:
        return self.rls.eps

    def trace(self) -> float:
        return self.rls.trace()

    def update(self, phi: Sequence[float], y: float, active: Sequence[int], z2: float, h: float) -> float:
        self.dl.update(z2, h)
        return self.rls.update(phi, y, active)
