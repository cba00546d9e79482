"""SARC-FMI host side: the co-simulation master, scenarios and tools. The public Python API is
:mod:`orchestrate.api`, re-exported here (``import orchestrate as sarc; sarc.simulate(...)``)."""
from orchestrate.api import *  # noqa: F401,F403 - the public API
from orchestrate.api import __all__  # noqa: F401
