"""Plant FMU: the linear-motor stage of :mod:`fmus.plant.model`."""
from fmus.adapter import BlockSlave
from fmus.plant.model import LinearMotor


class Plant(BlockSlave):
    CORE = LinearMotor
