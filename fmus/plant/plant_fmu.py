"""Plant FMU: the core ``LinearMotor`` of :mod:`fmus.plant.model`, through :class:`fmus.adapter.BlockSlave`."""
from fmus import adapter
from fmus.plant import model


class Plant(adapter.BlockSlave):
    CORE = model.LinearMotor
