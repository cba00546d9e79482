"""The two saturation functions of the SARC family (spec §2.1, §2.2). Scalar pure Python.

``sigma1`` is the first-channel saturation of the virtual control, piecewise quadratic and C¹ (PROPOSED
shape of §2.1): slope k1 up to L11, slope falling linearly to 0 at L12, plateau M1 = k1 (L11 + L12)/2
beyond. ``sigma2`` is the two-slope robust feedback (slope k21 up to L21, k22 beyond), either with the
plateau ±M2 from L22 on (bounded, Fig. 2.2) or without it (unbounded, the hardware variant, default).
"""
from __future__ import annotations


def sigma1_m1(k1: float, L11: float, L12: float) -> float:
    """Plateau M1 of the piecewise-quadratic sigma1; the only value consistent with its shape."""
    return 0.5 * k1 * (L11 + L12)


def sigma1(z1: float, k1: float, L11: float, L12: float) -> tuple[float, float]:
    """(sigma1(z1), dsigma1/dz1) for 0 < L11 < L12, k1 > 0."""
    a = -z1 if z1 < 0.0 else z1
    if a < L11:
        return k1 * z1, k1
    if a < L12:
        w = L12 - L11
        d = a - L11
        val = k1 * a - 0.5 * k1 * d * d / w
        return (val if z1 > 0.0 else -val), k1 * (L12 - a) / w
    m1 = 0.5 * k1 * (L11 + L12)
    return (m1 if z1 > 0.0 else -m1), 0.0


def sigma2_l22(k21: float, k22: float, L21: float, M2: float) -> float:
    """L22 = L21 + (M2 - k21 L21)/k22: where the second slope reaches M2 (§2.2, ERRATUM E4)."""
    return L21 + (M2 - k21 * L21) / k22


def sigma2(z2: float, k21: float, k22: float, L21: float, L22: float, bounded: bool) -> float:
    """Two-slope sigma2(z2). ``bounded``: constant ±(k21 L21 + k22 (L22 - L21)) = ±M2 beyond L22.

    The unbounded variant ignores ``L22`` (it is then only an analysis constant of the GUUB checks).
    """
    a = -z2 if z2 < 0.0 else z2
    if a < L21:
        return k21 * z2
    if bounded and a > L22:
        a = L22
    val = k21 * L21 + k22 * (a - L21)
    return val if z2 > 0.0 else -val
