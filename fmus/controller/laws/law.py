"""The interface of a control law (see :class:`Law`) and the diagnostic ports laws share.

A law declares (see :class:`Law`): parameters ``PARAMS`` (unprefixed; the controller exposes them as
``<law>.<name>``), the diagnostic outputs ``OUTPUTS`` it writes, ``design(params, common, h)`` (its GUUB
design report, or None), ``reset()``, and the sample split in two (see :mod:`fmus.controller.block`):

* ``output(io, h_prev) -> u_c``: the law at the current sample, from its state and the inputs; ``io`` is
  the controller block: the law reads the sample (``io.x_meas``, ``io.v_meas`` — the velocity the
  controller uses —, ``io.x_d``, ``io.v_d``, ``io.a_d`` and the estimator inputs), writes its diagnostic
  outputs (``io.z1``, ``io.z2``, ``io.theta_hat_1`` …) and returns the voltage demand before the software
  limit. It changes no state: called again with other inputs it gives the command for those. What the
  advance needs of the sample it keeps in ``self._pend``. ``h_prev`` is the length of the interval that
  ended at this sample (None at the first one);
* ``advance(io, h)``: the state update over [t_k, t_k + h) from the sample the last ``output`` computed.

The controller FMU has one variable per diagnostic name, whatever the law, so laws that share a name
share its :class:`Port` (the ones below).
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

from fmus.common.contract import Param, Port
from fmus.controller.guub import DesignReport

__all__ = ["Law", "THETA_HAT", "Z1", "Z2"]

Z1 = Port("z1", "m", "position tracking error x_meas - x_d")
Z2 = Port("z2", "m/s", "second error variable of the law (velocity discrepancy)")
THETA_HAT = (
    Port("theta_hat_1", "", "first adapted parameter of the law (law-dependent unit)"),
    Port("theta_hat_2", "", "second adapted parameter of the law (law-dependent unit)"),
    Port("theta_hat_3", "", "third adapted parameter of the law (law-dependent unit)"),
    Port("theta_hat_4", "", "fourth adapted parameter of the law (law-dependent unit)"),
)


class Law:
    NAME: ClassVar[str] = ""
    DESCRIPTION: ClassVar[str] = ""
    PARAMS: ClassVar[tuple[Param, ...]] = ()
    #: the diagnostic outputs this law writes on the controller
    OUTPUTS: ClassVar[tuple[Port, ...]] = ()

    def __init__(self, cfg: dict, common):
        #: this law's validated parameters, unprefixed names
        self.p = cfg
        #: the controller's shared configuration (m, Kf, u_limit, ...)
        self.common = common
        self.reset()

    @classmethod
    def validate(cls, p: dict, common: dict) -> None:
        """Cross-parameter checks beyond the bounded families (which check themselves); raise
        ParameterError naming ``<law>.<param>``."""

    #: diagnostic output -> (lower, upper) parameter of the box its projection keeps it in
    BOUNDS: ClassVar[Mapping[str, tuple[str, str]]] = {}

    @classmethod
    def bounds(cls, params: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
        """``{output: (lo, hi)}`` of the projected diagnostic outputs under the law's own (unprefixed)
        parameters (see :meth:`fmus.common.contract.Block.output_bounds`)."""
        return {out: (params[lo], params[hi]) for out, (lo, hi) in cls.BOUNDS.items()}

    @classmethod
    def design(cls, params: Mapping[str, Any], common: Mapping[str, Any],
               h: float | None = None) -> DesignReport | None:
        """The law's GUUB design report from its own (unprefixed) parameters and the controller's common
        ones (``m``, ``Kf``, ``u_limit``), at sampling period ``h`` when given; None for a law without
        design constraints."""
        return None

    def reset(self) -> None:
        pass

    def output(self, io, h_prev: float | None) -> float:  # pragma: no cover - interface
        raise NotImplementedError

    def advance(self, io, h: float) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def warnings(self, h: float) -> list[str]:
        """Human-readable initialization warnings at sampling period ``h`` (for the FMI logger)."""
        return []
