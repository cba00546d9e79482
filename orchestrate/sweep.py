"""``orchestrate sweep SPEC.toml``: many closed-loop runs of one scenario over a parameter grid or a seeded
Monte-Carlo sample, in parallel worker processes (each with its own FMU instances).

Spec (``orchestrate/sweeps/*.toml`` are bundled examples)::

    description = "..."
    scenario = ["ch2-p2p-sdcarc", "ch2-p2p-pid"]   # a name or .toml path; a list: the first that exists
    stop_time = 10.0                   # optional, default the scenario's
    backend = "fmu"                    # or "core" (the same cores in-process, faster)
    metrics = ["eM_um", "eF_um"]       # columns of the summary plot (all indices are recorded)
    samples = 20                       # Monte-Carlo draws (only with [random]); default 1
    seed = 1                           # seed of the draws
    [[signals]]                        # optional: replace (same target) or add scenario signals
    target = "plant.u_dist"
    times = [0.0, 3.0]
    values = [0.0, 1.0]
    [grid]                             # cartesian product of the lists
    "plant.m" = [1.5, 3.0, 4.5, 6.0]
    "signal.plant.u_dist.values.1" = [0.5, 1.0]
    [random]                           # drawn per run from numpy's default_rng(seed)
    "plant.noise_seed" = { integers = [0, 1000] }
    "signal.plant.u_dist.times.1" = { uniform = [2.0, 4.0] }

Parameter keys: ``component.parameter`` (as ``--set``; e.g. ``plant.m``, ``controller.pid.Kp``,
``plant.noise_seed``) or ``signal.<component>.<input>.values.<i>`` / ``.times.<i>`` (entry i of a
signal: amplitude and timing of a disturbance). Distributions: ``uniform = [lo, hi]``,
``normal = [mean, std]``, ``integers = [lo, hi]`` (inclusive), ``choice = [...]``.

Runs = grid points × samples, in a fixed order; each has an id derived from its parameters. Results go
to ``OUT/results.csv`` (one row per run: id, parameters, status, error, metrics), appended as runs
finish, so an interrupted sweep resumes where it stopped (rows with status ok or failed are kept, runs
that errored are retried). A run that fails is a row with its error, never a lost sweep. At the end
``results.parquet`` is written too when pyarrow is installed, and ``summary.png`` plots the metrics.

Executors: a local Dask cluster (``--workers N`` processes, one thread each: pythonfmu FMUs of one
process share one interpreter), a plain process pool (``--backend processes``), or an existing Dask
distributed cluster (``--scheduler tcp://host:8786``), whose workers must have this package installed
and the FMU folder at the same path.
"""
from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import itertools
import json
import logging
import math
import os
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

if sys.version_info >= (3, 11):
    import tomllib
else:  # the same parser, as a package before 3.11
    import tomli as tomllib

from orchestrate.extras import require
from orchestrate.outputs import RowFile, check_folder, locked, write_text, writing_to

log = logging.getLogger("orchestrate")
SWEEP_DIR = Path(__file__).resolve().parent / "sweeps"
METRICS = ("eM_um", "eF_um", "L2e_um", "L2u_V", "Cu", "steps", "wall_s", "us_per_step")
FIXED = ("run_id", "status", "error")


class SweepError(ValueError):
    """Malformed sweep spec; names the key and what is allowed."""


@dataclass
class Spec:
    name: str
    scenario: str
    description: str = ""
    stop_time: float | None = None
    backend: str = "fmu"
    metrics: tuple[str, ...] = ("eM_um", "eF_um")
    samples: int = 1
    seed: int = 0
    signals: list = field(default_factory=list)
    grid: dict = field(default_factory=dict)
    random: dict = field(default_factory=dict)

    @property
    def keys(self) -> list[str]:
        return list(self.grid) + [k for k in self.random if k not in self.grid]


def _check_key(key: str, where: str) -> None:
    if key.startswith("signal."):
        parts = key.split(".")
        if len(parts) != 5 or parts[3] not in ("values", "times") or not parts[4].isdigit():
            raise SweepError(f"{where} key {key!r}: expected 'signal.<component>.<input>.values.<i>' or "
                             "'.times.<i>'")
    else:
        comp, dot, param = key.partition(".")
        if not dot or not comp or not param:
            raise SweepError(f"{where} key {key!r}: expected 'component.parameter' or 'signal.<component>."
                             "<input>.values.<i>'")


_DISTS = {"uniform": 2, "normal": 2, "integers": 2, "choice": None}


def _type_problems(raw: dict) -> list[str]:
    """Keys of a sweep spec of the wrong type, each named with what is allowed."""
    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    def integer(v):
        return isinstance(v, int) and not isinstance(v, bool)

    problems = []
    checks = {
        "description": (lambda v: isinstance(v, str), "a string"),
        "scenario": (lambda v: isinstance(v, str) or (isinstance(v, list) and v and all(isinstance(x, str) for x in v)),
                     "a scenario name or .toml path, or a non-empty array of them"),
        "stop_time": (lambda v: number(v) and v > 0, "a finite number > 0 [s]"),
        "backend": (lambda v: v in ("fmu", "core"), "'fmu' or 'core'"),
        "metrics": (lambda v: isinstance(v, list) and all(m in METRICS for m in v), f"an array of {', '.join(METRICS)}"),
        "samples": (lambda v: integer(v) and v >= 1, "an integer >= 1"),
        "seed": (lambda v: integer(v) and v >= 0, "an integer >= 0"),
        "signals": (lambda v: isinstance(v, list) and all(isinstance(x, dict) for x in v),
                    "an array of tables [[signals]] with target, times and values"),
        "grid": (lambda v: isinstance(v, dict), "a table of key = [values]"),
        "random": (lambda v: isinstance(v, dict), "a table of key = {distribution = [...]}"),
    }
    for key, (ok, allowed) in checks.items():
        if key in raw and not ok(raw[key]):
            problems.append(f"{key} = {raw[key]!r}: allowed {allowed}")
    for key, values in raw.get("grid", {}).items() if isinstance(raw.get("grid"), dict) else ():
        if isinstance(values, list) and not all(isinstance(v, (bool, int, float, str)) for v in values):
            problems.append(f"[grid] {key!r} = {values!r}: allowed an array of numbers, booleans or strings")
    for sig in raw.get("signals", []) if isinstance(raw.get("signals"), list) else ():
        if isinstance(sig, dict) and {"times", "values"} <= set(sig):
            if not (isinstance(sig["times"], list) and all(number(t) for t in sig["times"])):
                problems.append(f"[[signals]] times = {sig['times']!r}: allowed an array of finite numbers [s]")
            if not (isinstance(sig["values"], list) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                            for v in sig["values"])):
                problems.append(f"[[signals]] values = {sig['values']!r}: allowed an array of numbers")
    return problems


def load_spec(name_or_path: str) -> Spec:
    from orchestrate import scenario as scenario_mod

    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = SWEEP_DIR / f"{name_or_path}.toml"
    if not path.exists():
        known = sorted(p.stem for p in SWEEP_DIR.glob("*.toml"))
        raise SweepError(f"unknown sweep {name_or_path!r}; bundled: {', '.join(known)}")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:
        raise SweepError(f"{path}: not a UTF-8 text file ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{path}: {e}") from None
    allowed = {"description", "scenario", "stop_time", "backend", "metrics", "samples", "seed", "signals", "grid",
               "random"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise SweepError(f"{path}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(allowed))}")
    problems = _type_problems(raw)
    if problems:
        raise SweepError(f"{path}: " + "; ".join(problems))
    cands = raw.get("scenario")
    if cands is None:
        raise SweepError(f"{path}: missing 'scenario'")
    cands = [cands] if isinstance(cands, str) else list(cands)
    chosen = None
    for c in cands:
        p = Path(c)
        if (p.suffix == ".toml" and (p if p.is_absolute() else path.parent / p).exists()) or \
                (scenario_mod.SCENARIO_DIR / f"{c}.toml").exists():
            chosen = str(p if p.suffix != ".toml" or p.is_absolute() else path.parent / p)
            break
    if chosen is None:
        raise SweepError(f"{path}: none of the scenarios {cands} exists; known: {', '.join(scenario_mod.names())}")
    spec = Spec(name=path.stem, scenario=chosen, description=raw.get("description", ""),
                stop_time=float(raw["stop_time"]) if "stop_time" in raw else None,
                backend=raw.get("backend", "fmu"), metrics=tuple(raw.get("metrics", ("eM_um", "eF_um"))),
                samples=int(raw.get("samples", 1)), seed=int(raw.get("seed", 0)),
                signals=list(raw.get("signals", [])), grid=dict(raw.get("grid", {})),
                random=dict(raw.get("random", {})))
    if spec.backend not in ("fmu", "core"):
        raise SweepError(f"{path}: backend = {spec.backend!r}: allowed 'fmu' or 'core'")
    if spec.samples < 1:
        raise SweepError(f"{path}: samples = {spec.samples}: must be >= 1")
    if spec.samples > 1 and not spec.random:
        raise SweepError(f"{path}: samples = {spec.samples} needs a [random] table")
    for key, values in spec.grid.items():
        _check_key(key, "[grid]")
        if not isinstance(values, list) or not values:
            raise SweepError(f"{path}: [grid] {key!r} must be a non-empty list of values")
    for key, dist in spec.random.items():
        _check_key(key, "[random]")
        if not isinstance(dist, dict) or len(dist) != 1 or next(iter(dist)) not in _DISTS:
            raise SweepError(f"{path}: [random] {key!r} must be one of {{uniform = [lo, hi]}}, {{normal = [mean, "
                             "std]}, {integers = [lo, hi]}, {choice = [...]}")
        kind, args = next(iter(dist.items()))
        if not isinstance(args, list) or (_DISTS[kind] is not None and len(args) != _DISTS[kind]) or not args:
            raise SweepError(f"{path}: [random] {key!r}: {kind} needs a list of "
                             f"{_DISTS[kind] or 'one or more'} values, got {args!r}")
    for s in spec.signals:
        if not {"target", "times", "values"} <= set(s):
            raise SweepError(f"{path}: [[signals]] entries need target, times and values")
    return spec


def runs(spec: Spec) -> list[dict]:
    """Every run's parameters, in a fixed order (grid order, then sample index)."""
    import numpy as np

    rng = np.random.default_rng(spec.seed)
    points = [dict(zip(spec.grid, combo)) for combo in itertools.product(*spec.grid.values())] or [{}]
    out = []
    for point in points:
        for _ in range(spec.samples if spec.random else 1):
            params = dict(point)
            for key, dist in spec.random.items():
                kind, a = next(iter(dist.items()))
                if kind == "uniform":
                    v = float(rng.uniform(a[0], a[1]))
                elif kind == "normal":
                    v = float(rng.normal(a[0], a[1]))
                elif kind == "integers":
                    v = int(rng.integers(a[0], a[1], endpoint=True))
                else:
                    v = a[int(rng.integers(len(a)))]
                params[key] = v
            out.append(params)
    return out


def run_id(params: dict, config: str = "") -> str:
    """The id of one run: its parameters under the sweep's configuration key (:func:`configuration`)."""
    return hashlib.sha1((config + json.dumps(params, sort_keys=True)).encode()).hexdigest()[:12]


def _sha(paths: list[Path]) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode() + b"\0" + p.read_bytes())
    return h.hexdigest()[:16]


def configuration(spec: Spec, fmu_dir: Path) -> dict[str, object]:
    """Everything besides a run's own parameters that its numbers depend on: the scenario's files, the
    spec's run settings, the FMU files it runs (FMU backend) or the cores' source (core backend). Rows of
    an ``--out`` are reused only under the same configuration."""
    from orchestrate import scenario as scenario_mod

    given = Path(spec.scenario)
    toml = given if given.suffix == ".toml" else scenario_mod.SCENARIO_DIR / f"{spec.scenario}.toml"
    scen = scenario_mod.load(spec.scenario)
    system = scen.system()
    conf: dict[str, object] = {"scenario": _sha([toml, scen.system_path]), "stop_time": spec.stop_time,
                               "backend": spec.backend, "signals": spec.signals}
    if spec.backend == "fmu":
        files = sorted({fmu_dir / Path(c.source).name for c in system.components
                        if (fmu_dir / Path(c.source).name).is_file()})
        conf["fmus"] = _sha(files)
    else:
        import fmus

        root = Path(fmus.__file__).parent
        conf["cores"] = _sha(sorted(root.rglob("*.py")))
    return conf


def config_key(conf: dict) -> str:
    return hashlib.sha1(json.dumps(conf, sort_keys=True).encode()).hexdigest()[:16]


# -- one run (executed in a worker process) -------------------------------------------------------------

def run_one(scenario: str, params: dict, stop_time: float | None, backend: str, signals: list,
            fmu_dir: str | None, config: str = "") -> dict:
    """One run: returns its row (parameters, status, error, metrics). Never raises for a bad run."""
    row = {"run_id": run_id(params, config), **params, "status": "ok", "error": ""}
    try:
        from orchestrate import api
        from orchestrate.cosim import Signal

        scen = api.load(scenario)
        if signals:
            own = {s.target: s for s in scen.signals}
            for s in signals:
                own[s["target"]] = Signal(s["target"], tuple(float(x) for x in s["times"]),
                                          tuple(float(x) for x in s["values"]))
            scen = dataclasses.replace(scen, signals=tuple(own.values()))
        scen = scen.set_many(params)
        try:
            res = api.simulate(scen, stop_time=stop_time, backend=backend, plot=False,
                               fmu_dir=Path(fmu_dir) if fmu_dir else None)
        except api.SimulationError as err:
            res = err.result
            # the FMU's own last complaint says why (e.g. which parameter it refused)
            said = [m for m in res.failure["last_log_messages"] if not m.startswith("[OK]")][-2:]
            # an interrupted run is not a result: an error row, rerun when the sweep resumes
            row["status"] = "error" if err.signal is not None else "failed"
            row["error"] = " | ".join([res.failure["message"]] + said)
        for key in METRICS:
            if key in res.metrics:
                row[key] = res.metrics[key]
    except Exception as e:  # noqa: BLE001 - a bad run is a row with its error
        row["status"], row["error"] = "error", f"{type(e).__name__}: {e}"
    return row


# -- results table ---------------------------------------------------------------------------------------

def _columns(spec: Spec) -> list[str]:
    return ["run_id"] + spec.keys + ["status", "error"] + list(METRICS)


#: statuses a row can have (sweeps: ok, failed, error; tuning adds infeasible)
STATUSES = ("ok", "failed", "infeasible", "error")
_HEX = frozenset("0123456789abcdef")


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


class ResultsTable:
    """CSV appended one whole row at a time (:class:`~orchestrate.outputs.RowFile`), so that an interrupted
    sweep can resume, and a full disk never leaves a cut row.

    Rows kept from an earlier session are checked: a ``run_id`` that is not one (12 hex digits), an unknown
    status, or a value of a ``numeric`` column that is not a finite number at or above its lower bound (a
    bound of None: any number but NaN, infinities included) is refused naming the line (:class:`SweepError`:
    the file was edited, or written by two processes before the output folder was locked). ``ids``, when
    given, are the runs of this sweep: rows of others are not kept."""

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


# -- executors -----------------------------------------------------------------------------------------

def _worker_init(scratch: str) -> None:
    """A pool worker: its temporary files (FMU extractions) under the sweep's scratch folder, removed with
    it even if the worker is killed; Ctrl-C (SIGINT to the whole process group) is the parent's to handle."""
    import signal
    import tempfile

    os.environ["TMPDIR"] = tempfile.tempdir = scratch
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_task(task: tuple) -> dict:
    return run_one(*task)


def _kill_workers(cluster) -> None:
    """End a local cluster's worker processes now: asked to close, a worker busy in a run takes seconds."""
    import signal

    for nanny in list(cluster.workers.values()):
        pid = getattr(nanny, "pid", None)
        if pid:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def check_scheduler(address: str, timeout: float = 5.0) -> None:
    """Refuse (:class:`SweepError`) a Dask scheduler address that is malformed or where nothing listens,
    before anything runs (Dask itself waits its whole timeout, then raises)."""
    from urllib.parse import urlsplit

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


@contextlib.contextmanager
def dask_client(workers: int | None, scheduler: str | None, scratch: str | None = None) -> Iterator:
    """A Dask client on the cluster at ``scheduler``, or on a local cluster of ``workers`` processes with
    one thread each (pythonfmu FMUs of one process share one interpreter), their scratch space (Dask's
    spill folder, their temporary files) under ``scratch`` when given; closed on exit. An exception in
    the block (an interruption) kills the local workers at once instead of waiting for their runs."""
    require("dask", "a Dask cluster (sweep --backend dask or --scheduler, tune with more than one worker)")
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




def _execute(tasks: list[tuple], workers: int | None, scheduler: str | None, backend: str, progress: bool,
             on_row) -> None:
    """Run ``tasks`` (``run_one``'s arguments), handing each row to ``on_row`` as it completes.

    Local workers keep their scratch (Dask's spill space, their temporary FMU extractions) in one
    temporary folder that is removed when the sweep ends, completes or not. An exception here (an
    interruption) stops the workers at once: the process pool is terminated, the Dask cluster closed.
    """
    import shutil
    import tempfile

    from tqdm import tqdm

    bar = tqdm(total=len(tasks), disable=not progress, unit="run", file=sys.stderr, dynamic_ncols=True)
    scratch = tempfile.mkdtemp(prefix="sarc_sweep_")
    try:
        if backend == "processes" and scheduler is None:
            import multiprocessing

            # a Pool, not a ProcessPoolExecutor: leaving the block terminates the workers at once, where the
            # executor's shutdown would wait for every queued run
            with multiprocessing.get_context("spawn").Pool(workers, initializer=_worker_init,
                                                            initargs=(scratch,)) as pool:
                for row in pool.imap_unordered(_run_task, tasks):
                    on_row(row)
                    bar.update()
            return
        from dask.distributed import as_completed

        with dask_client(workers, scheduler, scratch) as client:
            token = os.urandom(4).hex()
            futures = [client.submit(run_one, *t, pure=False, key=f"sweep-{token}-{i}-{run_id(t[1], t[6])}")
                       for i, t in enumerate(tasks)]
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                except Exception as e:  # noqa: BLE001 - a lost worker is an error row, not a lost sweep
                    i = futures.index(fut)
                    row = {"run_id": run_id(tasks[i][1], tasks[i][6]), **tasks[i][1], "status": "error",
                           "error": f"{type(e).__name__}: {e}"}
                on_row(row)
                bar.update()
    finally:
        bar.close()
        shutil.rmtree(scratch, ignore_errors=True)


def sweep(spec: Spec, out: Path, workers: int | None = None, scheduler: str | None = None,
          backend: str = "dask", fresh: bool = False, progress: bool = True, fmu_dir: Path | None = None) -> dict:
    """Run (or resume) the sweep; returns a summary (counts, wall time, paths). The output folder is
    checked and locked first (:mod:`orchestrate.outputs`); a write the disk refuses stops the sweep with
    :class:`~orchestrate.outputs.OutputError`, the rows so far whole."""
    if workers is not None and workers < 1:
        raise SweepError(f"--workers = {workers}: must be >= 1")
    if backend == "dask" or scheduler is not None:
        require("dask", "orchestrate sweep --backend dask")
    if scheduler is not None:
        check_scheduler(scheduler)
    out = check_folder(out, "sweep --out")
    with locked(out, f"sweep {spec.name}"), writing_to(out):
        return _sweep(spec, out, workers, scheduler, backend, fresh, progress, fmu_dir)


def _sweep(spec: Spec, out: Path, workers: int | None, scheduler: str | None, backend: str, fresh: bool,
           progress: bool, fmu_dir: Path | None) -> dict:
    from orchestrate.scenario import fmu_dir as default_fmu_dir

    fmu = Path(fmu_dir or default_fmu_dir()).resolve()
    conf = configuration(spec, fmu)
    key = config_key(conf)
    stamp = out / "sweep-config.json"
    if not fresh and stamp.exists() and (out / "results.csv").exists():
        before = read_json(stamp)
        changed = sorted(k for k in set(before) | set(conf) if before.get(k) != conf.get(k))
        if changed:
            raise SweepError(f"{out} holds results of another configuration (changed: {', '.join(changed)}); "
                             "use --fresh to discard them or another --out")
    write_text(stamp, json.dumps(conf, indent=2, sort_keys=True) + "\n")
    all_runs = runs(spec)
    ids = {run_id(p, key) for p in all_runs}
    numeric = {m: 0.0 for m in METRICS}
    table = ResultsTable(out / "results.csv", _columns(spec), fresh, numeric=numeric, ids=ids)
    todo = [p for p in all_runs if run_id(p, key) not in table.kept]
    tasks = [(spec.scenario, p, spec.stop_time, spec.backend, spec.signals, str(fmu), key) for p in todo]
    counts = {"ok": 0, "failed": 0, "error": 0}
    for r in table.kept.values():
        counts[r["status"]] += 1

    def on_row(row):
        counts[row["status"]] = counts.get(row["status"], 0) + 1
        table.add(row)

    t0 = time.perf_counter()
    try:
        if tasks:
            _execute(tasks, workers or os.cpu_count() or 1, scheduler, backend, progress, on_row)
    finally:
        table.close()
    wall = time.perf_counter() - t0
    rows = read_results(out / "results.csv")
    order = {run_id(p, key): i for i, p in enumerate(all_runs)}
    rows.sort(key=lambda r: order.get(r["run_id"], len(order)))
    write_rows(out / "results.csv", rows, _columns(spec))
    parquet = _write_parquet(out / "results.parquet", rows, spec)
    plot = summary_plot(spec, rows, out / "summary.png")
    summary = {"spec": spec.name, "scenario": spec.scenario, "runs": len(all_runs), "ran_now": len(tasks),
               "resumed": len(all_runs) - len(tasks), **counts, "wall_s": round(wall, 3),
               "workers": None if scheduler else (workers or os.cpu_count()), "scheduler": scheduler,
               "results": str(out / "results.csv"), "parquet": str(parquet) if parquet else None,
               "plot": str(plot) if plot else None}
    write_text(out / "sweep.json", json.dumps(summary, indent=2) + "\n")
    return summary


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


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _write_parquet(path: Path, rows: list[dict], spec: Spec) -> Path | None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    cols = {}
    for c in _columns(spec):
        vals = [r.get(c, "") for r in rows]
        cols[c] = vals if c in FIXED else [_num(v) for v in vals]
    pq.write_table(pa.table(cols), path)
    return path


def summary_plot(spec: Spec, rows: list[dict], path: Path) -> Path | None:
    """Each metric against the first swept parameter, one line per value of the second (grid), or a
    scatter coloured by it (Monte Carlo)."""
    from matplotlib.figure import Figure

    keys = spec.keys
    ok = [r for r in rows if r["status"] == "ok"]
    if not keys or not ok:
        return None
    x_key, c_key = keys[0], (keys[1] if len(keys) > 1 else None)
    fig = Figure(figsize=(5.5 * len(spec.metrics), 4.2), layout="constrained")
    axes = fig.subplots(1, len(spec.metrics), squeeze=False)[0]
    for ax, metric in zip(axes, spec.metrics):
        if c_key is not None and c_key in spec.grid and not spec.random:
            for cv in spec.grid[c_key]:
                pts = sorted((_num(r[x_key]), _num(r.get(metric))) for r in ok if _num(r[c_key]) == _num(cv))
                if pts:
                    ax.plot(*zip(*pts), marker="o", label=f"{c_key} = {cv}")
            ax.legend(fontsize=8)
        else:
            xs = [_num(r[x_key]) for r in ok]
            ys = [_num(r.get(metric)) for r in ok]
            if c_key is not None:
                sc = ax.scatter(xs, ys, c=[_num(r[c_key]) for r in ok], cmap="viridis", s=18)
                fig.colorbar(sc, ax=ax, label=c_key)
            else:
                ax.scatter(xs, ys, s=18)
        ax.set_xlabel(x_key)
        ax.set_ylabel(metric)
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{spec.name} on {Path(spec.scenario).stem}\n{spec.description}", fontsize=9)
    fig.savefig(path, dpi=110)
    return path
