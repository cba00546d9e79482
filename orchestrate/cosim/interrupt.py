"""Stopping on SIGINT or SIGTERM: a run in progress stops between two steps, never inside a component's call.

Python runs a signal handler in the main thread at the next bytecode, which during a step is often inside a
Python FMU's own code: an exception raised there is that FMU's failure (it answers the call with an error
status) and the run would blame a component that did nothing wrong. So while a run is in progress
(:func:`run_scope`) the handler only records the signal; the master checks between phases and at the top
of every step, and stops with the rows recorded so far and a failure record of component ``master``
("interrupted at t = …"). Outside a run the handler raises :class:`Interrupted` at once, so the process
unwinds normally (``finally`` blocks, ``atexit`` cleanup of the FMU extractions) instead of dying.

:func:`stopping_on` installs the handler (the command line does, for SIGINT and SIGTERM, around every
command). A run in the main thread also installs it for SIGINT while it runs if nobody else has replaced
Python's default Ctrl-C handler; SIGTERM keeps whatever the embedding program chose.
"""
from __future__ import annotations

import ctypes
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["Interrupted", "pending", "pending_flag", "run_scope", "stopping_on"]

#: signals received while a run is in progress, oldest first; the master's loop reads it at every step
pending: list[int] = []
#: 1 while :data:`pending` is not empty: what the compiled loop (:mod:`orchestrate.cosim.compiled`) reads
pending_flag = ctypes.c_int32(0)
_runs = [0]


class Interrupted(Exception):
    """A signal stopped the program (outside a run) or a run (inside the master)."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"interrupted by {self.name}")

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_status(self) -> int:
        """The shell's status for a process ended by this signal: 128 + its number (130, 143)."""
        return 128 + self.signum


def _handler(signum: int, frame: object) -> None:
    if _runs[0]:
        pending.append(signum)
        pending_flag.value = 1
    else:
        raise Interrupted(signum)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def stopping_on(*signums: int) -> Iterator[None]:
    """Within the block, ``signums`` stop a run in progress between steps, else raise :class:`Interrupted`.
    Only the main thread can handle signals; elsewhere this does nothing. The previous handlers return after."""
    if not _in_main_thread():
        yield
        return
    before = {s: signal.signal(s, _handler) for s in signums}
    try:
        yield
    finally:
        for s, h in before.items():
            signal.signal(s, h)


@contextmanager
def run_scope() -> Iterator[list[int]]:
    """The extent of one run: signals received are recorded in the list yielded (:data:`pending`)."""
    own = _in_main_thread() and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    before = signal.signal(signal.SIGINT, _handler) if own else None
    if _runs[0] == 0:
        pending.clear()
        pending_flag.value = 0
    _runs[0] += 1
    try:
        yield pending
    finally:
        _runs[0] -= 1
        if own:
            signal.signal(signal.SIGINT, before)
