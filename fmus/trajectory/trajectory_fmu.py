"""Trajectory FMU: the reference generator of :mod:`fmus.trajectory.profiles`."""
from fmus.adapter import BlockSlave
from fmus.trajectory.profiles import Trajectory as TrajectoryCore


class Trajectory(BlockSlave):
    CORE = TrajectoryCore
