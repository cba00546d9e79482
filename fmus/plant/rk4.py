"""The plant's RK4 inner loops (LinearMotor.step), in plain Python that Cython compiles at build time.

``orchestrate build`` (``fmubuild.build.compile_kernels``) compiles this file in place into a C extension
that every FMU carries; without it (a checkout that was never built) the same source runs interpreted.
Both give the same numbers bit for bit: C double arithmetic in the order written (compiled with
``-ffp-contract=off``, so no fused multiply-add), the same libm ``exp``/``sin``/``atan`` as CPython's
``math``; ``tests/cores/test_kernels.py`` checks it. Every divisor is > 0 by the parameter ranges, so C division
(no zero check) and Python division agree.

Why compiled: the LuGre stage takes 10-22 RK4 sub-steps of four stages per 0.4 ms step, ~20 µs
interpreted and ~2 µs compiled, while the rest of a closed-loop step is a few µs of scalar Python.

The friction and acceleration formulas of the plant live here only: LinearMotor takes the initial
outputs from these functions with zero sub-steps.
"""
import math

try:
    import cython
except ImportError:  # a host Python without Cython runs the source with no-op declarations
    from fmus import cython_shim as cython

if cython.compiled:
    from cython.cimports.libc.math import atan, ceil, exp, sin
else:
    from math import atan, ceil, exp, sin

from fmus.common import friction

# C doubles in the compiled module (a Python global would be looked up and unboxed at every use)
_TWO_PI = cython.declare(cython.double, 2.0 * math.pi)
SF_GAIN = cython.declare(cython.double, friction.SF_GAIN)
SF_K = cython.declare(cython.double, friction.SF_K)


@cython.cfunc
@cython.locals(hs=cython.double, x=cython.double, v=cython.double, z=cython.double, f_in=cython.double,
               m=cython.double, cog=cython.double, lam=cython.double, vs=cython.double,
               al0=cython.double, al1=cython.double, s0=cython.double, s1=cython.double,
               al2=cython.double, hh=cython.double, r=cython.double, rr=cython.double,
               f=cython.double, dz1=cython.double, dz2=cython.double, dz3=cython.double,
               dz4=cython.double, a1=cython.double, a2=cython.double, a3=cython.double,
               a4=cython.double, v2=cython.double, v3=cython.double, v4=cython.double,
               z2=cython.double, z3=cython.double, z4=cython.double, hs6=cython.double,
               vn=cython.double, crossed=cython.bint)
def _lugre_rk4_step(hs, x, v, z, f_in, m, cog, lam, vs, al0, al1, s0, s1, al2) \
        -> tuple[cython.double, cython.double, cython.double, cython.bint]:
    """One RK4 step of length hs of (x, v, z) under LuGre friction, input force f_in held.

    Returns (x, v, z, crossed); crossed: some stage velocity has the opposite sign of v, i.e. the step
    straddles the |v| kink of the bristle dynamics, where RK4 is locally low-order.
    exp(-r^2) is exactly 0.0 for r^2 >= 746, so it is not evaluated there (same numbers, faster sliding).
    """
    hh = 0.5 * hs
    r = v / vs
    rr = r * r
    dz1 = v - abs(v) * z / (al0 + al1 * exp(-rr) if rr < 746.0 else al0)
    f = f_in - (s0 * z + s1 * dz1 + al2 * v)
    if cog:
        f += cog * sin(_TWO_PI * x / lam)
    a1 = f / m
    v2 = v + hh * a1
    z2 = z + hh * dz1
    r = v2 / vs
    rr = r * r
    dz2 = v2 - abs(v2) * z2 / (al0 + al1 * exp(-rr) if rr < 746.0 else al0)
    f = f_in - (s0 * z2 + s1 * dz2 + al2 * v2)
    if cog:
        f += cog * sin(_TWO_PI * (x + hh * v) / lam)
    a2 = f / m
    v3 = v + hh * a2
    z3 = z + hh * dz2
    r = v3 / vs
    rr = r * r
    dz3 = v3 - abs(v3) * z3 / (al0 + al1 * exp(-rr) if rr < 746.0 else al0)
    f = f_in - (s0 * z3 + s1 * dz3 + al2 * v3)
    if cog:
        f += cog * sin(_TWO_PI * (x + hh * v2) / lam)
    a3 = f / m
    v4 = v + hs * a3
    z4 = z + hs * dz3
    r = v4 / vs
    rr = r * r
    dz4 = v4 - abs(v4) * z4 / (al0 + al1 * exp(-rr) if rr < 746.0 else al0)
    f = f_in - (s0 * z4 + s1 * dz4 + al2 * v4)
    if cog:
        f += cog * sin(_TWO_PI * (x + hs * v3) / lam)
    a4 = f / m
    hs6 = hs / 6.0
    vn = v + hs6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    crossed = v * v2 < 0.0 or v * v3 < 0.0 or v * v4 < 0.0 or v * vn < 0.0
    return (x + hs6 * (v + 2.0 * v2 + 2.0 * v3 + v4), vn, z + hs6 * (dz1 + 2.0 * dz2 + 2.0 * dz3 + dz4),
            crossed)


@cython.ccall
@cython.locals(n=cython.int, refine=cython.int, hs=cython.double, x=cython.double, v=cython.double,
               z=cython.double, f_in=cython.double, m=cython.double, cog=cython.double,
               lam=cython.double, vs=cython.double, al0=cython.double, al1=cython.double,
               s0=cython.double, s1=cython.double, al2=cython.double, x1=cython.double,
               v1=cython.double, z1=cython.double, hr=cython.double, r=cython.double,
               rr=cython.double, dz=cython.double, f_fric=cython.double, f=cython.double,
               taken=cython.int, i=cython.int, j=cython.int, crossed=cython.bint)
def rk4_lugre(n, refine, hs, x, v, z, f_in, m, cog, lam, vs, al0, al1, s0, s1, al2) -> tuple:
    """n RK4 sub-steps of length hs under LuGre friction; a sub-step that straddles a velocity reversal
    is replaced by ``refine`` sub-steps of hs/refine.

    Returns (x, v, z, a, F_fric, sub-steps taken), a and F_fric at the final state
    (also the outputs at the initial state, with n = 0).
    """
    taken = 0
    for i in range(n):
        x1, v1, z1, crossed = _lugre_rk4_step(hs, x, v, z, f_in, m, cog, lam, vs, al0, al1, s0, s1, al2)
        if crossed and refine > 1:
            hr = hs / refine
            for j in range(refine):
                x, v, z, crossed = _lugre_rk4_step(hr, x, v, z, f_in, m, cog, lam, vs, al0, al1, s0, s1, al2)
            taken += refine
        else:
            x, v, z = x1, v1, z1
            taken += 1
    r = v / vs
    rr = r * r
    dz = v - abs(v) * z / (al0 + al1 * exp(-rr) if rr < 746.0 else al0)
    f_fric = s0 * z + s1 * dz + al2 * v
    f = f_in - f_fric
    if cog:
        f += cog * sin(_TWO_PI * x / lam)
    return x, v, z, f / m, f_fric, taken


@cython.ccall
@cython.locals(h=cython.double, n_min=cython.int, refine=cython.int, rate_min=cython.double,
               max_sub=cython.int, x=cython.double, v=cython.double, z=cython.double, f_in=cython.double,
               m=cython.double, cog=cython.double, lam=cython.double, vs=cython.double, al0=cython.double,
               al1=cython.double, s0=cython.double, s1=cython.double, al2=cython.double, r=cython.double,
               rate=cython.double, need=cython.double, n=cython.int)
def lugre_step(h, n_min, refine, rate_min, max_sub, x, v, z, f_in, m, cog, lam, vs, al0, al1, s0, s1, al2) \
        -> tuple:
    """One communication step of LinearMotor under LuGre friction: at least ``n_min`` sub-steps, more
    while h times the local rate (bristle rate |v|/g(v), at least ``rate_min``) exceeds 0.25.

    Returns rk4_lugre's (x, v, z, a, F_fric, sub-steps taken); when more than ``max_sub`` sub-steps would
    be needed, (needed, 0, 0, 0, 0, 0) with nothing integrated, for the caller to refuse the step.
    """
    r = v / vs
    rate = abs(v) / (al0 + al1 * exp(-r * r))
    if not rate > rate_min:
        rate = rate_min
    need = ceil(h * rate / 0.25)
    n = n_min
    if need > n:
        if need > max_sub:
            return need, 0.0, 0.0, 0.0, 0.0, 0
        n = int(need)
    return rk4_lugre(n, refine, h / n, x, v, z, f_in, m, cog, lam, vs, al0, al1, s0, s1, al2)


@cython.ccall
@cython.locals(n=cython.int, hs=cython.double, x=cython.double, v=cython.double, f_in=cython.double,
               m=cython.double, cog=cython.double, lam=cython.double, B=cython.double,
               K=cython.double, Fsc=cython.double, hh=cython.double, hs6=cython.double,
               a1=cython.double, a2=cython.double, a3=cython.double, a4=cython.double,
               v2=cython.double, v3=cython.double, v4=cython.double, s=cython.double,
               f=cython.double, i=cython.int)
def rk4_cv(n, hs, x, v, f_in, m, cog, lam, B, K, Fsc) -> tuple:
    """n RK4 sub-steps of length hs of (x, v) under Coulomb–viscous friction (K = Fsc 2/pi).

    Returns (x, v, a, F_fric), the last two at the final state ((2.1); with n = 0, at the initial state).
    """
    hh = 0.5 * hs
    hs6 = hs / 6.0
    if cog:
        for i in range(n):
            a1 = (f_in - B * v - K * atan(SF_GAIN * v) + cog * sin(_TWO_PI * x / lam)) / m
            v2 = v + hh * a1
            a2 = (f_in - B * v2 - K * atan(SF_GAIN * v2) + cog * sin(_TWO_PI * (x + hh * v) / lam)) / m
            v3 = v + hh * a2
            a3 = (f_in - B * v3 - K * atan(SF_GAIN * v3) + cog * sin(_TWO_PI * (x + hh * v2) / lam)) / m
            v4 = v + hs * a3
            a4 = (f_in - B * v4 - K * atan(SF_GAIN * v4) + cog * sin(_TWO_PI * (x + hs * v3) / lam)) / m
            x += hs6 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v += hs6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    else:
        for i in range(n):
            a1 = (f_in - B * v - K * atan(SF_GAIN * v)) / m
            v2 = v + hh * a1
            a2 = (f_in - B * v2 - K * atan(SF_GAIN * v2)) / m
            v3 = v + hh * a2
            a3 = (f_in - B * v3 - K * atan(SF_GAIN * v3)) / m
            v4 = v + hs * a3
            a4 = (f_in - B * v4 - K * atan(SF_GAIN * v4)) / m
            x += hs6 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v += hs6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    s = atan(SF_GAIN * v)
    f = f_in - B * v - K * s
    if cog:
        f += cog * sin(_TWO_PI * x / lam)
    return x, v, f / m, B * v + Fsc * (SF_K * s)
