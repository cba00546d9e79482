"""Performance indices (spec §7), evaluated on the sampled run k = 0..N-1.

e = x_meas - x_d (measured position, as on hardware), u = the commanded voltage after the software
limit. eM = max|e|; eF = max|e| over the last 2 s; L2[e] = RMS(e); L2[u] = RMS(u);
Cu = RMS(u_k - u_k-1) / RMS(u).
"""
from __future__ import annotations

import numpy as np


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
