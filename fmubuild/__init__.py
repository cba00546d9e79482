"""Building the FMUs (host side, never shipped): :mod:`.build` (pythonfmu and the Cython kernels) and
:mod:`.launcher` (the C launcher for non-Python hosts, from ``native/``).

Where the build writes: in a source checkout (``pyproject.toml`` beside the packages, what ``make`` and
``pip install -e`` use) the checkout's ``build/`` and ``dist/fmus/``; in an installed package the user's
cache folder (:func:`platformdirs.user_cache_dir`, ``~/.cache/sarc-fmi`` on Linux), never the installed
package itself. ``SARC_FMU_DIR`` names the FMU folder in both cases.
"""
from __future__ import annotations

import functools
import hashlib
import os
import sys
from pathlib import Path

__all__ = ["CHECKOUT", "FMU_DIR_VARIABLE", "cache_root", "default_fmu_dir", "installed_fmu_dir", "work_dir"]

_ROOT = Path(__file__).resolve().parent.parent
#: the source checkout the packages are imported from, or None for an installed package
CHECKOUT: Path | None = _ROOT if (_ROOT / "pyproject.toml").is_file() and (_ROOT / "fmus").is_dir() else None
#: the environment variable naming the folder of the FMUs, overriding every default
FMU_DIR_VARIABLE = "SARC_FMU_DIR"
#: the source files an FMU build depends on, relative to the packages' folder (their hash names the
#: cache folder of an installed package's FMUs: an upgrade or edit builds anew, never reuses stale FMUs)
_BUILD_INPUTS = ("fmus", "fmubuild")


def cache_root() -> Path:
    """The user cache folder of an installed package (``$XDG_CACHE_HOME/sarc-fmi`` on Linux)."""
    import platformdirs

    return Path(platformdirs.user_cache_dir("sarc-fmi", appauthor=False))


def work_dir(name: str) -> Path:
    """The folder the build keeps ``name`` in (``runtime``, ``zig-cache``, ``ecos``): the checkout's
    ``build/NAME``, else ``NAME`` in :func:`cache_root`."""
    return CHECKOUT / "build" / name if CHECKOUT is not None else cache_root() / name


def _sources_tag() -> str:
    digest = hashlib.sha256()
    for pkg in _BUILD_INPUTS:
        for path in sorted((_ROOT / pkg).rglob("*")):
            if path.suffix in (".py", ".c", ".h") and "__pycache__" not in path.parts:
                digest.update(path.relative_to(_ROOT).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


@functools.lru_cache(maxsize=None)  # the sources do not change while a process runs
def installed_fmu_dir() -> Path:
    """Where an installed package builds its FMUs on first use: one folder per package version, build
    interpreter (the launcher is compiled against its headers) and hash of the FMUs' sources."""
    from fmus import __version__

    tag = f"{__version__}-cp{sys.version_info[0]}{sys.version_info[1]}-{_sources_tag()}"
    return cache_root() / "fmus" / tag


def default_fmu_dir() -> Path:
    """The folder of this project's FMUs: ``$SARC_FMU_DIR``, else the checkout's ``dist/fmus``, else
    :func:`installed_fmu_dir`."""
    if os.environ.get(FMU_DIR_VARIABLE):
        return Path(os.environ[FMU_DIR_VARIABLE])
    if CHECKOUT is not None:
        return CHECKOUT / "dist" / "fmus"
    return installed_fmu_dir()
