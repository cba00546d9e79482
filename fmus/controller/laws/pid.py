"""PID baseline (spec §3.5): u_c = -(m/Kf)(Kp z1 + Ki int z1 + Kd (x2m - x2d)).

Default gains place the closed-loop poles at -500, -600 and -50 rad/s (the SARC linear-region poles
plus an integrator pole). No feedforward and, by default, no anti-windup: the windup under the 6 V
strike is the behaviour the thesis reports.
"""
from fmus.common.contract import Param
from fmus.common.state import Real
from fmus.controller.laws.law import Z1, Z2, Law


class Pid(Law):
    NAME = "pid"
    DESCRIPTION = "PID baseline with optional anti-windup (spec §3.5)"
    PARAMS = (
        Param("Kp", 3.55e5, "1/s2", "proportional gain on the normalized input Kf u / m", min=0.0, max=1e12),
        Param("Ki", 1.5e7, "1/s3", "integral gain on the normalized input", min=0.0, max=1e15),
        Param("Kd", 1150.0, "1/s", "derivative gain on the normalized input", min=0.0, max=1e9),
        Param("anti_windup", False, "", "stop integrating while the output is saturated outward"),
    )
    OUTPUTS = (Z1, Z2)
    STATE = {"integral": Real()}

    def reset(self) -> None:
        self.integral = 0.0

    def output(self, io, h_prev: float | None) -> float:
        p, c = self.p, self.common
        z1 = io.x_meas - io.x_d
        scale = c.m / c.Kf
        u = -scale * (p["Kp"] * z1 + p["Ki"] * self.integral + p["Kd"] * (io.v_meas - io.v_d))
        io.z1 = z1
        io.z2 = io.v_meas - io.v_d
        self._pend = (z1, u)
        return u

    def advance(self, io, h: float) -> None:
        z1, u = self._pend
        if self.p["anti_windup"] and abs(u) >= self.common.u_limit and u * z1 < 0.0:
            return  # saturated and integrating would push further out
        self.integral += h * z1
