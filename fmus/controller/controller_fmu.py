"""Controller FMU: the core ``Controller`` of :mod:`fmus.controller.block`, through :class:`fmus.adapter.BlockSlave`."""
from fmus import adapter
from fmus.controller import block


class Controller(adapter.BlockSlave):
    CORE = block.Controller
