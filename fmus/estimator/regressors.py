"""The filtered regression signals of one sample (spec §0.4, §4.2, §4.4, §4.5).

Shared by the online estimator (:mod:`fmus.estimator.block`) and the offline least squares of the
identification procedures, so both fit the very same signals: per sample k,

* x2m(k) = (x_meas(k) - x_meas(k-1))/h, x2m(0) = 0 (the controller's backward difference);
* the command paired with sample k is the one applied over the previous interval, u(k-1) (§0.4 item 6:
  x2m(k) represents t_k - h/2, where u(k-1) acts);
* x2m, S_f(x2m), the constant 1 and u(k-1) each pass through the same low-pass H_f1
  (:class:`fmus.common.filters.LowPass2`), whose pseudo-derivative output gives the filtered
  acceleration without a second difference.
"""
from __future__ import annotations

from fmus.common.filters import LowPass2
from fmus.common.friction import smooth_sign
from fmus.common.state import Nested, Real

__all__ = ["FilteredRegressors"]


class FilteredRegressors:
    """The H_f1-filtered regressors of a sampled record, one sample per :meth:`step`."""

    #: the four filters and the previous sample and command (none before the first sample)
    STATE = {"_filters": Nested(), "_x_prev": Real(optional=True), "_u_prev": Real()}

    def __init__(self, omega_f: float, zeta_f: float, h: float):
        #: H_f1 of x2m, S_f(x2m), 1 and u(k-1), discretized once at the period ``h``
        self._filters = tuple(LowPass2(omega_f, zeta_f, h) for _ in range(4))
        self._x_prev: float | None = None
        self._u_prev = 0.0

    def step(self, x_meas: float, u: float, h: float) -> tuple[float, float, float, float, float, float, float]:
        """Sample k: the measurement x_meas(k), the command u(k) applied from t_k on and the period ``h``
        of the backward difference.

        Returns (x2m, S_f(x2m), x2f, dx2f, S_ff, 1_f, u_f): the unfiltered velocity and its smooth sign,
        then the filtered velocity and acceleration, smooth sign, constant and command u(k-1).
        """
        x_prev = self._x_prev
        v = 0.0 if x_prev is None else (x_meas - x_prev) / h
        self._x_prev = x_meas
        u_prev = self._u_prev
        self._u_prev = u
        sf = smooth_sign(v)
        f_v, f_s, f_1, f_u = self._filters
        f_v.step(v)
        return v, sf, f_v.y, f_v.dy, f_s.step(sf), f_1.step(1.0), f_u.step(u_prev)
