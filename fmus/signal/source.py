"""Piecewise-constant signal source: the portable form of a scenario's input schedule.

Our master applies ``[[signals]]`` of a scenario directly to unconnected inputs; an exported SSP
(``orchestrate export``) carries each of them as one of these components instead, so that any SSP tool
reproduces the same disturbance.
"""
from __future__ import annotations

import bisect
import math

from fmus.common.contract import Block, Param, ParameterError, Port


def parse_schedule(text: str) -> tuple[list[float], list[float]]:
    """``"t0:v0 t1:v1 ..."`` (times non-decreasing) -> (times, values)."""
    times, values = [], []
    for item in text.replace(",", " ").replace(";", " ").split():
        t, sep, v = item.partition(":")
        if not sep:
            raise ValueError(f"entry {item!r} is not 'time:value'")
        times.append(float(t))
        values.append(float(v))
    if not times:
        raise ValueError("empty schedule")
    if any(not math.isfinite(t) for t in times) or any(b < a for a, b in zip(times, times[1:])):
        raise ValueError("times must be finite and non-decreasing")
    return times, values


def format_schedule(times, values) -> str:
    return " ".join(f"{t!r}:{v!r}" for t, v in zip(times, values))


class SignalSource(Block):
    """y(t) = value[i] for times[i] <= t < times[i+1]; 0 before the first time."""

    PARAMS = (
        Param("schedule", "0:0", description="piecewise-constant schedule 'time:value time:value ...' "
              "(times in s, non-decreasing)"),
    )
    OUTPUTS = (Port("y", "", "scheduled value"),)
    FEEDTHROUGH = False

    def validate(self, p: dict) -> None:
        try:
            parse_schedule(p["schedule"])
        except ValueError as e:
            raise ParameterError("schedule", p["schedule"], f"'time:value ...' pairs: {e}") from None

    def initialize(self, t0: float) -> None:
        self._times, self._values = parse_schedule(self.cfg.schedule)
        self._publish(t0)

    def step(self, t: float, h: float) -> None:
        self._publish(t + h)

    def _publish(self, t: float) -> None:
        i = bisect.bisect_right(self._times, t + 1e-12) - 1
        self.y = 0.0 if i < 0 else self._values[i]
