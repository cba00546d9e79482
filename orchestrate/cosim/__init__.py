"""The co-simulation master along its phases: check and plan, instantiate, set parameters, initialize,
step, terminate and free.

``types`` (errors, Signal, RunConfig, Result), ``files`` (finding and extracting FMUs and .ssp
archives), ``components`` (the component protocol and its FMU and core backends), ``checks`` (every
configuration problem at once), ``plan`` (order, exchange layout, recorded columns, signal events),
``recorder`` (in memory or streamed in windows), ``interrupt`` (SIGINT/SIGTERM stop a run between steps),
``master`` (the loop, and its Python stepper), ``compiled`` (the compiled stepper of a plan of FMUs, over
``loop.c``).
"""
from orchestrate.cosim.components import (Binding, Component, CoreComponent, FmiLogger, FmuComponent, Interface,
                                           block_interface, make_component, read_interface)
from orchestrate.cosim.files import extract_fmu, extract_ssp, resolve_source
from orchestrate.cosim.interrupt import Interrupted, stopping_on
from orchestrate.cosim.master import Master
from orchestrate.cosim.plan import Plan, RateGrid, build_plan, rate_grid
from orchestrate.cosim.recorder import Recorder
from orchestrate.cosim.types import ConfigurationError, Result, RunConfig, Signal, SimulationError

__all__ = ["Binding", "Component", "ConfigurationError", "CoreComponent", "FmiLogger", "FmuComponent", "Interface",
           "Interrupted", "Master", "Plan", "RateGrid", "Recorder", "Result", "RunConfig", "Signal", "SimulationError",
           "block_interface", "build_plan", "extract_fmu", "rate_grid", "extract_ssp", "make_component", "read_interface",
           "resolve_source", "stopping_on"]
