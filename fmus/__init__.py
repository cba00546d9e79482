"""What runs inside an FMU (pure cores without FMI imports, the pythonfmu adapter) and the FMU registry.

:mod:`fmubuild` (host side) builds the FMUs; each one carries only the modules of this package that its
core and the adapter import, under a package name of its own (``fmus_<hash of its sources>``, see
:mod:`fmubuild.rename`): FMUs loaded into one Python process never share a module.
"""
from __future__ import annotations

__all__ = ["KERNELS"]
__version__ = "0.1.0"

#: pure-Python modules that ``orchestrate build`` (fmubuild.build.compile_kernels) compiles with Cython into C
#: extensions next to their source
KERNELS = ("plant/rk4.py", "common/filters.py", "estimator/methods/rls.py")


def _stale_kernels(root=None) -> list[str]:
    """Kernel modules whose compiled extension is older than their source.

    Python imports the extension in preference to the .py, so an edited kernel would otherwise run its
    old compiled version silently until ``orchestrate build``. (Extracted FMUs give every file the same
    time, hence the tolerance; an FMU carries only the kernels its core uses.)
    """
    from importlib.machinery import EXTENSION_SUFFIXES
    from pathlib import Path

    here = Path(root or Path(__file__).parent)
    stale = []
    for rel in KERNELS:
        src = here / rel
        # the extension this interpreter imports: the first found of its own ABI's, the stable ABI's, ...
        ext = next((e for e in (src.with_name(src.stem + s) for s in EXTENSION_SUFFIXES) if e.exists()), None)
        if ext is not None and src.exists() and ext.stat().st_mtime + 2.0 < src.stat().st_mtime:
            stale.append(rel)
    return stale


_STALE = _stale_kernels()
if _STALE:
    import logging

    logging.getLogger(__name__).warning(
        "compiled kernels older than their source: %s; they run the old code until `orchestrate build` "
        "(or `make fmus`) recompiles them", ", ".join(_STALE))
