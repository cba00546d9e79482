"""orchestrate: run, check, export and study SARC-FMI co-simulation scenarios from the command line.

The command line is a thin layer over the Python API (orchestrate.api) and tools. Every subcommand is
one function ``(args) -> exit status`` registered with :func:`command`: its docstring is the
subcommand's description (plain text: help shows it as written), ``example`` its epilog, and the
argument groups it names add its options; the global flags (``--debug``, ``--quiet``) are accepted
before and after the subcommand. Errors a user can fix (:data:`orchestrate.errors.USER_ERRORS`: unknown
scenario, bad parameter, malformed system or sweep spec, a missing extra) are printed as one message
naming what is wrong, with exit status 2; a run that
fails midway keeps its results, writes ``failure.json`` and exits with status 1. SIGINT and SIGTERM stop
a run between two steps: its results so far and a ``failure.json`` ("interrupted at t = …") are written
and the exit status is 130 or 143 (128 + the signal); any other command unwinds (cleanup runs) with the
same status. Output into a closed pipe (``orchestrate list | head``) ends the command quietly with
status 141 (128 + SIGPIPE, as a shell reports a command killed by it). No tracebacks unless ``--debug``.
"""
from __future__ import annotations

import argparse
import inspect
import json
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from fmus import __version__
from orchestrate import api, progress
from orchestrate.cosim.interrupt import Interrupted, stopping_on
from orchestrate.cosim.plan import MAX_RATE_RATIO
from orchestrate.errors import USER_ERRORS
from orchestrate.outputs import FAILED_DIR, OutputError, check_file, check_folder, writing_to
from orchestrate.scenario import RunOptions, parse_set

__all__ = ["main", "build_parser"]

log = logging.getLogger("orchestrate")

Handler = Callable[[argparse.Namespace], int]
Arguments = Callable[[argparse.ArgumentParser], None]


@dataclass(frozen=True)
class Command:
    name: str
    help: str
    arguments: tuple[Arguments, ...]
    func: Handler
    example: str


_COMMANDS: list[Command] = []


def command(name: str, help: str, *arguments: Arguments, example: str = ""):
    """Register the decorated function as subcommand ``name``: ``help`` is its line in the command list,
    its docstring its description, ``example`` (one command per line) its epilog; ``arguments`` add its
    options."""
    def register(fn: Handler) -> Handler:
        _COMMANDS.append(Command(name, help, arguments, fn, example))
        return fn
    return register


# -- argument groups -----------------------------------------------------------------------------------

def _scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="a bundled scenario (orchestrate list), or a .toml, .ssd or .ssp file")


def _fmu_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fmu-dir", type=Path, help="where the FMUs are (default $SARC_FMU_DIR, else dist/fmus in a "
                   "checkout, else the user cache folder, where they are built on first use)")


def _edits(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", default=[], metavar="COMP.PARAM=VALUE",
                   help="override a parameter, e.g. plant.m=4 or controller.sdcarc.k1=900, or a signal entry, "
                   "signal.plant.u_dist.values.1=0.5 (repeatable; 'orchestrate info SCENARIO' lists the parameters)")
    p.add_argument("--replace", action="append", default=[], metavar="COMP=PATH.fmu",
                   help="replace a component's FMU by a compatible one (repeatable)")
    p.add_argument("--add", action="append", default=[], metavar="NAME=PATH.fmu",
                   help="add a component (repeatable)")
    p.add_argument("--connect", action="append", default=[], metavar="'A.OUT->B.IN'",
                   help="connect an output to an input, replacing any connection into that input (repeatable)")
    p.add_argument("--rate", action="append", default=[], metavar="COMP=HZ",
                   help="step a component at its own rate, an integer multiple or divisor of the base rate, at "
                   f"most {MAX_RATE_RATIO}x faster or slower (repeatable; multi-rate)")


def _horizon(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stop-time", type=float, help="simulated time [s] (default: the scenario's)")
    p.add_argument("--step-size", type=float, help="communication step [s] (default: the scenario's, 1/2500)")


def _backend(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=("fmu", "core"), default="fmu",
                   help="run the FMUs (default) or the same cores in-process")


def _stepping(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scheme", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                   help="stepping order (default gauss-seidel: no extra delay from controller to plant)")
    _backend(p)
    p.add_argument("--loop", choices=("auto", "compiled", "python"), default="auto",
                   help="this master's stepping loop: compiled when every component is an FMU (auto, the default), "
                        "compiled (refused otherwise), or python (the reference loop, the same calls from Python)")
    p.add_argument("--engine", choices=("ours", "libcosim", "ecos", "omsimulator"), default="ours",
                   help="this master (default), or OSP libcosim or ecos (both Jacobi) or OMSimulator (Gauss-Seidel) "
                        "on the exported SSP")


def _recording(p: argparse.ArgumentParser) -> None:
    p.add_argument("--record-rate", type=float, metavar="HZ",
                   help="record results.csv at this rate on the run's grid (default: the base rate 1/step-size)")
    p.add_argument("--record-all", action="store_true",
                   help="write every output of every component to results.csv (default: connected signals, "
                   "scheduled inputs, index signals and the scenario's record list)")
    _record(p)


def _run_options(p: argparse.ArgumentParser) -> None:
    """The options of a run: its edits, horizon, stepping, recording and FMU folder."""
    for add in (_edits, _horizon, _stepping, _recording, _fmu_dir):
        add(p)


def _record(p: argparse.ArgumentParser) -> None:
    p.add_argument("--record", action="append", default=[], metavar="PATTERN",
                   help="also write these signals to results.csv: 'comp.var' or a glob such as 'plant.*' "
                   "(repeatable; a pattern matching no signal is refused before the run)")


def _inputs(p: argparse.ArgumentParser) -> None:
    p.add_argument("--input-file", action="append", default=[], type=Path, metavar="CSV",
                   help="drive inputs from a time table: a header 'time,comp.input,...', rows of numbers; each "
                   "column replaces its input's connection (repeatable)")
    p.add_argument("--interpolation", choices=("linear", "hold"), default="linear",
                   help="between the rows of --input-file: linear (default) or hold (zero-order hold); a time "
                   "given twice is a step, as in fmpy")


def _input_tables(args) -> tuple:
    return tuple(api.read_inputs(path, args.interpolation) for path in getattr(args, "input_file", []))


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
    """The run options of the command line; a command that does not offer an option runs its default."""
    given = {f: getattr(args, f) for f in ("stop_time", "step_size", "scheme", "backend", "loop", "engine", "fmu_dir",
                                           "record_all", "record_rate") if getattr(args, f, None) is not None}
    return RunOptions(out=out, record_rate_label="--record-rate", record=tuple(getattr(args, "record", ())),
                      inputs=_input_tables(args), **given)


# -- subcommands ---------------------------------------------------------------------------------------

@command("list", "list the bundled scenarios", example="orchestrate list\norchestrate list | grep ch3")
def _cmd_list(args) -> int:
    """List the bundled scenarios, one a line: its name (what run, info, design, export and tune take)
    and its description."""
    for name in api.scenarios():
        print(f"{name:28s} {api.load(name).description}")
    return 0


def _info_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the description as JSON (for scripts)")
    p.add_argument("--all", action="store_true",
                   help="also the parameters of the laws and methods the scenario does not select")


@command("info", "show what a scenario runs: components, parameters with values and sources, wiring",
         _scenario, _info_args, _edits, _horizon, _backend, _fmu_dir,
         example="orchestrate info ch2-p2p-sdcarc\norchestrate info ch2-p2p-sdcarc --set plant.m=4 --json | jq "
                 "'.parameters[] | select(.component == \"plant\")'")
def _cmd_info(args) -> int:
    """Show a scenario as it would run, with the same edits as run: its components and their FMU files,
    every parameter with its effective value, unit, allowed range and where the value comes from (FMU
    default, the system's bindings, the scenario file, --set), the connections, the input signals, the
    rates and the signals results.csv records. Checks the configuration as a run would (exit 2 naming
    every problem), and runs nothing."""
    desc = _edited(args).describe(_options(args, None))
    print(json.dumps(desc.to_dict(), indent=2) if args.json else desc.text(unused=args.all))
    return 0


def _build_args(p: argparse.ArgumentParser) -> None:
    from fmubuild.build import DEFAULT_DEST

    p.add_argument("--dest", type=Path, default=None,
                   help=f"the folder the FMUs are written into (default $SARC_FMU_DIR, else {DEFAULT_DEST})")
    p.add_argument("--runtime", action="store_true",
                   help="first build the Python runtime the FMUs carry for hosts without Python, as `make runtime` "
                   "does (CPython from Debian's source: needs apt-get and dpkg-dev, about 6 min once, then cached)")
    p.add_argument("names", nargs="*", help="FMUs to build (default all)")


@command("build", "build the FMUs (into dist/fmus/ in a checkout, else the user cache folder)", _build_args,
         example="orchestrate build\norchestrate build Plant Controller --dest /tmp/fmus\norchestrate build --runtime")
def _cmd_build(args) -> int:
    """Build this project's FMUs (all, or those named) into a folder; the runs find them there, or where
    --fmu-dir or SARC_FMU_DIR says. With --runtime, first the Python runtime the FMUs carry for C hosts."""
    from fmubuild import build, runtime, toolchain

    if args.runtime:
        if f"{sys.version_info[0]}.{sys.version_info[1]}" != runtime.VERSION:
            print(f"error: orchestrate build --runtime: the bundled runtime is CPython {runtime.VERSION}, whose "
                  f"standard library is compiled by the building interpreter: run it from a Python {runtime.VERSION} "
                  f"venv (this is {sys.version_info[0]}.{sys.version_info[1]})", file=sys.stderr)
            return 2
        try:
            print(runtime.build())
        except (runtime.RuntimeUnavailable, toolchain.ToolchainUnavailable) as exc:
            print(f"error: orchestrate build --runtime: {exc}", file=sys.stderr)
            return 1
    for path in build.build(args.dest, args.names or None):
        print(path)
    return 0


def _out(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, help="output folder (default runs/SCENARIO)")


@command("run", "run a scenario (name from 'orchestrate list', or a .toml/.ssd/.ssp path)", _scenario, _out,
         _run_options, _inputs, example="orchestrate run ch2-p2p-pid\n"
         "orchestrate run ch2-p2p-sdcarc --stop-time 5 --set plant.m=4 --backend core --out runs/heavy\n"
         "orchestrate run ch2-p2p-pid --record 'plant.*' --input-file measured.csv")
def _cmd_run(args) -> int:
    """Run a scenario and write results.csv, metrics.json and tracking.png into the output folder; print
    the indices. A run that fails keeps its results so far and failure.json (exit 1); where an earlier
    run's results are, they stay, and the failed run's go to OUT/failed/."""
    scen = _edited(args)
    out = args.out or Path("runs") / scen.name
    started = time.time()
    opts = _options(args, out)
    _say_replaced(scen, opts)
    try:
        res = api.simulate(scen, opts)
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
        if "metrics_error" not in res.metrics:  # a run that failed before its first row has no indices to show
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


def _say_replaced(scen: api.Scenario, opts: RunOptions) -> None:
    """Name the connections the input tables replace (what the run does differently from the scenario)."""
    driven = {c: t.source for t in opts.inputs for c in t.columns}
    if not driven:
        return
    for k in scen.system().connections:
        target = f"{k.end_element}.{k.end_connector}"
        if target in driven:
            print(f"note: {driven[target]} drives {target} in place of the connection {k}", file=sys.stderr)


def _plot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run's folder (orchestrate run --out)")
    p.add_argument("signals", nargs="+", metavar="SIGNAL",
                   help="signals of its results.csv: names or glob patterns, e.g. plant.x 'controller.*'")
    p.add_argument("--out", type=Path, help="the figure to write (default RUN_DIR/plot.png)")


@command("plot", "plot a run's recorded signals against time, one panel per unit, the failure marked", _plot_args,
         example="orchestrate plot runs/ch2-p2p-pid plant.x trajectory.x_d\n"
         "orchestrate plot runs/ch2-p2p-pid 'controller.*' --out controller.png")
def _cmd_plot(args) -> int:
    """Draw a run folder's recorded signals (names or glob patterns of results.csv's columns) against
    time, one panel per unit, titled with the run and its failure marked, into RUN_DIR/plot.png or --out."""
    from orchestrate import plots

    out = check_file(args.out, "plot --out") if args.out is not None else args.run_dir / "plot.png"
    with writing_to(out):
        print(plots.plot_run_folder(args.run_dir, args.signals, out))
    return 0


def _export_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="the .ssp file to write")


@command("export", "write a scenario as a self-contained SSP archive", _scenario, _export_args, _edits, _horizon,
         _fmu_dir, example="orchestrate export ch2-p2p-sdcarc --out sdcarc.ssp\n"
         "orchestrate run sdcarc.ssp --engine libcosim")
def _cmd_export(args) -> int:
    """Write a scenario, with its edits, stop time and step, as a self-contained SSP archive (its FMUs,
    every parameter bound, input signals as Signal FMUs) that OSP libcosim, ecos and OMSimulator run."""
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
    p.add_argument("--set", action="append", default=[], metavar="COMP.PARAM=VALUE",
                   help="override a parameter before the check, as run --set does (repeatable)")


@command("design", "GUUB design check of a scenario's controller: u_abd, M2, L22, tolerable h, constraints "
         "with margins", _scenario, _design_args,
         example="orchestrate design ch2-p2p-sdcarc\norchestrate design ch2-p2p-sdcarc --set controller.sdcarc.k1=900")
def _cmd_design(args) -> int:
    """Check the GUUB design constraints of the scenario's control law (spec section 3): u_abd, M2, L22,
    the largest tolerable step, every constraint with both sides and its margin. Exit status 1 when a
    constraint is not met (so a script can stop on it), 0 when all are met or the law has none."""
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
    return 1 if failed else 0


def _report_args(p: argparse.ArgumentParser) -> None:
    from orchestrate import reports

    p.add_argument("chapter", choices=reports.CHAPTERS + ("tune",),
                   help="a thesis chapter, or 'tune': thesis against tuned SDCARC gains")
    p.add_argument("--out", type=Path, help="output folder (default runs/report-CHAPTER)")
    p.add_argument("--tuning", type=Path, help="report tune: the orchestrate tune folder (Pareto figure, front)")
    p.add_argument("--trial", type=int, help="report tune: compare this trial instead of the bundled tuned gains")


@command("report", "run a chapter's scenarios and write report.md with the thesis's numbers beside ours",
         _report_args, _run_options, example="orchestrate report ch2\norchestrate report ch3 --backend core --out "
         "runs/ch3\norchestrate report tune --tuning runs/tune/ch2-p2p-sdcarc")
def _cmd_report(args) -> int:
    """Run a thesis chapter's scenarios and write report.md (the thesis's numbers beside ours, its claims
    checked) and the figures into the output folder; the run options apply to every run of the chapter."""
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
    p.add_argument("--backend", choices=("fmu", "core"), default="fmu",
                   help="run the Plant FMU (default) or its core in-process")


@command("identify", "offline identification: Ch. 4 square-wave LS (and Kf from the added load), Ch. 6 LuGre "
         "procedure; estimates against the plant's true values", _identify_args, _fmu_dir,
         example="orchestrate identify\norchestrate identify --only ch4 --backend core")
def _cmd_identify(args) -> int:
    """Identify the plant offline through the Plant FMU: the Ch. 4 square-wave least squares (and Kf from
    the added load) and the Ch. 6 LuGre procedure; prints the estimates against the plant's true values
    and writes identify.json."""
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
    p.add_argument("--scenario", help="scenario name or .toml, or a bench scenario's name (default the bundled "
                   "bench/ch2-p2p-sdcarc-estimator.toml: ch2-p2p-sdcarc with the estimator connected)")
    p.add_argument("--stop-time", type=float, default=20.0, help="simulated time per row [s] (default 20)")
    p.add_argument("--repeat", type=int, default=5, help="passes over every row (default 5); each ratio is the "
                   "median of the per-pass ratios, with its spread")
    p.add_argument("--instructions", action="store_true", help="also count instructions per step of the floor, "
                   "loop and core rows under valgrind (load-independent; a few minutes)")


@command("bench", "time the closed loop against the FMI floor, fmpy, the cores and libcosim", _bench_args,
         _fmu_dir, example="orchestrate bench\norchestrate bench --instructions\n"
         "orchestrate bench --scenario ch2-p2p-pid --stop-time 2 --repeat 2")
def _cmd_bench(args) -> int:
    """Time one closed loop per row (no-op FMUs: the FMI floor; our master; plain fmpy; the cores
    in-process; OSP libcosim), print the table and the ratios against their targets, write bench.json."""
    from orchestrate import bench

    name = args.scenario or bench.default_scenario()
    print(f"bench scenario: {name}", flush=True)  # which loop was used, before the long run
    report = bench.run_bench(name, stop_time=args.stop_time, out=args.out, fmu_dir=args.fmu_dir,
                             repeat=args.repeat, instructions=args.instructions,
                             say=(lambda m: print(f"bench: {m}", file=sys.stderr, flush=True))
                             if progress.enabled() else None)
    print(bench.table(report))
    print(f"written {args.out / 'bench.json'}")
    return 0


def _sweep_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", help="sweep spec: a .toml path or a bundled name (orchestrate/sweeps/)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: CPU count)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--executor", choices=("dask", "processes"), default=None,
                   help="local executor: a Dask LocalCluster (default) or a process pool")
    p.add_argument("--backend", choices=("fmu", "core", "dask", "processes"), metavar="{fmu,core}",
                   help="run the FMUs or the cores in-process (default: the spec's backend); 'dask' and "
                   "'processes' are the deprecated spelling of --executor")
    p.add_argument("--out", type=Path, help="output folder (default runs/sweeps/SPEC)")
    p.add_argument("--fresh", action="store_true", help="discard earlier results instead of resuming")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


@command("sweep", "run a grid / Monte-Carlo sweep (SPEC.toml) on parallel workers", _sweep_args, _fmu_dir,
         example="orchestrate sweep sdcarc-dist-mass --workers 2\n"
         "orchestrate sweep my.toml --executor processes --backend core\n"
         "orchestrate sweep my.toml --scheduler tcp://host:8786")
def _cmd_sweep(args) -> int:
    """Run every point of a sweep spec (a grid and/or seeded random samples over parameters and signal
    entries of one scenario) on parallel workers; results.csv gets a row per run as runs finish, so an
    interrupted sweep resumes; summary.png plots the metrics."""
    import dataclasses

    from orchestrate import sweep

    executor = args.executor or "dask"
    if args.backend in ("dask", "processes"):
        log.warning("sweep --backend %s is deprecated: it is --executor %s (--backend means fmu|core, as in "
                    "every command)", args.backend, args.backend)
        executor = args.executor or args.backend
    spec = sweep.load_spec(args.spec)
    if args.backend in ("fmu", "core"):
        spec = dataclasses.replace(spec, backend=args.backend)
    out = args.out or Path("runs") / "sweeps" / spec.name
    where = args.scheduler or f"{args.workers or os.cpu_count()} local worker(s) ({executor})"
    print(f"sweep {spec.name}: scenario {spec.scenario}, {len(sweep.runs(spec))} runs, backend {spec.backend}, "
          f"on {where}", flush=True)
    summary = sweep.sweep(spec, out, workers=args.workers, scheduler=args.scheduler, backend=executor,
                          fresh=args.fresh, progress=not args.no_progress and progress.enabled(), fmu_dir=args.fmu_dir)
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
         _scenario, _tune_args, _fmu_dir, example="orchestrate tune ch2-p2p-sdcarc --trials 200 --workers 2\n"
         "orchestrate tune ch2-p2p-sdcarc --trials 50 --param k1=300:1500 --objective L2e")
def _cmd_tune(args) -> int:
    """Search the design parameters of the scenario's law by simulation: every candidate's GUUB design
    check first, then runs under the robustness conditions; trials.csv holds every candidate, pareto.png
    the front, best.json the chosen point as --set keys. Resumable."""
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
                    progress=not args.no_progress and progress.enabled(), fmu_dir=args.fmu_dir)
    print(json.dumps(res.summary(), indent=2))
    return 0 if res.best is not None else 1


def _soak_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="ch2-p2p-pid",
                   help="the scenario to run (a name or a .toml/.ssd/.ssp path; default ch2-p2p-pid)")
    p.add_argument("--sim-time", type=float, default=3600.0, help="simulated time [s] (default 3600)")
    p.add_argument("--window", type=float, default=60.0,
                   help="simulated time per report line [s] (default 60): memory, step time and error per window")
    p.add_argument("--backend", choices=("fmu", "core"), default="fmu",
                   help="run the FMUs (default) or the same cores in-process")
    p.add_argument("--out", type=Path, help="write the report as JSON here")


@command("soak", "run the closed loop for a long simulated time; report memory, step time and error at start "
         "and end", _soak_args, _fmu_dir, example="orchestrate soak\n"
         "orchestrate soak --scenario ch2-p2p-sdcarc --sim-time 600 --window 30 --out runs/soak.json")
def _cmd_soak(args) -> int:
    """Run the closed loop for a long simulated time and print, window by window, memory, wall time per
    step and the largest tracking error; exit 1 when memory or step time grew, or the error of the last
    window exceeds 1.5 times that of the first ones."""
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

def _global_flags(p: argparse.ArgumentParser, default: object) -> None:
    """The flags every command takes, before or after its name; ``default``: what an absent flag sets
    (a subcommand's parser leaves the top level's value alone: ``argparse.SUPPRESS``)."""
    p.add_argument("--debug", action="store_true", default=default,
                   help="show tracebacks and FMU debug messages")
    p.add_argument("-q", "--quiet", action="store_true", default=default,
                   help="no progress (a bar on a terminal, else a line now and then, on stderr)")


def _description(fn: Handler) -> str:
    return inspect.cleandoc(fn.__doc__ or "")


def build_parser() -> argparse.ArgumentParser:
    doc = __doc__.split("\n\n")[0].replace("\n", " ")
    ap = argparse.ArgumentParser(prog="orchestrate", description=doc,
                                 epilog="'orchestrate COMMAND --help' describes a command, with an example.")
    ap.add_argument("--version", action="version", version=f"%(prog)s (sarc-fmi) {__version__}")
    _global_flags(ap, False)
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for c in _COMMANDS:
        epilog = "example:\n" + "\n".join(f"  {line}" for line in c.example.splitlines()) if c.example else None
        p = sub.add_parser(c.name, help=c.help, description=_description(c.func) or c.help, epilog=epilog,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        for add in c.arguments:
            add(p)
        _global_flags(p, argparse.SUPPRESS)
        p.set_defaults(func=c.func)
    return ap


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except BrokenPipeError:
        # the reader went away (``orchestrate list | head``): nothing more to say, and no traceback; stdout
        # is pointed at /dev/null so the interpreter's last flush does not fail again
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):  # a stdout without a file descriptor (captured): nothing to redirect
            pass
        finally:
            os.close(devnull)
        return 128 + signal.SIGPIPE


def _main(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.debug else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    progress.configure(not getattr(args, "quiet", False))
    try:
        # SIGTERM as an exception, not the default death: the extraction folders' atexit cleanup still runs
        with stopping_on(signal.SIGINT, signal.SIGTERM):
            return args.func(args)
    except USER_ERRORS as e:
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
    finally:
        progress.configure(False)  # off again, as for any library call: main may run again in this process


if __name__ == "__main__":
    sys.exit(main())
