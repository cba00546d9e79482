"""Reference trajectories (spec §5) and the trajectory block that publishes x_d, v_d, a_d.

* ``p2p``: repeated back-and-forth point-to-point moves with a sine-squared acceleration profile (§5.1,
  §5.2 with the reduced limits), dwell at both ends;
* ``step``: the step reference of §5.3 (x_d jumps to the set point, v_d is a short velocity pulse,
  a_d = 0: x_d and v_d are deliberately inconsistent, as in the thesis).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fmus.common.block import Block, Param, ParameterError, Port


@dataclass(frozen=True)
class SineSquaredMove:
    """One move of length ``D`` (sign gives direction) with peak velocity ``V`` and acceleration ``A``."""

    D: float
    V: float
    A: float

    def __post_init__(self):
        D, V, A = abs(self.D), self.V, self.A
        Ta = 2.0 * V / A
        if D < V * Ta:  # no room for cruise: lower the peak velocity
            V = math.sqrt(A * D / 2.0)
            Ta = 2.0 * V / A
        object.__setattr__(self, "V_eff", V)
        object.__setattr__(self, "Ta", Ta)
        object.__setattr__(self, "Tc", (D - V * Ta) / V)
        object.__setattr__(self, "Tm", 2.0 * Ta + (D - V * Ta) / V)
        # per-sample constants, computed once (same expressions as before, so the same numbers)
        object.__setattr__(self, "_w", 2.0 * math.pi / Ta)
        object.__setattr__(self, "_x_cruise0", self._acc_phase(Ta)[0])

    def _acc_phase(self, t: float) -> tuple[float, float, float]:
        A, Ta, w = self.A, self.Ta, self._w
        s = math.sin(math.pi * t / Ta)
        a = A * s * s
        v = A * (t / 2.0 - math.sin(w * t) / (2.0 * w))
        x = A * (t * t / 4.0 + (math.cos(w * t) - 1.0) / (2.0 * w * w))
        return x, v, a

    def at(self, t: float) -> tuple[float, float, float]:
        """(x, v, a) at time ``t`` after the start of the move (clamped outside [0, Tm])."""
        D = abs(self.D)
        sgn = 1.0 if self.D >= 0 else -1.0
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t >= self.Tm:
            return sgn * D, 0.0, 0.0
        if t < self.Ta:
            x, v, a = self._acc_phase(t)
        elif t < self.Ta + self.Tc:
            x, v, a = self._x_cruise0 + self.V_eff * (t - self.Ta), self.V_eff, 0.0
        else:
            xs, vs, as_ = self._acc_phase(self.Tm - t)
            x, v, a = D - xs, vs, -as_
        return sgn * x, sgn * v, sgn * a


class Trajectory(Block):
    """Publishes the desired position, velocity and acceleration."""

    PARAMS = (
        Param("profile", "p2p", description="trajectory kind", choices=("p2p", "step")),
        Param("distance", 0.4, "m", "P2P travel D", min=0.0, open_min=True, max=100.0),
        Param("v_max", 1.0, "m/s", "P2P peak velocity V", min=0.0, open_min=True, max=100.0),
        Param("a_max", 12.0, "m/s2", "P2P peak acceleration A", min=0.0, open_min=True, max=1e5),
        Param("dwell", 1.5, "s", "P2P dwell time at each end", min=0.0, max=1e4),
        Param("start_time", 0.0, "s", "time the motion starts", min=0.0, max=1e6),
        Param("x_start", 0.0, "m", "start position", min=-100.0, max=100.0),
        Param("step_position", 0.1, "m", "step reference: set point (relative to x_start)", min=-100.0, max=100.0),
        Param("step_velocity", 1.36, "m/s", "step reference: velocity pulse height", min=-100.0, max=100.0),
        Param("step_duration", 0.076, "s", "step reference: velocity pulse length", min=0.0, max=100.0),
    )
    OUTPUTS = (
        Port("x_d", "m", "desired position"),
        Port("v_d", "m/s", "desired velocity"),
        Port("a_d", "m/s2", "desired acceleration"),
    )
    FEEDTHROUGH = False

    def validate(self, p: dict) -> None:
        if p["profile"] == "step" and p["step_duration"] <= 0.0:
            raise ParameterError("step_duration", p["step_duration"], "> 0 s for the step profile")

    def initialize(self, t0: float) -> None:
        c = self.cfg
        self._move = SineSquaredMove(c.distance, c.v_max, c.a_max)
        self._period = 2.0 * (self._move.Tm + c.dwell)
        self._half = self._move.Tm + c.dwell
        self._publish(t0)

    def step(self, t: float, h: float) -> None:
        # the caller passes t = t0 + n h; the new time is formed once, from that
        self._publish(t + h)

    def _publish(self, t: float) -> None:
        c = self.cfg
        tau = t - c.start_time
        if c.profile == "step":
            if tau < 0.0:
                x, v = 0.0, 0.0
            else:
                x = c.step_position
                v = c.step_velocity if tau < c.step_duration else 0.0
            self.x_d, self.v_d, self.a_d = c.x_start + x, v, 0.0
            return
        mv = self._move
        if tau <= 0.0:
            x, v, a = 0.0, 0.0, 0.0
        else:
            tau = math.fmod(tau, self._period)
            half = self._half
            if tau < half:
                x, v, a = mv.at(tau)
            else:
                xb, vb, ab = mv.at(tau - half)
                x, v, a = c.distance - xb, -vb, -ab
        self.x_d, self.v_d, self.a_d = c.x_start + x, v, a

    def limits(self) -> tuple[float, float]:
        """(max |v_d|, max |a_d|) of the planned trajectory, for the design checks."""
        c = self.cfg
        if c.profile == "step":
            return abs(c.step_velocity), 0.0
        mv = SineSquaredMove(c.distance, c.v_max, c.a_max)
        return mv.V_eff, c.a_max
