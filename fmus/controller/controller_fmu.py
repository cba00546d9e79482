"""Controller FMU: the SARC-family controller of :mod:`fmus.controller.block` (``law`` selects the law)."""
from fmus.adapter import BlockSlave
from fmus.controller.block import Controller as ControllerCore


class Controller(BlockSlave):
    CORE = ControllerCore
