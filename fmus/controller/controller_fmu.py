"""Controller FMU: the core ``Controller`` of :mod:`fmus.controller.block`, through :class:`fmus.fmi.slave.BlockSlave`."""
from fmus.fmi.slave import BlockSlave
from fmus.controller import block


class Controller(BlockSlave):
    CORE = block.Controller
