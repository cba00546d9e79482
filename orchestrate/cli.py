"""``orchestrate``: the command line, a thin layer over the Python API (:mod:`orchestrate.api`) and tools.

Every subcommand is one function ``(args) -> exit status`` registered with :func:`command`, which also
names the argument groups its parser takes. Errors a user can fix (``api.USER_ERRORS``: unknown
scenario, bad parameter, malformed system or sweep spec) are printed as one message naming what is
wrong, with exit status 2; a run that fails midway keeps its results, writes ``failure.json`` and exits
with status 1. SIGINT and SIGTERM stop a run between two steps: its results so far and a ``failure.json``
("interrupted at t = …") are written and the exit status is 130 or 143 (128 + the signal); any other
command unwinds (cleanup runs) with the same status. No tracebacks unless ``--debug``.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Callable

from orchestrate import api
from orchestrate.cosim.interrupt import Interrupted, stopping_on
from orchestrate.cosim.plan import MAX_RATE_RATIO
from orchestrate.outputs import FAILED_DIR, OutputError, check_file, check_folder, writing_to
from orchestrate.scenario import RunOptions, parse_set

__all__ = ["main", "build_parser"]

log = logging.getLogger("orchestrate")

Handler = Callable[[argparse.Namespace], int]
_COMMANDS: list[tuple[str, str, tuple[Callable[[argparse.ArgumentParser], None], ...], Handler]] = []


def command(name: str, help: str, *arguments: Callable[[argparse.ArgumentParser], None]):
    """Register the decorated function as subcommand ``name``; ``arguments`` add its options."""
    def register(fn: Handler) -> Handler:
        _COMMANDS.append((name, help, arguments, fn))
        return fn
    return register


# -- argument groups -----------------------------------------------------------------------------------

def _scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="a bundled scenario (orchestrate list), or a .toml, .ssd or .ssp file")


def _fmu_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fmu-dir", type=Path, help="where the FMUs are (default dist/fmus)")


def _edits(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", default=[], metavar="COMP.PARAM=VALUE",
                   help="override a parameter (repeatable)")
    p.add_argument("--replace", action="append", default=[], metavar="COMP=PATH.fmu",
                   help="replace a component's FMU by a compatible one (repeatable)")
    p.add_argument("--add", action="append", default=[], metavar="NAME=PATH.fmu",
                   help="add a component (repeatable)")
    p.add_argument("--connect", action="append", default=[], metavar="'A.OUT->B.IN'",
                   help="connect an output to an input, replacing any connection into that input (repeatable)")
    p.add_argument("--rate", action="append", default=[], metavar="COMP=HZ",
                   help="step a component at its own rate, an integer multiple or divisor of the base rate, at "
                   f"most {MAX_RATE_RATIO}x faster or slower (repeatable; multi-rate)")


def _run_options(p: argparse.ArgumentParser) -> None:
    _edits(p)
    p.add_argument("--stop-time", type=float, help="simulated time [s] (default: the scenario's)")
    p.add_argument("--step-size", type=float, help="communication step [s] (default: the scenario's, 1/2500)")
    p.add_argument("--scheme", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                   help="stepping order (default gauss-seidel: no extra delay from controller to plant)")
    p.add_argument("--backend", choices=("fmu", "core"), default="fmu",
                   help="run the FMUs (default) or the same cores in-process")
    p.add_argument("--engine", choices=("ours", "libcosim", "ecos", "omsimulator"), default="ours",
                   help="this master (default), or OSP libcosim or ecos (both Jacobi) or OMSimulator (Gauss-Seidel) "
                        "on the exported SSP")
    p.add_argument("--record-rate", type=float, metavar="HZ",
                   help="record results.csv at this rate on the run's grid (default: the base rate 1/step-size)")
    p.add_argument("--record-all", action="store_true",
                   help="write every output of every component to results.csv (default: connected signals, "
                   "scheduled inputs, index signals and the scenario's record list)")
    _fmu_dir(p)


def _edit(args) -> Callable[[api.Scenario], api.Scenario]:
    """The command line's --set/--replace/--add/--connect edits, as a function of a scenario (parsed now,
    so a malformed item is reported before anything runs)."""
    edits = dict(set=parse_set(args.set), replace=tuple(args.replace), add=tuple(args.add),
                 connect=tuple(args.connect), rate=tuple(args.rate))
    return lambda scen: scen.edited(**edits)


def _edited(args) -> api.Scenario:
    """The scenario named on the command line with its edits."""
    return _edit(args)(api.load(args.scenario))


def _options(args, out: Path | None) -> RunOptions:
    return RunOptions(out=out, stop_time=args.stop_time, step_size=args.step_size, scheme=args.scheme,
                      backend=args.backend, engine=args.engine, fmu_dir=args.fmu_dir, record_all=args.record_all,
                      record_rate=args.record_rate, record_rate_label="--record-rate")


# -- subcommands ---------------------------------------------------------------------------------------

@command("list", "list the bundled scenarios")
def _cmd_list(args) -> int:
    for name in api.scenarios():
        print(f"{name:28s} {api.load(name).description}")
    return 0


def _build_args(p: argparse.ArgumentParser) -> None:
    from fmubuild.build import DEFAULT_DEST

    p.add_argument("--dest", type=Path, default=DEFAULT_DEST)
    p.add_argument("names", nargs="*", help="FMUs to build (default all)")


@command("build", "build the FMUs into dist/fmus/", _build_args)
def _cmd_build(args) -> int:
    from fmubuild import build

    for path in build.build(args.dest, args.names or None):
        print(path)
    return 0


def _out(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, help="output folder (default runs/SCENARIO)")


@command("run", "run a scenario (name from 'orchestrate list', or a .toml/.ssd/.ssp path)", _scenario, _out,
         _run_options)
def _cmd_run(args) -> int:
    scen = _edited(args)
    out = args.out or Path("runs") / scen.name
    started = time.time()
    try:
        res = api.simulate(scen, _options(args, out))
    except Interrupted:
        for folder in (out, out / FAILED_DIR):  # the run was stopped, and saved
            failure = folder / "failure.json"
            if failure.is_file() and failure.stat().st_mtime >= started:
                print(f"error: {json.loads(failure.read_text())['message']}", file=sys.stderr)
                print(f"results so far and failure.json kept in {folder}/", file=sys.stderr)
                break
        raise
    except api.SimulationError as err:
        res = err.result
        where = res.folder or out
        unchanged = f" (the earlier run's results in {out}/ are unchanged)" if where != out else ""
        print(json.dumps(res.metrics, indent=2))
        if err.signal is not None:
            print(f"error: {err}", file=sys.stderr)
            print(f"results so far ({res.steps} steps) and failure.json kept in {where}/{unchanged}", file=sys.stderr)
            return 128 + err.signal
        print(f"error: run failed: {err}", file=sys.stderr)
        for line in err.log_messages[-5:]:
            print(f"  {err.component}: {line}", file=sys.stderr)
        print(f"partial results ({res.steps} steps) and failure.json kept in {where}/{unchanged}", file=sys.stderr)
        return 1
    print(json.dumps(res.metrics, indent=2))
    files = ["results.csv", "metrics.json"] + (["tracking.png"] if (out / "tracking.png").exists() else [])
    print(f"results in {out}/ ({', '.join(files)})")
    return 0


def _export_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="the .ssp file to write")


@command("export", "write a scenario as a self-contained SSP archive", _scenario, _export_args, _run_options)
def _cmd_export(args) -> int:
    scen = _edited(args)
    out = check_file(args.out, "export --out")
    partial = out.with_name(f".{out.name}.partial-{os.getpid()}")  # an archive is whole or not there
    try:
        with writing_to(partial):
            api.export_ssp(scen, partial, _options(args, None))
            os.replace(partial, out)
    finally:
        partial.unlink(missing_ok=True)
    print(out)
    return 0


def _design_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", default=[], metavar="COMP.PARAM=VALUE")


@command("design", "GUUB design check of a scenario's controller: u_abd, M2, L22, tolerable h, constraints "
         "with margins", _scenario, _design_args)
def _cmd_design(args) -> int:
    from orchestrate.design import design_report

    scen = api.load(args.scenario)
    rep, notes = design_report(scen, parse_set(args.set), h=scen.step_size)
    print(f"scenario {scen.name}: {scen.description}")
    for n in notes:
        print(f"note: {n}")
    if rep is None:
        print("this law has no GUUB design constraints")
        return 0
    print(rep.table())
    failed = rep.failed()
    print(f"{len(failed)} constraint(s) not met" if failed else "all constraints met")
    return 0


def _report_args(p: argparse.ArgumentParser) -> None:
    from orchestrate import reports

    p.add_argument("chapter", choices=reports.CHAPTERS + ("tune",),
                   help="a thesis chapter, or 'tune': thesis against tuned SDCARC gains")
    p.add_argument("--out", type=Path, help="output folder (default runs/report-CHAPTER)")
    p.add_argument("--tuning", type=Path, help="report tune: the orchestrate tune folder (Pareto figure, front)")
    p.add_argument("--trial", type=int, help="report tune: compare this trial instead of the bundled tuned gains")


@command("report", "run a chapter's scenarios and write report.md with the thesis's numbers beside ours",
         _report_args, _run_options)
def _cmd_report(args) -> int:
    from orchestrate import reports

    out = check_folder(args.out or Path("runs") / f"report-{args.chapter}", "report --out")
    with writing_to(out):
        if args.chapter == "tune":
            from orchestrate.reports import tune

            print(tune.generate(out, args.tuning, args.trial))
            return 0
        print(reports.generate(args.chapter, out, _options(args, None), edit=_edit(args)))
    return 0


def _identify_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, help="output folder (default runs/identify)")
    p.add_argument("--only", action="append", choices=("ch4", "lugre"), help="run only this part (repeatable)")
    p.add_argument("--backend", choices=("fmu", "core"), default="fmu")


@command("identify", "offline identification: Ch. 4 square-wave LS (and Kf from the added load), Ch. 6 LuGre "
         "procedure; estimates against the plant's true values", _identify_args, _fmu_dir)
def _cmd_identify(args) -> int:
    from orchestrate.identify import experiments as identify

    parts = tuple(args.only) if args.only else ("ch4", "lugre")
    out = check_folder(args.out or Path("runs") / "identify", "identify --out")
    with writing_to(out):
        result = identify.run(out, backend=args.backend, fmu_dir=args.fmu_dir, parts=parts)
    print(identify.table(result))
    print(f"saved {out / 'identify.json'}")
    return 0


def _bench_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("runs") / "bench", help="folder for bench.json")
    p.add_argument("--scenario", help="scenario name or .toml (default benchmarks/ch2-p2p-sdcarc-estimator.toml: "
                   "ch2-p2p-sdcarc with the estimator connected)")
    p.add_argument("--stop-time", type=float, default=20.0, help="simulated time per row [s] (default 20)")
    p.add_argument("--repeat", type=int, default=5, help="passes over every row (default 5); each ratio is the "
                   "median of the per-pass ratios, with its spread")
    p.add_argument("--instructions", action="store_true", help="also count instructions per step of the floor, "
                   "loop and core rows under valgrind (load-independent; a few minutes)")


@command("bench", "time the closed loop against the FMI floor, fmpy, the cores and libcosim", _bench_args,
         _fmu_dir)
def _cmd_bench(args) -> int:
    from orchestrate import bench

    name = args.scenario or bench.default_scenario()
    print(f"bench scenario: {name}", flush=True)  # which loop was used, before the long run
    report = bench.run_bench(name, stop_time=args.stop_time, out=args.out, fmu_dir=args.fmu_dir,
                             repeat=args.repeat, instructions=args.instructions, progress=lambda m: print(f"  {m}", file=sys.stderr, flush=True))
    print(bench.table(report))
    print(f"written {args.out / 'bench.json'}")
    return 0


def _sweep_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="sweep spec: a .toml path or a bundled name (orchestrate/sweeps/)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: CPU count)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--backend", choices=("dask", "processes"), default="dask",
                   help="local executor: a Dask LocalCluster (default) or a process pool")
    p.add_argument("--out", type=Path, help="output folder (default runs/sweeps/SPEC)")
    p.add_argument("--fresh", action="store_true", help="discard earlier results instead of resuming")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


@command("sweep", "run a grid / Monte-Carlo sweep (SPEC.toml) on parallel workers", _sweep_args, _fmu_dir)
def _cmd_sweep(args) -> int:
    from orchestrate import sweep

    spec = sweep.load_spec(args.spec)
    out = args.out or Path("runs") / "sweeps" / spec.name
    where = args.scheduler or f"{args.workers or os.cpu_count()} local worker(s) ({args.backend})"
    print(f"sweep {spec.name}: scenario {spec.scenario}, {len(sweep.runs(spec))} runs, backend {spec.backend}, "
          f"on {where}", flush=True)
    summary = sweep.sweep(spec, out, workers=args.workers, scheduler=args.scheduler, backend=args.backend,
                          fresh=args.fresh, progress=not args.no_progress, fmu_dir=args.fmu_dir)
    print(json.dumps(summary, indent=2))
    return 0 if summary["error"] == 0 else 1


def _tune_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=int, required=True, help="candidates to evaluate (trial 0: the scenario's "
                   "own gains)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: CPU count; 1: "
                   "in this process)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--seed", type=int, default=0, help="optimizer seed (default 0)")
    p.add_argument("--objective", choices=("eM", "L2e"), default="eM", help="first objective (Cu is the second)")
    p.add_argument("--aggregate", choices=("worst", "mean", "ratio"), default="worst",
                   help="over the robustness conditions: worst value (default), mean, or worst ratio to the "
                   "scenario's own gains in the same condition")
    p.add_argument("--param", action="append", default=[], metavar="NAME[=LOW:HIGH]",
                   help="tune only this design parameter, optionally within other bounds (repeatable; "
                   "default: the law's whole search space; L12's bounds are of L12/L11)")
    p.add_argument("--stop-time", type=float, default=10.0, help="simulated time per run [s] (default 10)")
    p.add_argument("--backend", choices=("core", "fmu"), default="core", help="cores in-process (default) or FMUs")
    p.add_argument("--sampler", choices=("tpe", "nsga2", "random"), default="tpe",
                   help="optimizer (default tpe: Optuna's multi-objective TPE with constraints)")
    p.add_argument("--out", type=Path, help="output folder (default runs/tune/SCENARIO)")
    p.add_argument("--fresh", action="store_true", help="discard earlier trials instead of resuming")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


@command("tune", "search the law's gains by simulation inside its GUUB design constraints (Pareto eM/Cu)",
         _scenario, _tune_args, _fmu_dir)
def _cmd_tune(args) -> int:
    from orchestrate import tune

    params = {}
    for item in args.param:
        name, eq, bounds = item.partition("=")
        lo, colon, hi = bounds.partition(":")
        try:
            params[name] = (float(lo), float(hi)) if eq else None
        except ValueError:
            raise api.ConfigurationError([f"--param {item!r}: expected NAME or NAME=LOW:HIGH"]) from None
        if eq and not colon:
            raise api.ConfigurationError([f"--param {item!r}: expected NAME or NAME=LOW:HIGH"])
    out = args.out or Path("runs") / "tune" / Path(args.scenario).stem
    res = tune.tune(args.scenario, args.trials, out, workers=args.workers, scheduler=args.scheduler,
                    params=params or None, seed=args.seed, objective=args.objective, aggregate=args.aggregate,
                    stop_time=args.stop_time, backend=args.backend, sampler=args.sampler, fresh=args.fresh,
                    progress=not args.no_progress, fmu_dir=args.fmu_dir)
    print(json.dumps(res.summary(), indent=2))
    return 0 if res.best is not None else 1


def _soak_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="ch2-p2p-pid")
    p.add_argument("--sim-time", type=float, default=3600.0, help="simulated time [s] (default 3600)")
    p.add_argument("--window", type=float, default=60.0, help="report window [s of simulated time]")
    p.add_argument("--backend", choices=("fmu", "core"), default="fmu")
    p.add_argument("--out", type=Path, help="write the report as JSON here")


@command("soak", "run the closed loop for a long simulated time; report memory, step time and error at start "
         "and end", _soak_args, _fmu_dir)
def _cmd_soak(args) -> int:
    from orchestrate import soak

    def show(w):
        print(f"t = {w['t_end_s']:9.1f} s  {w['us_per_step']:7.2f} us/step ({w['cpu_us_per_step']:.2f} CPU)  "
              f"max|e| = {w['max_abs_error_um']:8.3f} um  RSS = {w['rss_mb']:7.2f} MB", flush=True)

    try:
        rep = soak.soak(args.scenario, args.sim_time, args.window, args.fmu_dir, args.backend, show)
    except soak.SoakError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(json.dumps({k: v for k, v in rep.items() if k != "windows"}, indent=2))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rep, indent=2) + "\n")
    return 0 if rep["ok"] else 1


# -- the parser and the entry point --------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="orchestrate", description=__doc__.splitlines()[0])
    ap.add_argument("--debug", action="store_true", help="show tracebacks and FMU debug messages")
    sub = ap.add_subparsers(dest="command", required=True)
    for name, help_, arguments, fn in _COMMANDS:
        p = sub.add_parser(name, help=help_)
        for add in arguments:
            add(p)
        p.set_defaults(func=fn)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.debug else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        # SIGTERM as an exception, not the default death: the extraction folders' atexit cleanup still runs
        with stopping_on(signal.SIGINT, signal.SIGTERM):
            return args.func(args)
    except api.USER_ERRORS as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:
        print(f"interrupted ({e.name})", file=sys.stderr)
        return e.exit_status
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except OutputError as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 1
    except MemoryError as e:
        if args.debug:
            raise
        print(f"error: orchestrate {args.command}: the process ran out of memory (MemoryError"
              f"{': ' if str(e) else ''}{e}); a shorter run, fewer workers or an output folder (--out) to "
              "stream the results need less", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
