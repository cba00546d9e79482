"""Batch least-squares mass estimate m* (spec §4.4, (3.29)–(3.32)) with fixed or automatic N (§8.1).

The caller supplies, per sample, the H_f1-filtered pseudo-acceleration ``a_f`` = sH_f1[x2], velocity
``v_f`` = H_f1[x2] and force ``u_f`` = H_f1[K_f u_cmd(k-1)]. Here they go through the high-pass H_f2
(removing the Coulomb and d0 contributions, which the LPF leaves nearly constant), and the 2x2 normal
equations of (3.32) are accumulated:

    [m*, B*]^T = S^-1 r,  S = [[sum a^2, sum a v], [sum a v, sum v^2]],  r = [sum a u, sum v u]^T.

m* is clipped to [m_l, m_u] (B* is discarded, as in the thesis). Once valid, m* is latched: the gain
switch of §3.6 happens once.

Modes
-----
``fixed`` (thesis): samples 1..N from time zero; at sample N solve, unless S is singular or its condition
number exceeds ``cond_max`` (PROPOSED 1e8), in which case keep accumulating and retry every N further
samples.

``auto`` (answer to §8.1, PROPOSED). m* becomes valid at the first sample where all of the following hold:

1. *excitation*: int a_ff^2 dt >= ``energy_a`` and int v_ff^2 dt >= ``energy_v`` (absolute floors: a
   well-conditioned matrix built from noise alone is not information);
2. *informativeness*: the diagonally scaled information matrix D^-1/2 S D^-1/2 = [[1, rho], [rho, 1]] has
   lambda_min / trace = (1 - |rho|)/2 >= ``info_min`` (scale-free: acceleration and velocity have different
   units, so the raw eigenvalue ratio would depend on the trajectory's scaling);
3. *balance* (PROPOSED, ``balance``): both signs of the low-passed acceleration a_f (before the high-pass,
   whose output has a long opposite-sign tail after every pulse) carry at least this fraction of
   sum a_f^2. The high-passed Coulomb/d0 transient that follows each start of motion correlates with the
   accelerating phase only; until a braking phase has been seen the solution is biased high (the thesis'
   step-like estimates) however "settled" it looks — it is flat during a cruise simply because no new
   information arrives. ``balance = 0`` drops the condition (e.g. step-like runs, where m* must arrive before
   braking starts, §5.4/§8.1);
4. *settling*: the running solution, sampled every ``stride`` samples, varies by at most ``settle_tol``
   (relative: (max - min)/|m|) over the last ``settle_window`` samples, all of which satisfied 1–3.

Defaults (PROPOSED, chosen from closed-loop PID runs of the three §5.5 P2P trajectories on the reference
plant): energy floors 0.05 m2/s3 and 1e-3 m2/s, info_min 0.05 (|rho| <= 0.9), balance 0.4,
settle_tol 1% over 500 samples (0.2 s) checked every 25 samples. With a 0.1 s window the criterion
fired on a pause of the running solution in mid-braking (range (a): 3.85 kg instead of 3.40 kg).

In auto mode the caller may pass ``gate = False`` to exclude a sample from the sums (the block uses the
desired trajectory, with a hold-over after each move so the filter tails are kept: nothing is accumulated
while the reference is at rest, so standstill never produces m*). Fixed mode ignores the gate.
"""
from __future__ import annotations

import math

from fmus.common.filters import HighPass1
from fmus.common.state import Bool, Integer, Nested, Real, Vector


#: the most checkpoints of the running solution one settling window holds (``settle_window // stride + 1``):
#: the window's spread is taken over all of them at every checkpoint, and the state carries them; the
#: default window holds 21, a thousand-sample window checked every sample 1001
MAX_CHECKPOINTS = 4096
#: the longest settling window [samples]: 4000 s at 2.5 kHz, longer than any run the method is meant for
#: (it settles within seconds of a move)
MAX_SETTLE_WINDOW = 10**7


class BatchMass:
    #: the sums, counters, checkpoints, running and latched results and the three filters (the running
    #: solution is NaN while the sums are singular, the raw latched one until it is latched)
    STATE = {**{n: Real() for n in ("s11", "s12", "s22", "r1", "r2", "e_pos", "e_neg", "m_star")},
             **{n: Integer(0, 2**62) for n in ("k", "n_used", "_next", "_cp_count")},
             "_cp": Vector(finite=False), "m_running": Real(finite=False), "B_running": Real(finite=False),
             "valid": Bool(), "m_star_raw": Real(finite=False), "k_valid": Integer(-1, 2**62),
             "_hp_a": Nested(), "_hp_v": Nested(), "_hp_u": Nested()}

    def __init__(self, mode: str, N: int, m_l: float, m_u: float, tau_f: float, h: float,
                 cond_max: float = 1e8, energy_a: float = 0.05, energy_v: float = 1e-3, info_min: float = 0.05,
                 settle_tol: float = 0.01, settle_window: int = 500, stride: int = 25, balance: float = 0.4):
        if mode not in ("off", "fixed", "auto"):
            raise ValueError(f"mode = {mode!r}: one of 'off', 'fixed', 'auto'")
        if not 0.0 < m_l < m_u:
            raise ValueError(f"mass bounds [{m_l!r}, {m_u!r}]: need 0 < m_l < m_u")
        if N < 1:
            raise ValueError(f"N = {N!r}: need N >= 1")
        if stride < 1 or settle_window < stride or settle_window > MAX_SETTLE_WINDOW:
            raise ValueError(f"stride = {stride!r}, settle_window = {settle_window!r}: need 1 <= stride <= "
                             f"settle_window <= {MAX_SETTLE_WINDOW} (MAX_SETTLE_WINDOW)")
        if settle_window // stride + 1 > MAX_CHECKPOINTS:
            raise ValueError(f"stride = {stride!r}, settle_window = {settle_window!r}: the window would hold "
                             f"{settle_window // stride + 1} checkpoints, more than {MAX_CHECKPOINTS} "
                             "(MAX_CHECKPOINTS)")
        self.mode, self.N, self.m_l, self.m_u, self.h = mode, int(N), m_l, m_u, h
        self.cond_max = cond_max
        self.energy_a, self.energy_v, self.info_min = energy_a, energy_v, info_min
        self.settle_tol = settle_tol
        self.balance = balance
        self.stride = int(stride)
        self._ncp = int(settle_window) // self.stride + 1  # checkpoints spanning the window
        self._hp_a, self._hp_v, self._hp_u = HighPass1(tau_f, h), HighPass1(tau_f, h), HighPass1(tau_f, h)
        self.s11 = self.s12 = self.s22 = self.r1 = self.r2 = 0.0
        self.e_pos = self.e_neg = 0.0  # sum a_f^2 over a_f > 0 and a_f < 0
        #: samples seen (fixed mode counts from time zero) and samples accumulated
        self.k = 0
        self.n_used = 0
        self._next = self.N
        self._cp = [0.0] * self._ncp
        self._cp_count = 0
        #: running (unclipped) solution, NaN while S is singular
        self.m_running = math.nan
        self.B_running = math.nan
        #: latched results
        self.valid = False
        self.m_star = m_u
        self.m_star_raw = math.nan
        self.k_valid = -1

    def solve(self) -> tuple[float, float, float]:
        """(m, B, condition number of S) from the current sums; (nan, nan, inf) if singular."""
        a, b, d = self.s11, self.s12, self.s22
        det = a * d - b * b
        if not (det > 0.0):
            return math.nan, math.nan, math.inf
        half = 0.5 * (a + d)
        disc = math.sqrt(max(half * half - det, 0.0))
        lmin = half - disc
        cond = (half + disc) / lmin if lmin > 0.0 else math.inf
        m = (d * self.r1 - b * self.r2) / det
        B = (a * self.r2 - b * self.r1) / det
        return m, B, cond

    def _latch(self, m: float) -> None:
        self.valid = True
        self.m_star_raw = m
        self.m_star = self.m_l if m < self.m_l else self.m_u if m > self.m_u else m
        self.k_valid = self.k

    def informative(self) -> bool:
        h = self.h
        a, b, d = self.s11, self.s12, self.s22
        if a * h < self.energy_a or d * h < self.energy_v:
            return False
        if self.balance > 0.0:
            pos, neg = self.e_pos, self.e_neg
            lim = self.balance * (pos + neg)
            if pos < lim or neg < lim:
                return False
        rho = abs(b) / math.sqrt(a * d)
        return 0.5 * (1.0 - rho) >= self.info_min

    def update(self, a_f: float, v_f: float, u_f: float, gate: bool = True) -> bool:
        """Feed one sample; returns True on the sample m* becomes valid."""
        a = self._hp_a.step(a_f)
        v = self._hp_v.step(v_f)
        u = self._hp_u.step(u_f)
        self.k += 1
        mode = self.mode
        if mode == "off":
            return False
        if gate or mode == "fixed":
            self.s11 += a * a
            if a_f > 0.0:
                self.e_pos += a_f * a_f
            else:
                self.e_neg += a_f * a_f
            self.s12 += a * v
            self.s22 += v * v
            self.r1 += a * u
            self.r2 += v * u
            self.n_used += 1
        if mode == "fixed":
            if self.k < self._next:
                return False
            m, B, cond = self.solve()
            self.m_running, self.B_running = m, B
            if self.valid:
                return False
            if not cond <= self.cond_max:
                self._next += self.N
                return False
            self._latch(m)
            return True
        # auto: checkpoint the running solution every `stride` samples
        if self.k % self.stride:
            return False
        if not self.informative():
            self._cp_count = 0
            self.m_running = math.nan
            return False
        m, B, cond = self.solve()
        self.m_running, self.B_running = m, B
        if self.valid:
            return False
        if not cond <= self.cond_max or not math.isfinite(m):
            self._cp_count = 0
            return False
        cp = self._cp
        cp[self._cp_count % self._ncp] = m
        self._cp_count += 1
        if self._cp_count < self._ncp:
            return False
        lo, hi = min(cp), max(cp)
        if hi - lo <= self.settle_tol * abs(m):
            self._latch(m)
            return True
        return False
