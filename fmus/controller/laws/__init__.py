"""Control laws of the controller block, one module per law; ``LAWS`` maps the ``law`` parameter to its
class. The interface every law implements is :class:`fmus.controller.laws.law.Law`."""
from __future__ import annotations

from fmus.controller.laws.darc import Darc
from fmus.controller.laws.law import THETA_HAT, Z1, Z2, Law
from fmus.controller.laws.lugre_arc import LugreArc
from fmus.controller.laws.pid import Pid
from fmus.controller.laws.sarc import Sarc
from fmus.controller.laws.sarc_um import SarcUm
from fmus.controller.laws.sdcarc import Sdcarc

__all__ = ["LAWS", "Law", "THETA_HAT", "Z1", "Z2"]

LAWS: dict[str, type[Law]] = {cls.NAME: cls for cls in (Pid, Sarc, Sdcarc, Darc, SarcUm, LugreArc)}
