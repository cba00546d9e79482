"""Performance indices (spec §7), evaluated on the sampled run k = 0..N-1 (not on the row at the stop time).

e = x_meas - x_d (measured position, as on hardware), u = the commanded voltage after the software
limit. eM = max|e|; eF = max|e| over the last 2 s; L2[e] = RMS(e); L2[u] = RMS(u);
Cu = RMS(u_k - u_k-1) / RMS(u).
"""
from __future__ import annotations

import numpy as np

__all__ = ["PairwiseSum", "StreamingIndices", "indices", "mass_switch", "of_run"]


def indices(t: np.ndarray, e: np.ndarray, u: np.ndarray, final_window: float = 2.0) -> dict[str, float]:
    if len(t) < 2:
        raise ValueError(f"indices need at least 2 samples, got {len(t)}")
    final = t >= t[-1] - final_window
    l2u = float(np.sqrt(np.mean(u ** 2)))
    du = np.diff(u)
    return {
        "eM_um": float(np.max(np.abs(e)) * 1e6),
        "eF_um": float(np.max(np.abs(e[final])) * 1e6),
        "L2e_um": float(np.sqrt(np.mean(e ** 2)) * 1e6),
        "L2u_V": l2u,
        "Cu": float(np.sqrt(np.mean(du ** 2)) / l2u) if l2u > 0 else float("nan"),
    }


def mass_switch(t: np.ndarray, e: np.ndarray, valid: np.ndarray, m_star: np.ndarray, x: np.ndarray,
                x_ref: np.ndarray | None = None, band: float = 5e-6) -> dict[str, float | None]:
    """Chapter 3 extras (spec §7): m*, the time it became valid, max |e| before/after, 5 µm settling.

    ``t_m_star_s`` is the first sample with ``m_star_valid`` set (the controller switches its gains at
    that sample boundary); eM_before/after are max |e| over [0, t_sw) and [t_sw, T_f]. ``ts5um_s``
    (step-like runs, ``x_ref`` given): time from motion start until |x - x_set| stays within ``band``,
    x_set the final reference; None if it never settles.
    """
    on = np.nonzero(valid >= 0.5)[0]
    out: dict[str, float | None] = {"m_star_kg": None, "t_m_star_s": None, "eM_before_um": None,
                                    "eM_after_um": None}
    if on.size:
        k = int(on[0])
        out["m_star_kg"] = float(m_star[k])
        out["t_m_star_s"] = float(t[k])
        out["eM_before_um"] = float(np.max(np.abs(e[:k])) * 1e6) if k > 0 else None
        out["eM_after_um"] = float(np.max(np.abs(e[k:])) * 1e6)
    if x_ref is not None:
        x_set = x_ref[-1]
        outside = np.nonzero(np.abs(x - x_set) > band)[0]
        moving = np.nonzero(np.abs(np.diff(x_ref)) > 0)[0]
        t0 = t[moving[0]] if moving.size else t[0]
        if outside.size == 0:
            out["ts5um_s"] = 0.0
        elif outside[-1] + 1 < len(t):
            out["ts5um_s"] = float(t[outside[-1] + 1] - t0)
        else:
            out["ts5um_s"] = None
    return out


def of_run(scenario, result, step_size: float, stream: StreamingIndices | None = None) -> dict:
    """``metrics.json`` of one run: run statistics, the indices on the scenario's index signals and, with
    an estimator that reports m*, the Chapter 3 extras. ``step_size`` is the step the run actually used.
    ``stream``: the indices computed while the run streamed its rows (``result`` then holds none)."""
    m = {"steps": result.steps, "wall_s": round(result.wall_s, 4),
         "us_per_step": round(1e6 * result.wall_s / max(result.steps, 1), 2),
         "sim_time_s": round(result.steps * step_size, 6)}
    if stream is not None:
        return _of_stream(scenario, result, stream, m)
    # the steps' sampling instants: rows 0 .. steps-1 (a complete run also records row N, at the stop time)
    n = result.steps
    try:
        x, x_ref = result[scenario.metrics["position"]][:n], result[scenario.metrics["reference"]][:n]
        e = x - x_ref
        u = result[scenario.metrics["input"]][:n]
    except KeyError as err:
        m["metrics_error"] = str(err)
        return m
    if n >= 2:
        t = result.time[:n]
        m.update(indices(t, e, u))
        if "estimator.m_star_valid" in result.columns:
            steplike = scenario.parameters.get("trajectory", {}).get("profile") == "steplike"
            m.update(mass_switch(t, e, result["estimator.m_star_valid"][:n], result["estimator.m_star"][:n], x,
                                 x_ref if steplike else None))
    return m


def _of_stream(scenario, result, stream: StreamingIndices, m: dict) -> dict:
    for key in ("position", "reference", "input"):  # the in-memory form's message for a missing signal
        if scenario.metrics[key] not in result.columns:
            m["metrics_error"] = str(KeyError(f"no signal {scenario.metrics[key]!r}; recorded: "
                                              f"{', '.join(result.columns)}"))
            return m
    if result.steps >= 2:
        m.update(stream.indices())
        if stream.mass:
            m.update(stream.mass_switch())
    return m


# -- streaming form: the same numbers from rows handed on in windows ------------------------------------

#: numpy sums blocks of at most this many values with 8 accumulators, and longer runs as two halves
_PW_BLOCK = 128


class PairwiseSum:
    """The sum of exactly ``n`` values fed in order, in pieces of any size, bit-identical to numpy's sum of
    all ``n`` at once: numpy adds a contiguous float64 array pairwise (halves split at a multiple of 8,
    recursively, down to blocks of at most 128 values); this walks the same tree, summing each block with
    numpy itself as it completes. Memory: one block and one frame per tree level."""

    def __init__(self, n: int):
        self.n, self.fed = n, 0
        #: frames [size, size of the left half, sum of the left half or None], root first
        self.frames: list[list] = []
        self.carry = np.empty(0)
        self.total: float | None = None if n > 0 else 0.0
        self.block = self._descend(n) if n > 0 else 0

    def _descend(self, size: int) -> int:
        while size > _PW_BLOCK:
            half = size // 2
            half -= half % 8
            self.frames.append([size, half, None])
            size = half
        return size

    def _complete(self, s) -> None:
        """Block sum ``s`` done: fold it up the tree, then step down to the next block."""
        while self.frames:
            frame = self.frames[-1]
            if frame[2] is None:
                frame[2] = s
                self.block = self._descend(frame[0] - frame[1])
                return
            s = frame[2] + s
            self.frames.pop()
        self.total, self.block = s, 0

    def add(self, values: np.ndarray) -> None:
        values = values[:max(0, self.n - self.fed)]
        self.fed += len(values)
        while len(values):
            need = self.block - len(self.carry)
            if len(values) < need:
                self.carry = np.concatenate((self.carry, values))
                return
            block = np.concatenate((self.carry, values[:need])) if len(self.carry) else values[:need]
            values, self.carry = values[need:], np.empty(0)
            self._complete(np.add.reduce(block))

    def value(self) -> float:
        """The sum of all ``n`` values; after fewer (a run that stopped early) the sum of those fed, added
        along the same tree (it may differ from numpy's sum of them in the last digit)."""
        if self.total is not None:
            return self.total
        s = np.add.reduce(self.carry) if len(self.carry) else 0.0
        for frame in reversed(self.frames):
            if frame[2] is not None:
                s = frame[2] + s
        return s


def _nanmax(a, b):
    """max with numpy's rule: NaN wins (np.max of an array holding a NaN is NaN)."""
    return b if a is None else a if b is None else np.maximum(a, b)


class StreamingIndices:
    """:func:`indices` and :func:`mass_switch` of a run of ``n`` sampling instants t_k = t0 + k h, computed
    from its rows handed on in order (:meth:`add`), with the same numbers as on the whole arrays.

    Memory is bounded for any horizon: the tree frames of three sums, the last ``final_window`` of |e| and
    a few scalars. One exception: the settling time ``ts5um_s`` of a step-like reference (``steplike``)
    needs the position against the final reference, unknown until the end, so the position column is kept
    (8 bytes a step). After a run that stopped early the L2 indices and Cu of its rows may differ from the
    whole-array ones in the last digit (:meth:`PairwiseSum.value`)."""

    def __init__(self, n: int, t0: float, h: float, mass: bool = False, steplike: bool = False,
                 final_window: float = 2.0):
        self.n, self.t0, self.h, self.final_window = n, t0, h, final_window
        self.rows = 0
        self.e2, self.u2, self.du2 = PairwiseSum(n), PairwiseSum(n), PairwiseSum(max(n - 1, 0))
        self.e_max = None
        self.u_last: np.ndarray | None = None
        # |e| of the last rows, enough to hold every row within final_window of the last one
        self.tail_len = min(n, int(final_window / h) + 3)
        self.tail = np.empty(self.tail_len)
        self.mass, self.steplike = mass, steplike
        self.k_on: int | None = None
        self.m_star = None
        self.before = self.after = None
        self.x_parts: list[np.ndarray] = []
        self.ref_last = None
        self.k_move: int | None = None

    def add(self, e: np.ndarray, u: np.ndarray, valid: np.ndarray | None = None, m_star: np.ndarray | None = None,
            x: np.ndarray | None = None, x_ref: np.ndarray | None = None) -> None:
        """The next rows' tracking error, input and (``mass``) the estimator's ``m_star_valid``, ``m_star``,
        (``steplike``) position and reference; rows beyond the ``n`` instants are ignored."""
        k0 = self.rows
        m = min(len(e), self.n - k0)
        if m <= 0:
            return
        e, u = e[:m], u[:m]
        a = np.abs(e)
        self.e_max = _nanmax(self.e_max, np.max(a))
        self.e2.add(e ** 2)
        self.u2.add(u ** 2)
        self.du2.add(np.diff(u if self.u_last is None else np.concatenate((self.u_last, u))) ** 2)
        self.u_last = u[-1:].copy()
        idx = np.arange(k0, k0 + m) % self.tail_len
        keep = slice(max(0, m - self.tail_len), m)
        self.tail[idx[keep]] = a[keep]
        if self.mass:
            self._mass(k0, a, valid[:m], m_star[:m])
        if self.steplike:
            self.x_parts.append(np.array(x[:m]))
            ref = x_ref[:m] if self.ref_last is None else np.concatenate((self.ref_last, x_ref[:m]))
            if self.k_move is None:
                moving = np.nonzero(np.abs(np.diff(ref)) > 0)[0]
                if moving.size:
                    self.k_move = int(moving[0]) + k0 - (0 if self.ref_last is None else 1)
            self.ref_last = np.array(x_ref[m - 1:m])
        self.rows = k0 + m

    def _mass(self, k0: int, a: np.ndarray, valid: np.ndarray, m_star: np.ndarray) -> None:
        if self.k_on is None:
            on = np.nonzero(valid >= 0.5)[0]
            if not on.size:
                self.before = _nanmax(self.before, np.max(a))
                return
            j = int(on[0])
            self.k_on, self.m_star = k0 + j, m_star[j]
            if j:
                self.before = _nanmax(self.before, np.max(a[:j]))
            a = a[j:]
        self.after = _nanmax(self.after, np.max(a))

    def _t(self, k) -> np.ndarray:
        return self.t0 + np.asarray(k) * self.h

    def indices(self) -> dict[str, float]:
        """:func:`indices` of the rows added."""
        r = self.rows
        if r < 2:
            raise ValueError(f"indices need at least 2 samples, got {r}")
        ks = np.arange(max(0, r - self.tail_len), r)
        final = self._t(ks) >= self._t(np.arange(r - 1, r))[0] - self.final_window
        l2u = float(np.sqrt(self.u2.value() / r))
        return {
            "eM_um": float(self.e_max * 1e6),
            "eF_um": float(np.max(self.tail[ks[final] % self.tail_len]) * 1e6),
            "L2e_um": float(np.sqrt(self.e2.value() / r) * 1e6),
            "L2u_V": l2u,
            "Cu": float(np.sqrt(self.du2.value() / (r - 1)) / l2u) if l2u > 0 else float("nan"),
        }

    def mass_switch(self, band: float = 5e-6) -> dict[str, float | None]:
        """:func:`mass_switch` of the rows added."""
        out: dict[str, float | None] = {"m_star_kg": None, "t_m_star_s": None, "eM_before_um": None,
                                        "eM_after_um": None}
        if self.k_on is not None:
            out["m_star_kg"] = float(self.m_star)
            out["t_m_star_s"] = float(self._t(np.arange(self.k_on, self.k_on + 1))[0])
            out["eM_before_um"] = float(self.before * 1e6) if self.k_on > 0 else None
            out["eM_after_um"] = float(self.after * 1e6)
        if self.steplike:
            x = np.concatenate(self.x_parts)
            outside = np.nonzero(np.abs(x - self.ref_last[0]) > band)[0]
            t0 = self._t(np.array([self.k_move if self.k_move is not None else 0]))[0]
            if outside.size == 0:
                out["ts5um_s"] = 0.0
            elif outside[-1] + 1 < len(x):
                out["ts5um_s"] = float(self._t(np.array([outside[-1] + 1]))[0] - t0)
            else:
                out["ts5um_s"] = None
        return out
