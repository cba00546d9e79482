"""Signal FMU: the piecewise-constant source of :mod:`fmus.signal.source`, through :class:`fmus.adapter.BlockSlave`."""
from fmus import adapter
from fmus.signal import source


class Signal(adapter.BlockSlave):
    CORE = source.SignalSource
