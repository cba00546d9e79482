"""Where a component's FMU file is, and the one extraction per file and process of FMUs and .ssp archives.

Extractions are kept for the life of the process (removed at exit) and reused by every later run on the
same file (path, modification time, size): a sweep extracts each FMU once. Each process's folder holds a
lock file the process keeps locked until it ends; the folders of processes killed before their exit
cleanup (kill -9) are removed by the next process that extracts, never a live one's. An archive is a file from
anyone: of an .ssp only the FMUs its system refers to are extracted, and neither kind is unpacked when
what it would write exceeds MAX_EXTRACTED_BYTES (a few-MB zip bomb expands to GBs).

The project's own FMUs are found in :func:`fmubuild.default_fmu_dir` (``$SARC_FMU_DIR``, a checkout's
``dist/fmus``, else the user cache folder of an installed package). An installed package that has none
there builds them on first use, once per version, under a lock that other processes (sweep workers)
wait on; nothing is ever written into the installed package.
"""
from __future__ import annotations

import atexit
import fcntl
import logging
import os
import shutil
import tempfile
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path, PurePosixPath

from orchestrate.ssp import Component, SSPError, SystemStructure

__all__ = ["MAX_EXTRACTED_BYTES", "ArchiveTooLargeError", "FmusNotBuiltError", "build_on_first_use", "extract_fmu",
           "extract_ssp", "resolve_source"]

#: the most one archive may write when unpacked (declared sizes: zipfile refuses a member that inflates
#: past its declared size, by its CRC check); our FMUs take 8 MB, a large third-party one a few hundred
MAX_EXTRACTED_BYTES = 2 << 30

_EXTRACTED: dict[tuple, Path] = {}
_ROOT: list[Path] = []
_LOCK_FD: list[int] = []
#: the extraction folders, ``$TMPDIR/sarc_fmus_XXXXXXXX``, each with a lock file its process holds
_PREFIX = "sarc_fmus_"
_LOCK = ".owner.lock"
log = logging.getLogger("orchestrate")


class ArchiveTooLargeError(SSPError):
    """An archive that would write more than MAX_EXTRACTED_BYTES (a configuration problem: nothing ran)."""


class FmusNotBuiltError(SSPError):
    """The project's FMUs are missing from the cache folder and could not be built there."""


def _missing(folder: Path) -> list[str]:
    from fmus.registry import FMUS

    return [name for name in FMUS if not (folder / f"{name}.fmu").is_file()]


def build_on_first_use(folder: Path) -> bool:
    """Build the project's FMUs into ``folder`` unless they are all there; whether it built them.

    Only for the default folder of an installed package (a checkout's is ``make fmus``'s, and a folder
    the user names is theirs). The FMUs are built into a folder beside it and moved in one by one, under a
    lock: a concurrent process waits and then finds them all.
    """
    from fmubuild import CHECKOUT, FMU_DIR_VARIABLE, installed_fmu_dir

    folder = Path(folder)
    if CHECKOUT is not None or os.environ.get(FMU_DIR_VARIABLE) or folder != installed_fmu_dir():
        return False
    if not _missing(folder):
        return False
    from fmubuild.build import FmuBuildError, build_isolated

    folder.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder.parent / f"{folder.name}.lock", os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        if not _missing(folder):
            return False  # another process built them while this one waited
        from fmubuild import runtime

        try:
            runtime.unpacked()
            carried = ""
        except runtime.RuntimeUnavailable:
            carried = ("; without the Python runtime that hosts without Python need: `orchestrate build --runtime` "
                       "adds it")
        log.warning("building the FMUs into %s (once for this version of sarc-fmi, seconds to minutes; "
                    "$%s names another folder%s)", folder, FMU_DIR_VARIABLE, carried)
        with tempfile.TemporaryDirectory(prefix=f".{folder.name}.", dir=folder.parent) as tmp:
            try:
                built = build_isolated(Path(tmp))
            except FmuBuildError as exc:
                raise FmusNotBuiltError(str(folder), [f"building the FMUs on first use failed: {exc}",
                                                      "`orchestrate build` retries; "
                                                      f"${FMU_DIR_VARIABLE} names a folder of built FMUs"]) from None
            folder.mkdir(exist_ok=True)
            for path in built:
                os.replace(path, folder / path.name)
        return True
    finally:
        os.close(fd)


def _check_size(path: Path, infos: Iterable[zipfile.ZipInfo]) -> None:
    total = sum(i.file_size for i in infos)
    if total > MAX_EXTRACTED_BYTES:
        raise ArchiveTooLargeError(str(path), [
            f"unpacking it would write {total / 2**20:.0f} MiB: allowed at most "
            f"{MAX_EXTRACTED_BYTES / 2**20:.0f} MiB (MAX_EXTRACTED_BYTES)"])


def _remove_stale(parent: Path) -> None:
    """Remove the extraction folders of processes that died without their exit cleanup (kill -9): a folder
    whose lock file no process holds. A live process holds its folder's lock from the folder's creation to
    its exit (a child forked from it too), so no live run's extractions are touched; a folder without a
    lock file (being created this instant, or made by another program) is left alone."""
    for folder in parent.glob(f"{_PREFIX}*"):
        lock = folder / _LOCK
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CLOEXEC)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            continue  # held: a live process's
        finally:
            os.close(fd)
        log.info("removing %s, the FMU extractions of a process that has ended", folder)
        shutil.rmtree(folder, ignore_errors=True)


def _make_root() -> Path:
    root = Path(tempfile.mkdtemp(prefix=_PREFIX))
    fd = os.open(root / _LOCK, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX)  # held for the life of the process: the file descriptor stays open
    _LOCK_FD.append(fd)
    atexit.register(shutil.rmtree, root, True)
    _remove_stale(root.parent)
    return root


def _extracted(path: Path, unpack, extra: tuple = ()) -> Path:
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size, *extra)
    if key not in _EXTRACTED:
        if not _ROOT:
            _ROOT.append(_make_root())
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
    if fmu_dir is not None and build_on_first_use(fmu_dir) and (fmu_dir / p.name).exists():
        return fmu_dir / p.name
    return None
