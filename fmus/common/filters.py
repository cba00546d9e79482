"""Discrete regressor filters of spec §4.4: second-order low-pass H_f1 and first-order high-pass H_f2.

Both are the bilinear (Tustin) transform at the sample time ``h`` of the continuous filters, realised in
scalar Python with explicit state (no numpy: they run once per sample per signal). ``orchestrate build``
compiles this module with Cython (pure Python mode, the ``cython.*`` declarations below; bit-identical to
the interpreted source, ``tests/cores/test_kernels.py``): the estimator steps seven of them every sample.

* :class:`LowPass2` — H_f1(s) = w^2 / (s^2 + 2 zeta w s + w^2) in state-space form with states
  [y, dy/dt]. Trapezoidal integration of a linear ODE *is* the bilinear transform of every state's
  transfer function, so ``y`` is Tustin[H_f1] and ``dy`` is Tustin[s H_f1]: the clean pseudo-derivative
  of the input that §4.4 uses instead of a second difference.
* :class:`HighPass1` — H_f2(s) = tau s / (tau s + 1).

``step(x)`` takes the input at sample k and returns (and stores) the output at sample k: both filters
have direct feed-through (bilinear transform), the previous input is part of the state. States start at
zero, as §4.4 prescribes.
"""
import math

try:
    import cython
except ImportError:  # a host Python without Cython runs the source with no-op declarations
    from fmus import cython_shim as cython

from fmus.common.state import Real


@cython.cclass
class LowPass2:
    """H_f1 = w^2/(s^2 + 2 zeta w s + w^2), Tustin at step ``h``; outputs ``y`` and ``dy``."""

    omega = cython.declare(cython.double, visibility="public")
    zeta = cython.declare(cython.double, visibility="public")
    h = cython.declare(cython.double, visibility="public")
    y = cython.declare(cython.double, visibility="public")
    dy = cython.declare(cython.double, visibility="public")
    _x = cython.declare(cython.double, visibility="public")
    _a11 = cython.declare(cython.double, visibility="public")
    _a12 = cython.declare(cython.double, visibility="public")
    _a21 = cython.declare(cython.double, visibility="public")
    _a22 = cython.declare(cython.double, visibility="public")
    _b1 = cython.declare(cython.double, visibility="public")
    _b2 = cython.declare(cython.double, visibility="public")
    #: the outputs and the previous input; the coefficients follow from omega, zeta and h
    STATE = {"y": Real(), "dy": Real(), "_x": Real()}

    def __init__(self, omega: float, zeta: float, h: float):
        if not (omega > 0.0 and math.isfinite(omega)):
            raise ValueError(f"omega = {omega!r} rad/s: must be a finite number > 0")
        if not (zeta > 0.0 and math.isfinite(zeta)):
            raise ValueError(f"zeta = {zeta!r}: must be a finite number > 0")
        if not (h > 0.0 and math.isfinite(h)):
            raise ValueError(f"h = {h!r} s: must be a finite number > 0")
        self.omega, self.zeta, self.h = omega, zeta, h
        # continuous A = [[0, 1], [-w2, -2 zeta w]], B = [0, w2]
        w2 = omega * omega
        c = 2.0 * zeta * omega
        g = 0.5 * h
        # M = I - g A = [[1, -g], [g w2, 1 + g c]], N = I + g A = [[1, g], [-g w2, 1 - g c]]
        det = (1.0 + g * c) + g * g * w2
        # Minv = [[1 + g c, g], [-g w2, 1]] / det
        i11, i12, i21, i22 = (1.0 + g * c) / det, g / det, -g * w2 / det, 1.0 / det
        n11, n12, n21, n22 = 1.0, g, -g * w2, 1.0 - g * c
        self._a11 = i11 * n11 + i12 * n21
        self._a12 = i11 * n12 + i12 * n22
        self._a21 = i21 * n11 + i22 * n21
        self._a22 = i21 * n12 + i22 * n22
        # input term: Minv [0, g w2] (u_k + u_{k+1})
        self._b1 = i12 * g * w2
        self._b2 = i22 * g * w2
        self.reset()

    def reset(self) -> None:
        self.y = 0.0
        self.dy = 0.0
        self._x = 0.0

    @cython.ccall
    @cython.locals(x=cython.double, s=cython.double, y=cython.double, dy=cython.double)
    def step(self, x) -> cython.double:
        s = self._x + x
        y, dy = self.y, self.dy
        self.y = self._a11 * y + self._a12 * dy + self._b1 * s
        self.dy = self._a21 * y + self._a22 * dy + self._b2 * s
        self._x = x
        return self.y


@cython.cclass
class HighPass1:
    """H_f2 = tau s/(tau s + 1), Tustin at step ``h``."""

    tau = cython.declare(cython.double, visibility="public")
    h = cython.declare(cython.double, visibility="public")
    y = cython.declare(cython.double, visibility="public")
    _x = cython.declare(cython.double, visibility="public")
    _a = cython.declare(cython.double, visibility="public")
    _b = cython.declare(cython.double, visibility="public")
    STATE = {"y": Real(), "_x": Real()}

    def __init__(self, tau: float, h: float):
        if not (tau > 0.0 and math.isfinite(tau)):
            raise ValueError(f"tau = {tau!r} s: must be a finite number > 0")
        if not (h > 0.0 and math.isfinite(h)):
            raise ValueError(f"h = {h!r} s: must be a finite number > 0")
        self.tau, self.h = tau, h
        c = 2.0 * tau / h
        self._a = (c - 1.0) / (c + 1.0)
        self._b = c / (c + 1.0)
        self.reset()

    def reset(self) -> None:
        self.y = 0.0
        self._x = 0.0

    @cython.ccall
    @cython.locals(x=cython.double)
    def step(self, x) -> cython.double:
        self.y = self._a * self.y + self._b * (x - self._x)
        self._x = x
        return self.y
