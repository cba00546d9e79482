"""Friction building blocks: the smooth sign S_f (spec §1.2) and the LuGre Stribeck function (§1.6)."""
import math

#: slope of S_f at zero, 1/(m/s); S_f(v) = (2/pi) atan(SF_GAIN v)  (spec §1.2, PROPOSED)
SF_GAIN = 900.0
#: 2/pi, the scale of S_f
SF_K = 2.0 / math.pi
_SF_D = 2.0 * SF_GAIN / math.pi


def smooth_sign(v: float) -> float:
    """S_f(v): continuous, non-decreasing approximation of sgn(v), |S_f| < 1."""
    return SF_K * math.atan(SF_GAIN * v)


def smooth_sign_derivative(v: float) -> float:
    """dS_f/dv, bounded by 1800/pi = 572.96 s/m."""
    w = SF_GAIN * v
    return _SF_D / (1.0 + w * w)


def stribeck_g(v: float, alpha0: float, alpha1: float, v_s: float) -> float:
    """LuGre g(v) = alpha0 + alpha1 exp(-(v/v_s)^2) [m] (5.7)."""
    r = v / v_s
    return alpha0 + alpha1 * math.exp(-r * r)
