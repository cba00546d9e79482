"""Everything that ends up inside an FMU: pure cores (no FMI imports) plus thin pythonfmu adapters.

This package is bundled, byte-identical, into every FMU built by :mod:`fmus.build`; all Python FMUs
loaded in one process share one interpreter and module cache, so the copies must never differ.
"""
__version__ = "0.1.0"

#: pure-Python modules that ``orchestrate build`` (fmus.build.compile_kernels) compiles with Cython into C
#: extensions next to their source
KERNELS = ("plant/rk4.py", "common/filters.py", "estimator/methods/rls.py")


def _stale_kernels(root=None) -> list[str]:
    """Kernel modules whose compiled extension is older than their source.

    Python imports the extension in preference to the .py, so an edited kernel would otherwise run its
    old compiled version silently until ``orchestrate build``. (Extracted FMUs give every file the same
    time, hence the tolerance.)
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
