"""Signal FMU: the piecewise-constant source of :mod:`fmus.signal.source`, through :class:`fmus.fmi.slave.BlockSlave`."""
from fmus.fmi.slave import BlockSlave
from fmus.signal import source


class Signal(BlockSlave):
    CORE = source.SignalSource
