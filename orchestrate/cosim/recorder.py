"""The record of a run: row k is a copy of the exchange row at t_k, kept in memory or streamed in windows.

In memory, every row is kept. Streaming (long runs, soak) keeps one window of rows and hands each full
window, and at the end the last partial one, to ``on_window(first_row_index, rows)``; the rows passed
are valid during the call only (the buffer is reused). Either way ``on_progress(rows_done)``, when given,
hears every ``progress_rows`` rows where the run is (a command's progress bar): the loop calls
:meth:`Recorder.flush` at those rows too, so the loop itself has no other hook.
"""
from __future__ import annotations

import ctypes

import numpy as np

from orchestrate.cosim.types import PROGRESS_ROWS, ProgressSink, WindowSink

__all__ = ["Recorder"]


class Recorder:
    """At most ``n_rows`` copies of the exchange row ``cur``; the loop records row k by ``rows[k - base] = cur``."""

    def __init__(self, cur: ctypes.Array, n_rows: int, window_steps: int = 0, on_window: WindowSink | None = None,
                 on_progress: ProgressSink | None = None, progress_rows: int = PROGRESS_ROWS):
        if (window_steps > 0) != (on_window is not None):
            raise ValueError(f"window_steps = {window_steps!r} and on_window go together (streaming)")
        self.window_steps, self.on_window = window_steps, on_window
        width = len(cur)
        self.data = np.full((window_steps if window_steps > 0 else max(n_rows, 1), width), np.nan)
        #: ``data`` seen as ctypes rows of the same type as ``cur``, so recording a row is one memory copy
        self.rows = (type(cur) * self.data.shape[0]).from_buffer(self.data) if width else None
        #: index of the run's row held in ``data[0]``
        self.base = 0
        #: the number of rows done at which the window is full (never, in memory)
        self.window_end = window_steps if window_steps > 0 else n_rows + 1
        self.on_progress, self.progress_rows = on_progress, max(1, progress_rows)
        #: the number of rows done at which ``on_progress`` hears next (never without it)
        self.progress_at = self.progress_rows if on_progress is not None else n_rows + 1
        #: the number of rows done at which the loop calls :meth:`flush`
        self.flush_at = min(self.window_end, self.progress_at)

    def flush(self, rows_done: int) -> tuple[int, int]:
        """Hand a full window on, tell ``on_progress``; the new ``(base, flush_at)``."""
        if self.window_steps > 0 and rows_done == self.window_end:
            self.on_window(self.base, self.data)
            self.base, self.window_end = rows_done, rows_done + self.window_steps
        if rows_done == self.progress_at:
            self.progress_at = rows_done + self.progress_rows
            self.on_progress(rows_done)
        self.flush_at = min(self.window_end, self.progress_at)
        return self.base, self.flush_at

    def finish(self, rows_done: int) -> np.ndarray:
        """The rows kept for the result: all ``rows_done`` in memory; none when streaming, after the last
        partial window has been handed on."""
        if self.window_steps > 0:
            if rows_done > self.base:
                self.on_window(self.base, self.data[:rows_done - self.base])
            return self.data[:0]
        return self.data[:rows_done]
