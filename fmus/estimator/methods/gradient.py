"""Gradient-type adaptation (spec §4.1, (4.4)): d(theta_hat)/dt = Gamma tau, with projection.

Forward Euler at step h with componentwise clipping (§0.4 item 5, §2.3), diagonal Gamma. Two driving
signals:

* :meth:`Gradient.update_direct` — the direct law tau = phi z of the ARC designs (§4.1, DARC of §3.7):
  ``z`` is the controller's error variable z2 and ``phi`` the regressor of its error dynamics. Estimates
  generally do not converge (the thesis' point): z2 is small and noise-dominated.
* :meth:`Gradient.update_prediction` — tau = phi eps / (1 + h phi^T Gamma phi) on a linear regression
  y = phi^T theta (the same filtered regression the RLS uses), eps the prediction error. The
  normalization (PROPOSED) keeps the Euler step stable for any Gamma, since the effective step
  h phi^T Gamma phi / (1 + h phi^T Gamma phi) is below 1. Gating by an active set as for the RLS.
"""
from __future__ import annotations

from collections.abc import Sequence

from fmus.common.state import Real, Vector


class Gradient:
    STATE = {"theta": Vector(), "eps": Real()}

    def __init__(self, theta0: Sequence[float], gamma: Sequence[float], lo: Sequence[float],
                 hi: Sequence[float]):
        n = len(theta0)
        if not (len(gamma) == len(lo) == len(hi) == n):
            raise ValueError("theta0, gamma, lo, hi must have the same length")
        for i in range(n):
            if not lo[i] <= theta0[i] <= hi[i]:
                raise ValueError(f"theta0[{i}] = {theta0[i]!r} is outside its box [{lo[i]}, {hi[i]}]")
            if not gamma[i] >= 0.0:
                raise ValueError(f"gamma[{i}] = {gamma[i]!r}: adaptation rate must be >= 0")
        self.n = n
        self.theta = [float(v) for v in theta0]
        self.gamma = [float(v) for v in gamma]
        self.lo, self.hi = [float(v) for v in lo], [float(v) for v in hi]
        self.eps = 0.0

    def update_direct(self, phi: Sequence[float], z: float, h: float) -> None:
        th, g, lo, hi = self.theta, self.gamma, self.lo, self.hi
        for i in range(self.n):
            v = th[i] + h * g[i] * phi[i] * z
            th[i] = lo[i] if v < lo[i] else hi[i] if v > hi[i] else v

    def update_prediction(self, phi: Sequence[float], y: float, active: Sequence[int], h: float) -> float:
        th, g, lo, hi = self.theta, self.gamma, self.lo, self.hi
        e = y
        for i in range(self.n):
            e -= phi[i] * th[i]
        self.eps = e
        if not active:
            return e
        norm = 1.0
        for i in active:
            norm += h * g[i] * phi[i] * phi[i]
        s = h * e / norm
        for i in active:
            v = th[i] + s * g[i] * phi[i]
            th[i] = lo[i] if v < lo[i] else hi[i] if v > hi[i] else v
        return e
