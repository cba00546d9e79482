"""Trajectory FMU: the core ``Trajectory`` of :mod:`fmus.trajectory.profiles`, through :class:`fmus.adapter.BlockSlave`."""
from fmus import adapter
from fmus.trajectory import profiles


class Trajectory(adapter.BlockSlave):
    CORE = profiles.Trajectory
