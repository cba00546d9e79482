"""Where a component's FMU file is, and the one extraction per file and process of FMUs and .ssp archives.

Extractions are kept for the life of the process (removed at exit) and reused by every later run on the
same file (path, modification time, size): a sweep extracts each FMU once.
"""
from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

from orchestrate.ssp import Component, SystemStructure

__all__ = ["extract_fmu", "extract_ssp", "resolve_source"]

_EXTRACTED: dict[tuple, Path] = {}
_ROOT: list[Path] = []


def _extracted(path: Path, unpack) -> Path:
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _EXTRACTED:
        if not _ROOT:
            _ROOT.append(Path(tempfile.mkdtemp(prefix="sarc_fmus_")))
            atexit.register(shutil.rmtree, _ROOT[0], True)
        dest = _ROOT[0] / f"{len(_EXTRACTED)}_{path.stem}"
        unpack(path, dest)
        _EXTRACTED[key] = dest
    return _EXTRACTED[key]


def extract_fmu(path: Path) -> str:
    """The folder ``path`` (an FMU) is extracted into, as fmpy's ``FMU2Slave`` takes it."""
    from fmpy import extract

    return str(_extracted(path, lambda src, dest: extract(str(src), unzipdir=str(dest))))


def extract_ssp(path: Path) -> Path:
    """The folder the .ssp archive ``path`` is extracted into (its FMUs are found there)."""
    return _extracted(path, lambda src, dest: shutil.unpack_archive(str(src), str(dest), "zip"))


def resolve_source(system: SystemStructure, comp: Component, fmu_dir: Path | None,
                   ssp_root: Path | None = None) -> Path | None:
    """The FMU file of ``comp``, or None: an absolute source as is; inside an .ssp archive (no
    ``system.base``) under ``ssp_root``; else next to the .ssd, then by file name in ``fmu_dir``."""
    src = comp.source or ""
    p = Path(src)
    if p.is_absolute():
        return p if p.exists() else None
    if system.base is None:
        q = ssp_root / src if ssp_root is not None else None
        return q if q is not None and q.exists() else None
    for cand in (system.base / src, (fmu_dir / p.name) if fmu_dir else None):
        if cand is not None and cand.exists():
            return cand
    return None
