"""Reference trajectories (spec §5) and the trajectory block that publishes x_d, v_d, a_d.

* ``p2p``: repeated back-and-forth point-to-point moves with a sine-squared acceleration profile (§5.1,
  §5.2 with the reduced limits), dwell at both ends;
* ``step``: the step reference of §5.3 (x_d jumps to the set point, v_d is a short velocity pulse,
  a_d = 0: x_d and v_d are deliberately inconsistent, as in the thesis);
* ``steplike``: the bang–coast–bang transfer of §5.4 with online replanning when the batch mass estimate
  m* arrives (inputs ``m_star``, ``m_star_valid``; see :class:`BangCoastBang` and :class:`Trajectory`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fmus.common.contract import Block, Param, ParameterError, Port
from fmus.common.state import Bool, Nested, Real
from fmus.trajectory.steplike import BangCoastBang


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
        # per-sample constants, computed once: each is the expression the sample formulas need, so the
        # numbers are those of evaluating it at every sample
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
    """Publishes the desired position, velocity and acceleration.

    The ``m_star``/``m_star_valid`` inputs are used by the ``steplike`` profile only. The outputs never
    depend on the inputs at the same instant: ``step(t_k, h)`` reads them at t_k and a replanning takes
    effect from t_k+1 (the plan is restarted from the desired state at t_k, so x_d and v_d stay
    continuous) — hence ``FEEDTHROUGH = False`` although the block has inputs.
    """

    PARAMS = (
        Param("profile", "p2p", description="trajectory kind", choices=("p2p", "step", "steplike")),
        Param("distance", 0.4, "m", "P2P travel D", min=0.0, open_min=True, max=100.0),
        Param("v_max", 1.0, "m/s", "P2P peak velocity V", min=0.0, open_min=True, max=100.0),
        Param("a_max", 12.0, "m/s2", "P2P peak acceleration A", min=0.0, open_min=True, max=1e5),
        Param("dwell", 1.5, "s", "P2P dwell time at each end", min=0.0, max=1e4),
        Param("start_time", 0.0, "s", "time the motion starts", min=0.0, max=1e6),
        Param("x_start", 0.0, "m", "start position", min=-100.0, max=100.0),
        Param("step_position", 0.1, "m", "step reference: set point (relative to x_start)", min=-100.0, max=100.0),
        Param("step_velocity", 1.36, "m/s", "step reference: velocity pulse height", min=-100.0, max=100.0),
        Param("step_duration", 0.076, "s", "step reference: velocity pulse length", min=0.0, max=100.0),
        Param("steplike_distance", 0.4, "m", "step-like transfer length D (relative to x_start)", min=0.0,
              open_min=True, max=100.0),
        Param("steplike_velocity", 1.36, "m/s", "step-like cruise speed V", min=0.0, open_min=True, max=100.0),
        Param("u_bd", 277.9, "N", "step-like: force authority (K_f times the voltage limit)", min=0.0,
              open_min=True, max=1e7),
        Param("kappa", 1.0, "", "step-like: fraction of the authority used, A = kappa u_bd / m_d", min=0.0,
              open_min=True, max=1.0),
        Param("m_u", 12.4, "kg", "step-like: design mass before identification (upper mass bound)", min=0.0,
              open_min=True, max=1e4),
        Param("replan", True, "", "step-like: replan when m_star_valid rises"),
    )
    INPUTS = (
        Port("m_star", "kg", "batch mass estimate (steplike replanning)"),
        Port("m_star_valid", "", "1 once m_star is valid (steplike replanning)"),
    )
    OUTPUTS = (
        Port("x_d", "m", "desired position"),
        Port("v_d", "m/s", "desired velocity"),
        Port("a_d", "m/s2", "desired acceleration"),
    )
    FEEDTHROUGH = False
    #: the steplike plan (none for the other profiles, whose outputs are functions of time), the last
    #: m_star_valid seen and the replanning time
    STATE = {"_plan": Nested(optional=True), "_valid_prev": Bool(), "replanned_at": Real(optional=True)}

    def validate(self, p: dict) -> None:
        if p["profile"] == "step" and p["step_duration"] <= 0.0:
            raise ParameterError("step_duration", p["step_duration"], "> 0 s for the step profile")

    def initialize(self, t0: float) -> None:
        c = self.cfg
        self._move = SineSquaredMove(c.distance, c.v_max, c.a_max)
        self._period = 2.0 * (self._move.Tm + c.dwell)
        self._half = self._move.Tm + c.dwell
        self._plan = None
        self._valid_prev = False
        #: time of the replanning (None: not replanned)
        self.replanned_at = None
        if c.profile == "steplike":
            self._plan = BangCoastBang(c.start_time, 0.0, 0.0, c.steplike_distance, c.steplike_velocity,
                                       c.kappa * c.u_bd / c.m_u)
        self._publish(t0)

    def step(self, t: float, h: float) -> None:
        # the caller passes t = t0 + n h; the new time is formed once, from that
        if self.cfg.profile == "steplike":
            self._maybe_replan(t)
        self._publish(t + h)

    def _maybe_replan(self, t: float) -> None:
        """§5.4: on the rising edge of m_star_valid, restart the plan from the desired state at t."""
        c = self.cfg
        valid = self.m_star_valid > 0.5
        rising = valid and not self._valid_prev
        self._valid_prev = valid
        if not (rising and c.replan and self.replanned_at is None):
            return
        m = self.m_star
        # clipped at the upper bound (range (c)): nothing to gain, keep the conservative plan
        if not (0.0 < m < c.m_u * (1.0 - 1e-9)):
            return
        if self._plan.decelerating(t) or self._plan.finished(t):
            return
        x, v, _ = self._plan.at(t)
        self._plan = BangCoastBang(t, x, v, c.steplike_distance, c.steplike_velocity, c.kappa * c.u_bd / m)
        self.replanned_at = t

    def _publish(self, t: float) -> None:
        c = self.cfg
        tau = t - c.start_time
        if c.profile == "steplike":
            x, v, a = self._plan.at(t)
            self.x_d, self.v_d, self.a_d = c.x_start + x, v, a
            return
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
        if c.profile == "steplike":  # before replanning; a replanning raises A to kappa u_bd / m*
            return c.steplike_velocity, c.kappa * c.u_bd / c.m_u
        mv = SineSquaredMove(c.distance, c.v_max, c.a_max)
        return mv.V_eff, c.a_max
