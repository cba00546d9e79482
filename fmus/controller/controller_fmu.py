"""Controller FMU: the core ``Controller`` of :mod:`fmus.controller.block`, through :class:`fmus.adapter.BlockSlave`."""
from fmus import adapter
from fmus.controller import block


class Controller(adapter.BlockSlave):
    CORE = block.Controller

    def __init__(self, **kwargs):  # must exist: see fmus.adapter (pythonfmu reference-count bug)
        super().__init__(**kwargs)
