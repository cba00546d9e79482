"""Plant FMU: the core ``LinearMotor`` of :mod:`fmus.plant.model`, through :class:`fmus.fmi.slave.BlockSlave`."""
from fmus.fmi.slave import BlockSlave
from fmus.plant import model


class Plant(BlockSlave):
    CORE = model.LinearMotor
