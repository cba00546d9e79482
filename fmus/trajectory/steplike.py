"""Bang–coast–bang transfer of spec §5.4 (one direction, piecewise-constant acceleration).

From the state (x0, v0) at time t0, accelerate at +A up to V' = min(V, sqrt(A (D - x0) + v0^2/2)), cruise,
decelerate at -A to stop exactly at D. (Distance check: (V'^2 - v0^2)/(2A) + V'^2/(2A) = D - x0 when the
cruise is empty.) If the start velocity already exceeds what can be braked at A within D - x0, the
deceleration is raised just enough to stop at D (does not happen for the §5.4 replanning, where A only
grows). Acceleration is discontinuous (ERRATUM E8); x and v are continuous.
"""
from __future__ import annotations

import math

from fmus.common.state import Real


class BangCoastBang:
    #: all of the plan (a replanned one starts from the state at the replanning); the deceleration is
    #: inf when the start velocity cannot be braked within the distance
    STATE = {**{n: Real() for n in ("t0", "x0", "v0", "D", "A", "Vp", "T1", "T2", "T3", "x1", "x2")},
             "Ad": Real(finite=False)}

    def __init__(self, t0: float, x0: float, v0: float, D: float, V: float, A: float):
        if not (A > 0.0 and V > 0.0):
            raise ValueError(f"A = {A!r} m/s2 and V = {V!r} m/s must be > 0")
        if v0 < 0.0:
            raise ValueError(f"v0 = {v0!r} m/s: the transfer is one-directional (v0 >= 0)")
        rest = D - x0
        self.t0, self.x0, self.v0, self.D, self.A = t0, x0, v0, D, A
        if rest <= 0.0:
            self.Vp, self.Ad, self.T1, self.T2, self.T3 = v0, A, 0.0, 0.0, 0.0
            self.x1 = self.x2 = x0  # never read (no motion): present so that every plan has one state
            return
        vp = min(V, math.sqrt(A * rest + 0.5 * v0 * v0))
        if vp < v0:  # cannot accelerate: brake from v0 (at a raised rate if A is not enough)
            vp = v0
        d_acc = (vp * vp - v0 * v0) / (2.0 * A)
        ad = A
        d_dec = vp * vp / (2.0 * ad)
        if d_acc + d_dec > rest:
            ad = vp * vp / (2.0 * (rest - d_acc)) if rest > d_acc else math.inf
            d_dec = rest - d_acc
        self.Vp, self.Ad = vp, ad
        self.T1 = (vp - v0) / A
        self.T2 = (rest - d_acc - d_dec) / vp if vp > 0.0 else 0.0
        self.T3 = vp / ad if vp > 0.0 else 0.0
        self.x1 = x0 + d_acc
        self.x2 = self.x1 + vp * self.T2

    def at(self, t: float) -> tuple[float, float, float]:
        """(x, v, a) at time t (before t0: the start state; after the stop: at rest at D)."""
        tau = t - self.t0
        if tau <= 0.0:
            return self.x0, self.v0, 0.0
        if self.T1 + self.T2 + self.T3 == 0.0:
            return self.x0, self.v0, 0.0
        A = self.A
        if tau < self.T1:
            return self.x0 + self.v0 * tau + 0.5 * A * tau * tau, self.v0 + A * tau, A
        tau -= self.T1
        if tau < self.T2:
            return self.x1 + self.Vp * tau, self.Vp, 0.0
        tau -= self.T2
        if tau < self.T3:
            ad = self.Ad
            return self.x2 + self.Vp * tau - 0.5 * ad * tau * tau, self.Vp - ad * tau, -ad
        return self.D, 0.0, 0.0

    @property
    def t_decel(self) -> float:
        return self.t0 + self.T1 + self.T2

    @property
    def t_end(self) -> float:
        return self.t0 + self.T1 + self.T2 + self.T3

    def decelerating(self, t: float) -> bool:
        return self.t_decel <= t < self.t_end

    def finished(self, t: float) -> bool:
        return t >= self.t_end
