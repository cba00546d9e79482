"""``orchestrate``: build the FMUs, list and run scenarios (and the chapter tools registered below).

Errors a user can fix (unknown scenario, bad parameter, malformed system) are printed as one message
naming what is wrong, with exit status 2; a run that fails midway keeps its results, writes
``failure.json`` and exits with status 1. No tracebacks unless ``--debug``.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from orchestrate.engine import ConfigurationError
from orchestrate.scenario import ScenarioError, parse_set
from orchestrate.ssp import SSPError

log = logging.getLogger("orchestrate")
USER_ERRORS = (ConfigurationError, ScenarioError, SSPError)


def _cmd_list(args) -> int:
    from orchestrate import scenario

    for name in scenario.names():
        s = scenario.load(name)
        print(f"{name:28s} {s.description}")
    return 0


def _cmd_build(args) -> int:
    from fmus import build

    for path in build.build(args.dest, args.names or None):
        print(path)
    return 0


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stop-time", type=float, help="simulated time [s] (default: the scenario's)")
    p.add_argument("--step-size", type=float, help="communication step [s] (default: the scenario's, 1/2500)")
    p.add_argument("--set", action="append", default=[], metavar="COMP.PARAM=VALUE",
                   help="override a parameter (repeatable)")
    p.add_argument("--replace", action="append", default=[], metavar="COMP=PATH.fmu",
                   help="replace a component's FMU by a compatible one (repeatable)")
    p.add_argument("--add", action="append", default=[], metavar="NAME=PATH.fmu",
                   help="add a component (repeatable)")
    p.add_argument("--connect", action="append", default=[], metavar="'A.OUT->B.IN'",
                   help="connect an output to an input, replacing any connection into that input (repeatable)")
    p.add_argument("--scheme", choices=("gauss-seidel", "jacobi"), default="gauss-seidel",
                   help="stepping order (default gauss-seidel: no extra delay from controller to plant)")
    p.add_argument("--backend", choices=("fmu", "core"), default="fmu",
                   help="run the FMUs through fmpy (default) or the same cores in-process")
    p.add_argument("--engine", choices=("ours", "libcosim"), default="ours",
                   help="this master (default) or OSP libcosim on the exported SSP (Jacobi)")
    p.add_argument("--record-all", action="store_true",
                   help="write every output of every component to results.csv (default: connected signals, "
                   "scheduled inputs, index signals and the scenario's record list)")
    p.add_argument("--fmu-dir", type=Path, help="where the system's resources/*.fmu are (default dist/fmus)")


def _run_options(args, out: Path | None):
    from orchestrate.run import RunOptions

    return RunOptions(out=out, stop_time=args.stop_time, step_size=args.step_size, set=parse_set(args.set),
                      replace=tuple(args.replace), add=tuple(args.add), connect=tuple(args.connect),
                      scheme=args.scheme, backend=args.backend, engine=args.engine, fmu_dir=args.fmu_dir,
                      record_all=args.record_all)


def _cmd_run(args) -> int:
    from orchestrate import run, scenario

    scen = scenario.load(args.scenario)
    out = args.out or Path("runs") / scen.name
    outcome = run.run(scen, _run_options(args, out))
    print(json.dumps(outcome.metrics, indent=2))
    print(f"results in {out}/ (results.csv, metrics.json" + (", tracking.png" if (out / "tracking.png").exists()
                                                             else "") + ")")
    if not outcome.ok:
        f = outcome.result.failure
        print(f"error: run failed: {f['message']}", file=sys.stderr)
        for line in f["last_log_messages"][-5:]:
            print(f"  {f['component']}: {line}", file=sys.stderr)
        print(f"partial results ({outcome.result.steps} steps) and failure.json kept in {out}/", file=sys.stderr)
        return 1
    return 0


def _cmd_bench(args) -> int:
    from orchestrate import bench

    name = args.scenario or bench.default_scenario()
    print(f"bench scenario: {name}", flush=True)  # which loop was used, before the long run
    report = bench.run_bench(name, stop_time=args.stop_time, out=args.out, fmu_dir=args.fmu_dir,
                             repeat=args.repeat, progress=lambda m: print(f"  {m}", file=sys.stderr, flush=True))
    print(bench.table(report))
    print(f"written {args.out / 'bench.json'}")
    return 0


def _cmd_sweep(args) -> int:
    from orchestrate import sweep

    try:
        return sweep.main(args)
    except sweep.SweepError as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
def _cmd_export(args) -> int:
    from orchestrate import export, scenario

    scen = scenario.load(args.scenario)
    out = export.export(scen, args.out, _run_options(args, None))
    print(out)
    return 0


def _cmd_report(args) -> int:
    from orchestrate import report

    out = args.out or Path("runs") / f"report-{args.chapter}"
    path = report.generate(args.chapter, out, _run_options(args, None))
    print(path)
    return 0


def design_report(scen, overrides: dict | None = None, h: float | None = None):
    """The controller's GUUB design check for a scenario, with the trajectory's own limits.

    Returns (report or None, notes). The controller FMU runs the same check with its own
    ``<law>.v_d_max``/``a_d_max``; a note says when those differ from the trajectory's limits.
    """
    from fmus.controller.block import COMMON, Controller
    from fmus.controller.design import check_law
    from fmus.controller.laws import LAWS
    from fmus.trajectory.profiles import Trajectory

    system = scen.system()
    merged = scen.with_parameters(overrides or {}).parameters
    values = {}
    for name in ("controller", "trajectory"):
        try:
            comp = system.component(name)
        except KeyError:
            raise ConfigurationError([f"scenario {scen.name}: no component '{name}' to design for"]) from None
        values[name] = {**comp.parameters, **merged.get(name, {})}
    ctrl = Controller(**values["controller"])
    cfg = ctrl.cfg._asdict()
    law = LAWS[cfg["law"]]
    own = {p.name: cfg[f"{law.NAME}__{p.name}"] for p in law.PARAMS}
    common = {p.name: cfg[p.name] for p in COMMON}
    notes = []
    traj = Trajectory(**values["trajectory"])
    v_max, a_max = traj.limits()
    if "v_d_max" in own:
        if (own["v_d_max"], own["a_d_max"]) != (v_max, a_max):
            notes.append(f"the law's design limits ({law.NAME}.v_d_max = {own['v_d_max']:g} m/s, a_d_max = "
                         f"{own['a_d_max']:g} m/s2) differ from the trajectory's ({v_max:g} m/s, {a_max:g} m/s2); "
                         "the check below uses the trajectory's, the controller FMU uses its own")
        own = {**own, "v_d_max": v_max, "a_d_max": a_max}
    return check_law(law.NAME, own, common, h=h), notes


def _cmd_design(args) -> int:
    from orchestrate import scenario

    scen = scenario.load(args.scenario)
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


def _cmd_identify(args) -> int:
    from orchestrate import identify

    parts = tuple(args.only) if args.only else ("ch4", "lugre")
    out = args.out or Path("runs") / "identify"
    result = identify.run(out, backend=args.backend, fmu_dir=args.fmu_dir, parts=parts)
    print(identify.table(result))
    print(f"saved {out / 'identify.json'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="orchestrate", description=__doc__.splitlines()[0])
    ap.add_argument("--debug", action="store_true", help="show tracebacks and FMU debug messages")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("list", help="list the bundled scenarios")
    p.set_defaults(func=_cmd_list)

    from fmus.build import DEFAULT_DEST

    p = sub.add_parser("build", help="build the FMUs into dist/fmus/")
    p.add_argument("--dest", type=Path, default=DEFAULT_DEST)
    p.add_argument("names", nargs="*")
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser("run", help="run a scenario (name from 'orchestrate list', or a .toml path)")
    p.add_argument("scenario")
    p.add_argument("--out", type=Path, help="output folder (default runs/SCENARIO)")
    _add_run_options(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("bench", help="time the closed loop against the FMI floor, fmpy, the cores and libcosim")
    p.add_argument("--out", type=Path, default=Path("runs") / "bench", help="folder for bench.json")
    p.add_argument("--scenario", help="scenario name or .toml (default benchmarks/ch2-p2p-sdcarc-estimator.toml: "
                   "ch2-p2p-sdcarc with the estimator connected)")
    p.add_argument("--stop-time", type=float, default=20.0, help="simulated time per row [s] (default 20)")
    p.add_argument("--repeat", type=int, default=3, help="runs per row, fastest kept (default 3)")
    p.add_argument("--fmu-dir", type=Path, help="where the FMUs are (default dist/fmus)")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("sweep", help="run a grid / Monte-Carlo sweep (SPEC.toml) on parallel workers")
    p.add_argument("spec", help="sweep spec: a .toml path or a bundled name (orchestrate/sweeps/)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: CPU count)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler, e.g. tcp://host:8786")
    p.add_argument("--backend", choices=("dask", "processes"), default="dask",
                   help="local executor: a Dask LocalCluster (default) or a process pool")
    p.add_argument("--out", type=Path, help="output folder (default runs/sweeps/SPEC)")
    p.add_argument("--fresh", action="store_true", help="discard earlier results instead of resuming")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--fmu-dir", type=Path, help="where the FMUs are (default dist/fmus)")
    p.set_defaults(func=_cmd_sweep)
    p = sub.add_parser("export", help="write a scenario as a self-contained SSP archive")
    p.add_argument("scenario")
    p.add_argument("--out", type=Path, required=True, help="the .ssp file to write")
    _add_run_options(p)
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("report", help="run a chapter's scenarios and write report.md with the thesis's numbers beside ours")
    p.add_argument("chapter", help="ch2, ch3, ch4 or ch5")
    p.add_argument("--out", type=Path, help="output folder (default runs/report-CHAPTER)")
    _add_run_options(p)
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("design", help="GUUB design check of a scenario's controller: u_abd, M2, L22, tolerable h, "
                       "constraints with margins")
    p.add_argument("scenario")
    p.add_argument("--set", action="append", default=[], metavar="COMP.PARAM=VALUE")
    p.set_defaults(func=_cmd_design)

    p = sub.add_parser("identify", help="offline identification: Ch. 4 square-wave LS (and Kf from the added "
                       "load), Ch. 6 LuGre procedure; estimates against the plant's true values")
    p.add_argument("--out", type=Path, help="output folder (default runs/identify)")
    p.add_argument("--only", action="append", choices=("ch4", "lugre"), help="run only this part (repeatable)")
    p.add_argument("--backend", choices=("fmu", "core"), default="fmu")
    p.add_argument("--fmu-dir", type=Path)
    p.set_defaults(func=_cmd_identify)

    from orchestrate import soak

    soak.add_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.debug else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except USER_ERRORS as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
