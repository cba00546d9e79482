"""The package's optional parts (pip extras) and the one-line error when one is missing.

``pip install sarc-fmi`` installs what runs, builds and plots scenarios; the heavy parts are extras:
``[tune]`` (optuna), ``[dask]`` (dask and distributed, for sweeps), ``[libcosim]`` (libcosimpy),
``[ecos]`` (ecospy) and ``[test]``. A command that needs an extra that is not installed stops before it
starts with :class:`MissingExtraError`, whose message names the ``pip install`` to run.
"""
from __future__ import annotations

import importlib.util

__all__ = ["EXTRAS", "MissingExtraError", "require"]

#: extra -> the modules it installs, as imported
EXTRAS: dict[str, tuple[str, ...]] = {
    "tune": ("optuna",),
    "dask": ("dask", "distributed"),
    "libcosim": ("libcosimpy",),
    "ecos": ("ecospy",),
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra that installs it."""

    def __init__(self, feature: str, module: str, extra: str):
        self.feature, self.module, self.extra = feature, module, extra
        super().__init__(f"{feature} needs {module}, which is not installed: pip install 'sarc-fmi[{extra}]'",
                         name=module)


def require(extra: str, feature: str) -> None:
    """Raise :class:`MissingExtraError` for ``feature`` (what the user asked for, e.g. ``orchestrate tune``)
    unless every module of ``extra`` can be imported."""
    for module in EXTRAS[extra]:
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):  # a parent package that cannot be imported, or no spec
            found = False
        if not found:
            raise MissingExtraError(feature, module, extra)
