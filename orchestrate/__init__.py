"""SARC-FMI host side: the co-simulation master, scenarios and tools. The public Python API is
:mod:`orchestrate.api`, re-exported here (``import orchestrate as sarc; sarc.simulate(...)``).

``__version__`` is the package's version, written once in :mod:`fmus` (the FMUs carry it too) and read
from there by the build's metadata (``importlib.metadata.version("sarc-fmi")`` gives the same)."""
from fmus import __version__  # noqa: F401 - the one version of the package
from orchestrate.api import *  # noqa: F401,F403 - the public API
from orchestrate.api import __all__  # noqa: F401
