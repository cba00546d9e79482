"""What the native launcher asks of Python at ``fmi2Instantiate``: the model's slave, or why there is none.

The launcher (``fmubuild/native/launcher.c``) imports this module from the FMU's own copy of the
package, after putting the FMU's ``resources/`` folder on ``sys.path``, and calls :func:`instantiate`.
It imports only the standard library, so that it loads and names the cause even when the FMU's other
modules or the interpreter do not fit (an unsupported Python, an FMU not unzipped whole).
"""
from __future__ import annotations

import importlib
import sys

__all__ = ["SUPPORTED", "instantiate", "problem"]

#: the CPython versions the FMUs' code and their compiled kernels run on (first, last)
SUPPORTED = ((3, 10), (3, 13))


def _here() -> str:
    return "Python %d.%d (%s)" % (sys.version_info[0], sys.version_info[1], sys.executable or sys.prefix)


def problem(exc: BaseException) -> str:
    """Why the FMU's Python code does not load here, and the remedy, for the exception it raised."""
    here = _here()
    if not SUPPORTED[0] <= sys.version_info[:2] <= SUPPORTED[1]:
        return ("this FMU runs on CPython %d.%d to %d.%d; the host runs %s. Remedy: load it from a host running "
                "Python %d.%d to %d.%d." % (*SUPPORTED[0], *SUPPORTED[1], here, *SUPPORTED[0], *SUPPORTED[1]))
    cause = "%s: %s" % (type(exc).__name__, exc)
    if isinstance(exc, ImportError):
        remedy = ("the module is part of the FMU or of the standard library: check that the FMU was unzipped "
                  "whole and that %s has its standard library" % here)
    else:
        remedy = "check the FMU's parameters and resources, or report this line with the FMU"
    return "the FMU's Python code does not load in %s: %s. Remedy: %s." % (here, cause, remedy)


def instantiate(script: str, model: str, kwargs: dict) -> tuple[object, str | None]:
    """``(slave, None)``: the class ``model`` of module ``script`` called with ``kwargs`` (pythonfmu's
    ``instance_name``, ``resources``, ``visible``); or ``(None, message)`` with :func:`problem`'s text."""
    try:
        cls = getattr(importlib.import_module(script), model)
        return cls(**kwargs), None
    except Exception as exc:  # noqa: BLE001 - reported to the host as the cause of a NULL instance
        return None, problem(exc)
