"""Where a component's FMU file is, and the one extraction per file and process of FMUs and .ssp archives.

Extractions are kept for the life of the process (removed at exit) and reused by every later run on the
same file (path, modification time, size): a sweep extracts each FMU once. An archive is a file from
anyone: of an .ssp only the FMUs its system refers to are extracted, and neither kind is unpacked when
what it would write exceeds MAX_EXTRACTED_BYTES (a few-MB zip bomb expands to GBs).
"""
from __future__ import annotations

import atexit
import shutil
import tempfile
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path, PurePosixPath

from orchestrate.ssp import Component, SSPError, SystemStructure

__all__ = ["MAX_EXTRACTED_BYTES", "ArchiveTooLargeError", "extract_fmu", "extract_ssp", "resolve_source"]

#: the most one archive may write when unpacked (declared sizes: zipfile refuses a member that inflates
#: past its declared size, by its CRC check); our FMUs take 8 MB, a large third-party one a few hundred
MAX_EXTRACTED_BYTES = 2 << 30

_EXTRACTED: dict[tuple, Path] = {}
_ROOT: list[Path] = []


class ArchiveTooLargeError(SSPError):
    """An archive that would write more than MAX_EXTRACTED_BYTES (a configuration problem: nothing ran)."""


def _check_size(path: Path, infos: Iterable[zipfile.ZipInfo]) -> None:
    total = sum(i.file_size for i in infos)
    if total > MAX_EXTRACTED_BYTES:
        raise ArchiveTooLargeError(str(path), [
            f"unpacking it would write {total / 2**20:.0f} MiB: allowed at most "
            f"{MAX_EXTRACTED_BYTES / 2**20:.0f} MiB (MAX_EXTRACTED_BYTES)"])


def _extracted(path: Path, unpack, extra: tuple = ()) -> Path:
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size, *extra)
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

    def unpack(src: Path, dest: Path) -> None:
        with zipfile.ZipFile(src) as zf:
            _check_size(src, zf.infolist())
        extract(str(src), unzipdir=str(dest))

    return str(_extracted(path, unpack))


def extract_ssp(path: Path, sources: Iterable[str]) -> Path:
    """The folder the .ssp archive ``path`` is extracted into: only the members named by ``sources`` (the
    system's relative component sources) that the archive holds; the others are never written."""
    wanted = sorted({str(PurePosixPath(s)) for s in sources if s and not PurePosixPath(s).is_absolute()})

    def unpack(src: Path, dest: Path) -> None:
        try:
            with zipfile.ZipFile(src) as zf:
                names = set(zf.namelist())
                members = [zf.getinfo(m) for m in wanted if m in names and ".." not in PurePosixPath(m).parts]
                _check_size(src, members)
                for m in members:
                    zf.extract(m, dest)
        except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError) as e:
            raise SSPError(str(src), [f"not a readable SSP (zip) archive: {e}"]) from None

    return _extracted(path, unpack, tuple(wanted))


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
