"""Progress of long commands: a bar when stderr is a terminal, plain lines when it is not, nothing when quiet.

The command line turns it on (:func:`configure`; ``--quiet`` turns it off); a library call shows none
unless its caller did, so a master script's stderr holds what it asks for. Progress is never a log
record: a log says what went wrong or what was decided, progress only where a command is.

On a terminal it is a ``tqdm`` bar, redrawn in place. Elsewhere (a log file, CI, a pipe) each update is one
line ``DESC: DONE/TOTAL UNIT [NOTE]``, at most one every ``interval`` seconds (the last one always), so a
long run's log grows by a few lines, not by a bar's redraws. A task shown only once it has lasted
``delay`` seconds (a run) says nothing when it ends sooner.
"""
from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress", "configure", "enabled", "task"]

#: whether progress is shown (the command line turns it on); the stream it goes to (None: sys.stderr)
_ON = False
_STREAM: TextIO | None = None


def configure(show: bool, stream: TextIO | None = None) -> None:
    """Show progress (``show``) on ``stream`` (default: ``sys.stderr`` at the time of each task)."""
    global _ON, _STREAM
    _ON, _STREAM = show, stream


def enabled() -> bool:
    return _ON


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def _fmt(x: float) -> str:
    return f"{x:g}" if float(x).is_integer() else f"{x:.4g}"


class Progress:
    """One task's progress toward ``total`` (items, or simulated seconds); use :func:`task`."""

    def __init__(self, total: float, desc: str, unit: str = "", delay: float = 0.0, interval: float = 1.0,
                 show: bool | None = None, stream: TextIO | None = None):
        self.total, self.desc, self.unit, self.interval = total, desc, unit, interval
        self.done: float = 0
        self.note = ""
        self.stream = stream or _STREAM or sys.stderr
        self.show = _ON if show is None else show
        self.started = time.monotonic()
        self.delay = delay
        self.last_line = -float("inf")
        self.lines = 0
        self.bar = None
        if self.show and _is_terminal(self.stream):
            from tqdm import tqdm

            # a total that is not a count (simulated seconds) is shown to 4 digits, not as a float's repr
            fmt = None if isinstance(total, int) else \
                "{l_bar}{bar}| {n:.4g}/{total:.4g} {unit} [{elapsed}<{remaining}, {rate_fmt}]"
            self.bar = tqdm(total=total, desc=desc, unit=unit or "it", file=self.stream, delay=delay,
                            dynamic_ncols=True, leave=True, bar_format=fmt)

    def update(self, n: float = 1, note: str | None = None) -> None:
        """``n`` more done; ``note``: what is being done now (a run's name)."""
        self.set(self.done + n, note)

    def set(self, done: float, note: str | None = None) -> None:
        """``done`` of ``total`` done (a run's simulated time)."""
        self.done = done
        if note is not None:
            self.note = note
        if not self.show:
            return
        if self.bar is not None:
            if note is not None:
                self.bar.set_postfix_str(note, refresh=False)
            self.bar.update(done - self.bar.n)
            return
        now = time.monotonic()
        if now - self.started >= self.delay and (now - self.last_line >= self.interval or done >= self.total):
            self._line(now)

    def _line(self, now: float) -> None:
        unit = f" {self.unit}" if self.unit else ""
        pct = f" ({100 * self.done / self.total:.0f} %)" if self.total else ""
        note = f" {self.note}" if self.note else ""
        print(f"{self.desc}: {_fmt(self.done)}/{_fmt(self.total)}{unit}{pct}{note}", file=self.stream, flush=True)
        self.last_line = now
        self.lines += 1

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        elif self.show and self.lines and self.done < self.total:
            self._line(time.monotonic())  # where it stopped (an interruption, a failure)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def task(total: float, desc: str, unit: str = "", delay: float = 0.0, interval: float = 1.0,
         show: bool | None = None) -> Progress:
    """A :class:`Progress` shown as :func:`configure` says (``show`` overrides it: a command's own
    ``--no-progress``); ``delay``: shown only once the task has lasted that long [s]; ``interval``: the
    least time between two plain lines [s]."""
    return Progress(total, desc, unit, delay=delay, interval=interval, show=show)
