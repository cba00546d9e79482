"""Thesis-style figures: tracking error [µm] and control input [V] against time.

Figures use matplotlib's object API (no pyplot global state), so that long-lived processes (sweeps,
reports) do not accumulate figures.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["figure", "tracking"]


def figure(rows: int, cols: int = 1, size=(8, 5.5), sharex=True):
    fig = Figure(figsize=size, constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    return fig, axes


def tracking(t: np.ndarray, e: np.ndarray, u: np.ndarray, title: str, out: Path) -> Path:
    fig, axes = figure(2)
    ax1, ax2 = axes[0, 0], axes[1, 0]
    ax1.plot(t, e * 1e6, lw=0.7)
    ax1.set_ylabel("tracking error [µm]")
    ax1.set_title(title, fontsize=9)
    ax1.grid(True, alpha=0.3)
    ax2.plot(t, u, lw=0.7, color="tab:red")
    ax2.set_ylabel("control input [V]")
    ax2.set_xlabel("time [s]")
    ax2.grid(True, alpha=0.3)
    fig.savefig(out, dpi=120)
    return out
