"""Trajectory FMU: the core ``Trajectory`` of :mod:`fmus.trajectory.profiles`, through :class:`fmus.fmi.slave.BlockSlave`."""
from fmus.fmi.slave import BlockSlave
from fmus.trajectory import profiles


class Trajectory(BlockSlave):
    CORE = profiles.Trajectory
