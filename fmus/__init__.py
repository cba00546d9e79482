"""What runs inside an FMU (pure cores without FMI imports, the pythonfmu adapter) and the FMU registry.

:mod:`fmubuild` (host side) builds the FMUs; each one carries only the modules of this package that its
core and the adapter import. All Python FMUs loaded in one process share one interpreter and module
cache, so the modules of one build are byte-identical in every FMU that carries them, and
:func:`extend_package` lets the FMUs loaded after the first find their own modules.
"""
from __future__ import annotations

import os
import sys

__all__ = ["KERNELS", "extend_package"]
__version__ = "0.1.0"

#: pure-Python modules that ``orchestrate build`` (fmubuild.build.compile_kernels) compiles with Cython into C
#: extensions next to their source
KERNELS = ("plant/rk4.py", "common/filters.py", "estimator/methods/rls.py")


def extend_package(script: str) -> None:
    """Add the ``fmus`` folder beside ``script`` (an FMU's resources) to this package's loaded (sub)packages.

    The first of our FMUs imported in a process provides ``fmus`` and every subpackage it imports; they
    hold only that FMU's modules. A later FMU's modules (another component, or a shared module the
    first one does not use) are found through their own folder once it is on the package paths.
    Modules already imported stay as they are: within one build they are identical.
    """
    root = os.path.join(os.path.dirname(os.path.abspath(script)), __name__)
    for name, module in list(sys.modules.items()):
        path = getattr(module, "__path__", None)
        if path is None or (name != __name__ and not name.startswith(__name__ + ".")):
            continue
        folder = os.path.join(root, *name.split(".")[1:])
        if os.path.isdir(folder) and folder not in path:
            path.append(folder)


def _stale_kernels(root=None) -> list[str]:
    """Kernel modules whose compiled extension is older than their source.

    Python imports the extension in preference to the .py, so an edited kernel would otherwise run its
    old compiled version silently until ``orchestrate build``. (Extracted FMUs give every file the same
    time, hence the tolerance; an FMU carries only the kernels its core uses.)
    """
    import sysconfig
    from pathlib import Path

    here, suffix = Path(root or Path(__file__).parent), sysconfig.get_config_var("EXT_SUFFIX")
    stale = []
    for rel in KERNELS:
        src = here / rel
        ext = src.with_name(src.stem + suffix)
        if ext.exists() and src.exists() and ext.stat().st_mtime + 2.0 < src.stat().st_mtime:
            stale.append(rel)
    return stale


_STALE = _stale_kernels()
if _STALE:
    import logging

    logging.getLogger(__name__).warning(
        "compiled kernels older than their source: %s; they run the old code until `orchestrate build` "
        "(or `make fmus`) recompiles them", ", ".join(_STALE))
