"""Estimator FMU: online parameter estimation and batch mass m* of :mod:`fmus.estimator.block`."""
from fmus.fmi.slave import BlockSlave
from fmus.estimator.block import Estimator as EstimatorCore


class Estimator(BlockSlave):
    CORE = EstimatorCore
