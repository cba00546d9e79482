"""Output folders and files that stay whole: checked before a command runs, owned by one writer at a time,
appended in whole rows, and errors of the disk named as such.

* :func:`check_folder`: an ``--out`` that is a file, lies under a file or under ``/proc`` / ``/sys``, or
  cannot be created or written is refused before anything runs (a :class:`ConfigurationError`, exit 2).
* :func:`locked`: one command writes into a folder at a time. The lock is an ``flock`` on
  ``OUT/.orchestrate.lock``, which also records the holder's pid and command: the kernel releases it when
  the holder dies, however it dies (kill -9 included), so a stale lock file is simply taken over.
* :class:`RowFile`: rows are appended as whole lines, each batch in one write; a write the disk cannot
  take is cut back to the rows before it, so the file never ends in a cut row.
* :class:`OutputError`: writing failed (a full disk, a quota, a folder that became read-only); its message
  names the file, the folder's filesystem and the cause, not the component that happened to be running;
  :func:`writing_to` turns the OSErrors of a command's output into it.
* :class:`RunFolder`: a run's files are written into a fresh folder and moved in place when it ends.
"""
from __future__ import annotations

import errno
import fcntl
import io
import json
import logging
import os
import shutil
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from orchestrate.cosim.types import ConfigurationError, OutputError

__all__ = ["FAILED_DIR", "LOCK_NAME", "RUN_FILES", "FolderLocked", "OutputError", "RowFile", "RunFolder",
           "check_file", "check_folder", "cut_to_whole_lines", "locked", "output_error", "write_text", "writing_to"]

#: errors of a write that the disk or the folder refused (not of a file read)
_WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG)

log = logging.getLogger("orchestrate")

LOCK_NAME = ".orchestrate.lock"
#: file systems no results belong in: writes there are refused or change the kernel's settings
_SPECIAL = (Path("/proc"), Path("/sys"))


class FolderLocked(ConfigurationError):
    """Another live process writes into the output folder."""


def output_error(err: OSError, path: Path, doing: str = "write") -> OutputError:
    """The :class:`OutputError` for ``err``, raised while doing ``doing`` on ``path``."""
    # a run's files are written into its hidden folder and then moved: name the file where it belongs
    path = Path(*(part for part in Path(path).parts if not part.startswith(_PARTIAL)))
    cause = err.strerror or str(err)
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        cause = (f"{cause}: the disk holding {path.parent} is full (or its quota used up); free space there "
                 "or give another --out")
    return OutputError(f"cannot {doing} {path}: {cause}", path, err.errno)


def _under_special(path: Path) -> Path | None:
    for root in _SPECIAL:
        if path == root or root in path.parents:
            return root
    return None


def check_folder(out: str | Path, what: str = "out") -> Path:
    """``out`` as a folder that exists and can be written (created if need be); a
    :class:`ConfigurationError` naming ``what`` and the reason otherwise."""
    out = Path(out)
    special = _under_special(Path(os.path.abspath(out)))
    if special is not None:
        raise ConfigurationError([f"{what} = {str(out)!r}: cannot write results there ({special} is the kernel's "
                                  "file system, not a place for files)"])
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigurationError([f"{what} = {str(out)!r}: cannot write results there ({e.strerror or e})"]) from None
    return out


def check_file(path: str | Path, what: str = "out") -> Path:
    """``path`` as a file that can be written: its folder as :func:`check_folder`, and not a folder itself."""
    path = Path(path)
    if path.is_dir():
        raise ConfigurationError([f"{what} = {str(path)!r}: is a folder; give the file to write"])
    check_folder(path.parent if str(path.parent) else Path("."), what)
    return path


@contextmanager
def writing_to(out: Path) -> Iterator[None]:
    """Within the block, an OSError on a file under ``out`` (or ``out`` itself), or one the disk gave (full,
    quota, read-only), becomes an :class:`OutputError` naming the file and the cause."""
    try:
        yield
    except OSError as e:
        where = Path(os.path.abspath(e.filename)) if e.filename else None
        base = Path(os.path.abspath(out))
        if e.errno in _WRITE_ERRNOS or (where is not None and (where == base or base in where.parents)):
            raise output_error(e, where or base) from None
        raise


def _holder(fd: int) -> dict:
    """What the lock's holder wrote of itself. It writes just after taking the lock, so a process that finds
    the lock taken waits a moment for the text rather than naming nobody."""
    deadline = time.monotonic() + 1.0
    while True:
        text = os.pread(fd, 4096, 0).decode("utf-8", "replace")
        if text or time.monotonic() > deadline:
            break
        time.sleep(0.01)
    try:
        holder = json.loads(text or "{}")
    except ValueError:
        return {}
    return holder if isinstance(holder, dict) else {}


@contextmanager
def locked(out: Path, command: str) -> Iterator[Path]:
    """Hold ``out``'s lock for the block; :class:`FolderLocked` naming the live holder if another process
    has it. A lock file left by a dead process is not locked, so it is taken over."""
    path = Path(out) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as e:
        raise ConfigurationError([f"{command}: cannot lock the output folder {out} ({e.strerror or e})"]) from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            who = (f"process {holder['pid']} ({holder.get('command', '?')})" if holder.get("pid")
                   else "another process")
            raise FolderLocked([f"{command}: the output folder {out} is in use by {who}; wait for it to end, or "
                                "give another --out"]) from None
        info = json.dumps({"pid": os.getpid(), "command": command, "argv": sys.argv[1:]}).encode()
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, info, 0)
        except OSError:
            pass  # the holder's name is a courtesy; the flock alone excludes the other writers
        yield Path(out)
    finally:
        os.close(fd)  # releases the flock


def cut_to_whole_lines(path: Path) -> None:
    """Cut ``path`` after its last newline (a write the disk refused may have left part of a row)."""
    try:
        with path.open("rb+") as f:
            size = f.seek(0, os.SEEK_END)
            pos = size
            while pos > 0:
                step = min(pos, 1 << 16)
                f.seek(pos - step)
                chunk = f.read(step)
                i = chunk.rfind(b"\n")
                if i >= 0:
                    pos = pos - step + i + 1
                    break
                pos -= step
            if pos != size:
                f.truncate(pos)
    except OSError:
        pass  # nothing more can be done about this file; the caller reports the first error


def write_text(path: Path, text: str) -> None:
    """Write ``path`` whole or not at all (a temporary file renamed over it); :class:`OutputError`."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with tmp.open("w", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise output_error(e, path) from None


class RowFile:
    """A text file written in whole lines: :meth:`write` buffers (what ``np.savetxt`` or a ``csv`` writer
    hands it), :meth:`commit` appends the buffered lines in one write, or — when the disk takes only part
    of them — cuts the file back to where it was and raises :class:`OutputError`."""

    def __init__(self, path: Path, mode: str = "w"):
        self.path = Path(path)
        try:
            self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC |
                              (os.O_TRUNC if mode == "w" else os.O_APPEND), 0o644)
            self.size = os.lseek(self.fd, 0, os.SEEK_END)
        except OSError as e:
            raise output_error(e, self.path) from None
        self._buf = io.StringIO()

    def write(self, text: str) -> int:
        return self._buf.write(text)

    def commit(self) -> None:
        data = self._buf.getvalue().encode()
        self._buf = io.StringIO()
        done = 0
        try:
            while done < len(data):
                done += os.write(self.fd, data[done:])
        except OSError as e:
            try:  # cut a partly written window back to the last whole row
                os.ftruncate(self.fd, self.size)
                os.lseek(self.fd, self.size, os.SEEK_SET)
            except OSError:  # the write's own error is the one to report; a reader drops a cut last line
                pass
            raise output_error(e, self.path) from None
        self.size += len(data)

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> RowFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: the files of one run in its folder (``orchestrate run``, :func:`orchestrate.api.simulate`)
RUN_FILES = ("results.csv", "inputs.csv", "run.json", "tracking.png", "failure.json", "metrics.json")
#: where a failed run's partial results go when its folder holds an earlier run's
FAILED_DIR = "failed"
_PARTIAL = ".partial-"


class RunFolder:
    """A run writes into a fresh hidden folder ``OUT/.partial-<pid>`` and its files are moved in place when
    it ends (:meth:`install`), so a reader of ``OUT`` never sees two runs' files side by side, and a run
    killed midway (even by kill -9) leaves ``OUT`` as it was.

    A run that failed or was stopped does not replace an earlier run's results: its partial results go to
    ``OUT/failed/`` (the earlier ones stay); into a folder without results they go to ``OUT`` itself, as
    a complete run's would. The hidden folders of runs that died (their pid no longer holds ``OUT``'s lock,
    which the caller holds now) are moved to ``OUT/failed/`` at the start: their rows are kept, once."""

    def __init__(self, out: Path):
        self.out = Path(out)
        #: whether ``out`` holds an earlier run's results, which a failed run must not replace
        self.earlier = any((self.out / f).exists() for f in RUN_FILES)
        for stale in sorted(self.out.glob(f"{_PARTIAL}*")):
            self._keep_failed(stale)
        self.path = self.out / f"{_PARTIAL}{os.getpid()}"
        shutil.rmtree(self.path, ignore_errors=True)
        self.path.mkdir()

    def _keep_failed(self, folder: Path) -> Path:
        """Move ``folder`` to ``OUT/failed/``, replacing an earlier failed run's files there (only those: a
        ``failed`` folder holding anything else is not ours, and the run goes to ``failed-<pid>`` instead)."""
        dest = self.out / FAILED_DIR
        if dest.is_dir() and all(p.name in RUN_FILES for p in dest.iterdir()):
            shutil.rmtree(dest)
        elif dest.exists():
            dest = self.out / f"{FAILED_DIR}-{folder.name.rpartition('-')[2]}"
            shutil.rmtree(dest, ignore_errors=True)
        os.replace(folder, dest)
        return dest

    def install(self, ok: bool) -> Path:
        """Move the run's files in place: into ``OUT`` when it completed or ``OUT`` held no results, else
        into ``OUT/failed/``; returns the folder that holds them."""
        if not ok and self.earlier:
            return self._keep_failed(self.path)
        new = {p.name for p in self.path.iterdir()}
        for name in reversed(RUN_FILES):  # metrics.json first: it is what says a run is complete
            if name not in new:
                (self.out / name).unlink(missing_ok=True)
        for name in RUN_FILES:  # metrics.json last
            if name in new:
                os.replace(self.path / name, self.out / name)
        for p in self.path.iterdir():
            os.replace(p, self.out / p.name)
        self.path.rmdir()
        return self.out

    def abandon(self) -> Path | None:
        """The run ended by an exception: keep what it wrote as a failed run's (:meth:`install`), or nothing
        when it wrote nothing; never raises (the exception in flight is the one to report)."""
        try:
            if any(self.path.iterdir()):
                return self.install(ok=False)
            self.path.rmdir()
        except OSError as e:
            log.warning("the partial results in %s could not be moved: %s", self.path, e)
        return None
