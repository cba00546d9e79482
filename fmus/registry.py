"""The FMUs this project builds and the core each one wraps: read by the build and by the master.

An FMU is its core plus the generic adapter; nothing else distinguishes one from another, so this table
is the only place that names them: :mod:`fmubuild.build` generates each FMU's adapter script from it.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

__all__ = ["FmuEntry", "FMUS", "core_class"]


@dataclass(frozen=True)
class FmuEntry:
    """One FMU: its model name (also the file stem, ``Plant.fmu``) and its core (``module:Class``)."""

    name: str
    core: str

    def core_class(self) -> type:
        module, cls = self.core.split(":")
        return getattr(importlib.import_module(module), cls)


FMUS: dict[str, FmuEntry] = {e.name: e for e in (
    FmuEntry("Plant", "fmus.plant.model:LinearMotor"),
    FmuEntry("Trajectory", "fmus.trajectory.profiles:Trajectory"),
    FmuEntry("Controller", "fmus.controller.block:Controller"),
    FmuEntry("Estimator", "fmus.estimator.block:Estimator"),
    FmuEntry("Signal", "fmus.signal.source:SignalSource"),
)}


def core_class(name: str) -> type:
    """The core class of our FMU ``name``; ``KeyError`` for a model that is not one of ours."""
    return FMUS[name].core_class()
