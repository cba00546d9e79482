"""Control laws of the controller block, one module per law; ``LAWS`` maps the ``law`` parameter to it.

Interface of a law (see :class:`Law`): parameters ``PARAMS`` (unprefixed; the controller exposes them as
``<law>.<name>``), ``reset()`` and ``update(io, h) -> u_c``. ``io`` is the controller block: the law reads
the sample (``io.x_meas``, ``io.v_meas`` — the velocity the controller uses —, ``io.x_d``, ``io.v_d``,
``io.a_d`` and the estimator inputs) and may write the diagnostic outputs (``io.z1``, ``io.z2``,
``io.theta_hat_1`` …). It returns the voltage demand before the software limit.
"""
from __future__ import annotations

from typing import ClassVar

from fmus.common.block import Param


class Law:
    NAME: ClassVar[str] = ""
    DESCRIPTION: ClassVar[str] = ""
    PARAMS: ClassVar[tuple[Param, ...]] = ()

    def __init__(self, cfg: dict, common):
        #: this law's validated parameters, unprefixed names
        self.p = cfg
        #: the controller's shared configuration (m, Kf, u_limit, ...)
        self.common = common
        self.reset()

    @classmethod
    def validate(cls, p: dict, common: dict) -> None:
        """Cross-parameter checks; raise ParameterError naming ``<law>.<param>``."""

    def reset(self) -> None:
        pass

    def update(self, io, h: float) -> float:  # pragma: no cover - interface
        raise NotImplementedError

    def warnings(self, h: float) -> list[str]:
        """Human-readable initialization warnings at sampling period ``h`` (for the FMI logger)."""
        return []


from fmus.controller.laws.pid import Pid  # noqa: E402
from fmus.controller.laws.sarc import Sarc  # noqa: E402
from fmus.controller.laws.sdcarc import Sdcarc  # noqa: E402
from fmus.controller.laws.darc import Darc  # noqa: E402
from fmus.controller.laws.sarc_um import SarcUm  # noqa: E402
from fmus.controller.laws.lugre_arc import LugreArc  # noqa: E402

LAWS: dict[str, type[Law]] = {cls.NAME: cls for cls in (Pid, Sarc, Sdcarc, Darc, SarcUm, LugreArc)}
