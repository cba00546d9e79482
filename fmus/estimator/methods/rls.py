"""Recursive least squares with excitation gating and projection (spec §4.2, PROPOSED discrete algorithm).

Linear regression y_k = phi_k^T theta + error. Per sample the caller gives the active set A_k (indices of
the parameters whose regressors are exciting, from the gating predicates); inactive parameters are
treated as known, y' = y - phi_{not A}^T theta_{not A}, and on the active block

    eps = y' - phi_A^T theta_A,   K = P_AA phi_A / (lam + phi_A^T P_AA phi_A),
    theta_A <- clip(theta_A + K eps),   P_AA <- (P_AA - K phi_A^T P_AA) / lam,

and — the one change to the PROPOSED algorithm — the cross-covariances P_{A,notA} between the active and
the frozen block are set to zero. Leaving them unchanged, as first proposed, makes P indefinite: the
active block shrinks while its stale coupling to the frozen block does not, and the principal block of a
later, different active set is then no longer positive definite (observed in closed loop: tr P < 0 and
the estimates driven to their bounds within two P2P cycles). Zeroing the coupling keeps
P = blockdiag(P_AA, P_notA,notA) positive definite, and the frozen estimates and their covariance stay
untouched. Forgetting (lam < 1) is suspended on a sample whose update would
take tr P above ``trace_max`` (the upper bound of §4.2). Scalar Python on nested lists: at most four
parameters, and numpy's per-call overhead would dominate at 2.5 kHz. ``orchestrate build`` compiles the
module with Cython (the ``cython.locals`` types of ``update``), bit-identical to the interpreted source.
"""
from __future__ import annotations

from collections.abc import Sequence

try:
    import cython
except ImportError:  # a host Python without Cython runs the source with no-op declarations
    from fmus import cython_shim as cython

from fmus.common.state import Matrix, Real, Vector


class Rls:
    #: estimates, covariance, last error and the K numerator scratch; ``_frozen`` is a cache of index
    #: tuples, rebuilt on demand
    STATE = {"theta": Vector(), "P": Matrix(), "eps": Real(), "_pp": Vector()}

    def __init__(self, theta0: Sequence[float], p0: Sequence[float], lo: Sequence[float], hi: Sequence[float],
                 lam: float = 1.0, trace_max: float = 1e12):
        n = len(theta0)
        if not (len(p0) == len(lo) == len(hi) == n):
            raise ValueError(f"theta0, p0, lo, hi must have the same length; got {n}, {len(p0)}, {len(lo)}, "
                             f"{len(hi)}")
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"lam = {lam!r}: forgetting factor must be in (0, 1]")
        for i in range(n):
            if not lo[i] <= theta0[i] <= hi[i]:
                raise ValueError(f"theta0[{i}] = {theta0[i]!r} is outside its box [{lo[i]}, {hi[i]}]")
            if not p0[i] > 0.0:
                raise ValueError(f"p0[{i}] = {p0[i]!r}: initial covariance must be > 0")
        self.n = n
        self.theta = [float(v) for v in theta0]
        self.P = [[float(p0[i]) if i == j else 0.0 for j in range(n)] for i in range(n)]
        self.lo, self.hi = [float(v) for v in lo], [float(v) for v in hi]
        self.lam, self.trace_max = lam, trace_max
        self._pp = [0.0] * n
        self._frozen: dict[tuple, tuple] = {}
        #: prediction error of the last update (before the update)
        self.eps = 0.0

    def trace(self) -> float:
        P = self.P
        tr = 0.0  # the same left-to-right sum as sum() on Python 3.11, without a generator per sample
        for i in range(self.n):
            tr += P[i][i]
        return tr

    @cython.locals(th=list, P=list, pp=list, row=list, lo=list, hi=list, e=cython.double, denom=cython.double,
                   s=cython.double, g=cython.double, v=cython.double, inv=cython.double, tr=cython.double,
                   a=cython.double, i=cython.Py_ssize_t, j=cython.Py_ssize_t, n=cython.Py_ssize_t)
    def update(self, phi: Sequence[float], y: float, active: Sequence[int]) -> float:
        """One gated update; returns the a-priori prediction error y - phi^T theta."""
        th, P, pp = self.theta, self.P, self._pp
        n = self.n
        e = y
        for i in range(n):
            e -= phi[i] * th[i]
        self.eps = e
        if not active:
            return e
        denom = self.lam
        for i in active:
            row = P[i]
            s = 0.0
            for j in active:
                s += row[j] * phi[j]
            pp[i] = s
            denom += phi[i] * s
        if denom <= 0.0:  # numerically lost positive definiteness: skip rather than corrupt theta
            return e
        g = e / denom
        lo, hi = self.lo, self.hi
        for i in active:
            v = th[i] + pp[i] * g
            th[i] = lo[i] if v < lo[i] else hi[i] if v > hi[i] else v
        inv = 1.0 / self.lam
        if inv != 1.0:
            # trace after the update with forgetting; keep lam = 1 on this sample if it exceeds the bound
            tr = self.trace()
            for i in active:
                tr += inv * (P[i][i] - pp[i] * pp[i] / denom) - P[i][i]
            if tr > self.trace_max:
                inv = 1.0
        for i in active:
            row = P[i]
            a = pp[i] / denom
            for j in active:
                row[j] = (row[j] - a * pp[j]) * inv
        if len(active) < n:
            frozen = self._frozen.get(active)
            if frozen is None:
                frozen = self._frozen[active] = tuple(j for j in range(self.n) if j not in active)
            for i in active:
                row = P[i]
                for j in frozen:
                    row[j] = 0.0
                    P[j][i] = 0.0
        return e
