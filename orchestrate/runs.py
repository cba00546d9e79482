"""Many runs of one configuration, as ``orchestrate sweep`` and ``orchestrate tune`` make them: the results
table they are appended to, the identity of each run, resuming an interrupted session, and the one
executor that runs them (here, in a pool of processes, or on a Dask cluster).

* Identity: a run's id (:func:`run_id`) is a hash of its own parameters under the key of everything else
  its numbers depend on (:func:`config_key`); rows are reused only under the same key.
* Resume: :class:`ResultsTable` appends each finished run as one whole row (:class:`~orchestrate.outputs.RowFile`)
  and, when a folder is resumed, keeps the earlier session's completed rows (checked, so that an edited or
  spliced file is refused naming the line) for the caller to skip; :func:`changed_keys` names what differs
  between the configuration stamped in a folder and the one asked for.
* Execution: :class:`Executor` runs a list of tasks (a module-level function and its arguments) in this
  process, in a ``spawn`` process pool, or on a Dask cluster (a local one of single-threaded worker
  processes, or the one at a scheduler address), and hands back each task's result as it completes. Local
  workers keep their scratch (Dask's spill space, their temporary FMU extractions) in one temporary folder
  removed when the executor closes; an exception in the caller's loop (an interruption) stops the workers
  at once instead of waiting for the runs in progress.
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import logging
import math
import os
import shutil
import signal
import socket
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from orchestrate.extras import require
from orchestrate.outputs import RowFile, write_text

__all__ = ["SweepError", "STATUSES", "EXECUTORS", "run_id", "config_key", "changed_keys", "read_results",
           "read_json", "write_rows", "ResultsTable", "check_scheduler", "dask_client", "Executor"]

log = logging.getLogger("orchestrate")

#: statuses a row can have (sweeps: ok, failed, error; tuning adds infeasible)
STATUSES = ("ok", "failed", "infeasible", "error")
#: where an :class:`Executor` runs its tasks
EXECUTORS = ("inprocess", "processes", "dask")
_HEX = frozenset("0123456789abcdef")


class SweepError(ValueError):
    """A sweep or tuning run refused: a malformed spec, a results folder it cannot resume from, an
    executor setting that cannot work. Names the key, file or option and what is allowed."""


# -- identity ----------------------------------------------------------------------------------------------

def run_id(params: dict, config: str = "") -> str:
    """The id of one run (12 hex digits): its parameters under the configuration key ``config``."""
    return hashlib.sha1((config + json.dumps(params, sort_keys=True)).encode()).hexdigest()[:12]


def config_key(conf: dict) -> str:
    """The key of a configuration (16 hex digits), under which run ids are taken."""
    return hashlib.sha1(json.dumps(conf, sort_keys=True).encode()).hexdigest()[:16]


def changed_keys(before: dict, now: dict) -> list[str]:
    """The keys whose values differ between the configuration a folder holds and the one asked for (values
    compared as JSON gives them back, so that tuples and lists are equal)."""
    now = json.loads(json.dumps(now, default=str))
    return sorted(k for k in set(before) | set(now) if before.get(k) != now.get(k))


# -- the results table ---------------------------------------------------------------------------------------

def read_results(path: Path) -> list[dict]:
    """The rows of a results.csv; a last line without its newline (the write was cut off) is dropped.
    :class:`SweepError` for a file that is not UTF-8 text or not CSV (a field over the csv module's limit)."""
    if not path.exists():
        return []
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise SweepError(f"{path}: not a UTF-8 text file ({e.reason} at byte {e.start}): not written by "
                         "orchestrate; use --fresh to discard it or another --out") from None
    except OSError as e:
        raise SweepError(f"{path}: cannot be read ({e.strerror or e})") from None
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    reader = csv.DictReader(text.splitlines(keepends=True))
    try:
        return list(reader)
    except csv.Error as e:
        raise SweepError(f"{path} line {reader.line_num + 1}: not a results table ({e}); use --fresh to discard it "
                         "or another --out") from None


def read_json(path: Path) -> dict:
    """A JSON object orchestrate wrote (``sweep-config.json``, ``tune.json``); :class:`SweepError` naming the
    file when it is not one."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise SweepError(f"{path}: not a JSON file written by orchestrate ({e}); use --fresh to discard the "
                         "folder's results or another --out") from None
    except OSError as e:
        raise SweepError(f"{path}: cannot be read ({e.strerror or e})") from None
    if not isinstance(data, dict):
        raise SweepError(f"{path}: holds a JSON {type(data).__name__}, not the object orchestrate writes; use "
                         "--fresh to discard the folder's results or another --out")
    return data


def write_rows(path: Path, rows: list[dict], columns: list[str]) -> None:
    """``path`` replaced, whole or not at all, by ``rows``."""
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=columns, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    write_text(path, text.getvalue())


class ResultsTable:
    """CSV appended one whole row at a time (:class:`~orchestrate.outputs.RowFile`), so that an interrupted
    session can resume, and a full disk never leaves a cut row.

    Rows kept from an earlier session are checked: a ``run_id`` that is not one (12 hex digits), an unknown
    status, or a value of a ``numeric`` column that is not a finite number at or above its lower bound (a
    bound of None: any number but NaN, infinities included) is refused naming the line (:class:`SweepError`:
    the file was edited, or written by two processes before the output folder was locked). ``ids``, when
    given, are the runs of this session: rows of others are not kept."""

    def __init__(self, path: Path, columns: list[str], fresh: bool, keep: tuple[str, ...] = ("ok", "failed"),
                 numeric: dict[str, float | None] | None = None, ids: set[str] | None = None):
        self.path, self.columns = path, columns
        done = [] if fresh else read_results(path)
        if done and list(done[0].keys()) != columns:
            raise SweepError(f"{path}: its columns differ from this spec's; use --fresh or another --out")
        for line, r in enumerate(done, start=2):
            self._check(r, line, numeric or {})
        #: rows kept from earlier sessions: completed runs (status in ``keep``) written in full; the others,
        #: and a last row cut off by an interruption, are rerun
        self.kept = {r["run_id"]: r for r in done if r["status"] in keep
                     and (ids is None or r["run_id"] in ids)
                     and all(r.get(c) is not None for c in columns)
                     and (r["status"] != "ok" or all(r.get(m) != "" for m in ("steps", "wall_s") if m in columns))}
        self.f = RowFile(path, "w")
        self.w = csv.DictWriter(self.f, fieldnames=columns, extrasaction="ignore")
        self.w.writeheader()
        for r in self.kept.values():
            self.w.writerow(r)
        self.f.commit()

    def _check(self, r: dict, line: int, numeric: dict[str, float | None]) -> None:
        if None in r or any(v is None for v in r.values()):
            return  # too many or too few fields: a row cut or spliced by a crash, rerun (not kept)
        where = f"{self.path} line {line} (run_id {r.get('run_id', '')[:40]!r})"
        rid = r.get("run_id", "")
        if len(rid) != 12 or not set(rid) <= _HEX:
            raise SweepError(f"{where}: not a run id (12 hex digits): the file was edited or written by two "
                             "processes at once; use --fresh to discard it or another --out")
        if r.get("status") not in STATUSES:
            raise SweepError(f"{where}: status = {r.get('status', '')[:40]!r}: allowed {', '.join(STATUSES)}; use "
                             "--fresh to discard the file or another --out")
        for col, low in numeric.items():
            v = r.get(col, "")
            if v == "":
                continue
            try:
                x = float(v)
            except ValueError:
                x = math.nan
            if math.isnan(x) or (low is not None and not (math.isfinite(x) and x >= low)):
                allowed = ("a number" if low is None else
                           "a finite number" + ("" if low == -math.inf else f" >= {low:g}"))
                raise SweepError(f"{where}: {col} = {v[:40]!r}: allowed {allowed} (the file was edited); fix "
                                 "or delete that row, or use --fresh")

    def add(self, row: dict) -> None:
        self.w.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in self.columns})
        self.f.commit()

    def close(self) -> None:
        self.f.close()


def sorted_rows(path: Path, columns: list[str], order: Callable[[dict], Any]) -> list[dict]:
    """The rows of ``path`` rewritten (whole or not at all) in ``order``: a session appends them as they
    finish, the table a reader gets is in the runs' own order."""
    rows = read_results(path)
    rows.sort(key=order)
    write_rows(path, rows, columns)
    return rows


# -- execution ------------------------------------------------------------------------------------------------

def check_scheduler(address: str, timeout: float = 5.0) -> None:
    """Refuse (:class:`SweepError`) a Dask scheduler address that is malformed or where nothing listens,
    before anything runs (Dask itself waits its whole timeout, then raises)."""
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host, port = None, None
    if parts.scheme not in ("tcp", "tls") or not host or port is None:
        raise SweepError(f"--scheduler {address!r}: expected a Dask scheduler address tcp://HOST:PORT")
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as e:
        raise SweepError(f"--scheduler {address}: no Dask scheduler reachable there ({e.strerror or e}); start "
                         "one (dask scheduler) or leave --scheduler out to run on local workers") from None


def _kill_workers(cluster) -> None:
    """End a local cluster's worker processes now: asked to close, a worker busy in a run takes seconds."""
    for nanny in list(cluster.workers.values()):
        pid = getattr(nanny, "pid", None)
        if pid:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


@contextlib.contextmanager
def dask_client(workers: int | None, scheduler: str | None, scratch: str | None = None) -> Iterator:
    """A Dask client on the cluster at ``scheduler``, or on a local cluster of ``workers`` processes with
    one thread each (pythonfmu FMUs of one process share one interpreter), their scratch space (Dask's
    spill folder, their temporary files) under ``scratch`` when given; closed on exit. An exception in
    the block (an interruption) kills the local workers at once instead of waiting for their runs."""
    require("dask", "a Dask cluster (sweep --executor dask or --scheduler, tune with more than one worker)")
    import dask
    from dask.distributed import Client, LocalCluster

    if not log.isEnabledFor(logging.DEBUG):  # distributed logs every worker start and stop at INFO
        logging.getLogger("distributed").setLevel(logging.ERROR)
    if scheduler is not None:
        client, cluster = Client(scheduler, timeout=30), None
    else:
        where = {"local_directory": scratch, "env": {"TMPDIR": scratch}} if scratch else {}
        with dask.config.set({"temporary-directory": scratch} if scratch else {}):  # the scheduler's too
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=logging.ERROR, **where)
        client = Client(cluster)
    try:
        yield client
    except BaseException:
        if cluster is not None:  # interrupted: the runs in progress are abandoned, not waited for
            _kill_workers(cluster)
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _worker_init(scratch: str) -> None:
    """A pool worker: its temporary files (FMU extractions) under the executor's scratch folder, removed with
    it even if the worker is killed; Ctrl-C (SIGINT to the whole process group) is the parent's to handle."""
    os.environ["TMPDIR"] = tempfile.tempdir = scratch
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _call(job: tuple) -> tuple[int, dict]:
    i, fn, args = job
    return i, fn(*args)


def _lost(e: BaseException) -> dict:
    return {"status": "error", "error": f"{type(e).__name__}: {e}"}


class Executor:
    """Runs tasks ``fn(*args)`` (``fn`` a module-level function, so that workers can import it) where
    ``kind`` says (:data:`EXECUTORS`): ``inprocess`` one after the other here; ``processes`` in a pool of
    ``workers`` spawned processes; ``dask`` on a local Dask cluster of ``workers`` single-threaded
    processes, or on the cluster at ``scheduler``. ``label`` names the Dask tasks.

    A task whose Dask worker is lost (or whose function raised there) gives the row ``{"status": "error",
    "error": ...}`` (rerun when the session resumes) instead of ending the session; in this process and in a
    pool, an exception of the function propagates (the functions run here return a row for every bad run).
    """

    def __init__(self, kind: str, workers: int = 1, scheduler: str | None = None, label: str = "run"):
        if kind not in EXECUTORS:
            raise SweepError(f"executor {kind!r}: allowed {', '.join(EXECUTORS)}")
        if workers < 1:
            raise SweepError(f"--workers = {workers}: must be >= 1")
        if scheduler is not None and kind != "dask":
            raise SweepError(f"--scheduler {scheduler}: runs on Dask, not on executor {kind!r}")
        self.kind, self.workers, self.scheduler, self.label = kind, workers, scheduler, label
        self.scratch: str | None = None
        self._pool = self._dask = self._client = None
        self._token, self._n = os.urandom(4).hex(), 0

    @property
    def slots(self) -> int:
        """How many tasks run at once."""
        if self._client is not None:
            return max(1, sum(self._client.nthreads().values()))
        return 1 if self.kind == "inprocess" else self.workers

    def __enter__(self) -> Executor:
        if self.kind == "inprocess":
            return self
        self.scratch = tempfile.mkdtemp(prefix=f"sarc_{self.label}_")
        try:
            if self.kind == "processes":
                import multiprocessing

                # a Pool, not a ProcessPoolExecutor: closing it terminates the workers at once, where the
                # executor's shutdown would wait for every queued run
                self._pool = multiprocessing.get_context("spawn").Pool(self.workers, initializer=_worker_init,
                                                                       initargs=(self.scratch,))
            else:
                self._dask = dask_client(self.workers, self.scheduler, self.scratch)
                self._client = self._dask.__enter__()
        except BaseException:
            shutil.rmtree(self.scratch, ignore_errors=True)
            raise
        return self

    def __exit__(self, kind, value, tb) -> bool:
        try:
            if self._pool is not None:
                self._pool.terminate()
                self._pool.join()
            if self._dask is not None:
                self._dask.__exit__(kind, value, tb)
        finally:
            self._pool = self._dask = self._client = None
            if self.scratch is not None:
                shutil.rmtree(self.scratch, ignore_errors=True)
        return False

    def imap(self, fn: Callable[..., dict], tasks: Sequence[tuple]) -> Iterator[tuple[int, dict]]:
        """(index in ``tasks``, ``fn(*task)``) for every task, as each completes."""
        if self.kind == "inprocess":
            for i, args in enumerate(tasks):
                yield i, fn(*args)
        elif self._pool is not None:
            yield from self._pool.imap_unordered(_call, [(i, fn, args) for i, args in enumerate(tasks)])
        else:
            from dask.distributed import as_completed

            futures = {}
            for i, args in enumerate(tasks):
                self._n += 1
                futures[self._client.submit(fn, *args, pure=False, key=f"{self.label}-{self._token}-{self._n}")] = i
            for fut in as_completed(list(futures)):
                try:
                    row = fut.result()
                except Exception as e:  # noqa: BLE001 - a lost worker is an error row, not a lost session
                    row = _lost(e)
                yield futures[fut], row

    def map(self, fn: Callable[..., dict], tasks: Sequence[tuple]) -> list[dict]:
        """``fn(*task)`` for every task, in the order of ``tasks``."""
        out: list[dict] = [{}] * len(tasks)
        for i, row in self.imap(fn, tasks):
            out[i] = row
        return out
