"""What one step of the master costs, per backend, for one source tree or two run in alternation.

``python benchmarks/step_cost.py [--tree A --tree B] [--passes 7] [--stop-time 4]`` runs the bench loop
(``orchestrate bench``'s default scenario) through the master of each tree: ``floor`` (its no-op FMUs),
``loop`` (FMU backend), ``core`` (core backend), each Gauss–Seidel, and ``loop_jacobi`` / ``core_jacobi``;
each pass in a fresh process per tree, the trees in alternation and their order reversed every other
pass, so that a change of the machine's load hits both alike. A tree is a source checkout; the FMUs are
the same for both (``--fmu-dir``, default ``dist/fmus``), so only the master's code differs. Without
``--tree`` the current checkout runs.

Each row is the stepping loop's wall and CPU time (``time.process_time``) in µs per step. The summary
gives per tree and row the median over the passes and the medians of the per-pass ratios loop/floor and
loop/core; with two trees, also the median over the passes of each row's cost in the second tree over
its cost in the first, the two measured back to back.
"""
from __future__ import annotations

import argparse
import importlib.machinery
import json
import statistics
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ROWS = ("floor", "loop", "core", "loop_jacobi", "core_jacobi")


def one_pass(fmu_dir: Path, stop_time: float, noop_dir: Path) -> dict[str, tuple[float, float]]:
    """row -> (wall µs/step, CPU µs/step) of one run of each row, in this process."""
    from orchestrate import bench, scenario
    from orchestrate.cosim import Master

    prep = scenario.prepare(scenario.load(bench.default_scenario()),
                            scenario.RunOptions(stop_time=stop_time, fmu_dir=fmu_dir))
    cfg = prep.run_config(stop_row=False)
    noop = bench.build_noop_fmus(prep.system, fmu_dir, noop_dir)
    runs = {"floor": (noop, {}, cfg), "loop": (prep.system, prep.parameters, cfg),
            "core": (prep.system, prep.parameters, replace(cfg, backend="core")),
            "loop_jacobi": (prep.system, prep.parameters, replace(cfg, scheme="jacobi")),
            "core_jacobi": (prep.system, prep.parameters, replace(cfg, backend="core", scheme="jacobi"))}
    out = {}
    for row in ROWS:
        system, params, c = runs[row]
        r = Master(system, c, params).run()
        if r.failure is not None:
            raise RuntimeError(f"{row}: {r.failure['message']}")
        out[row] = (1e6 * r.loop_s / r.steps, 1e6 * r.loop_cpu_s / r.steps)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", action="append", type=Path, help="a source tree (give two to compare)")
    ap.add_argument("--passes", type=int, default=7)
    ap.add_argument("--stop-time", type=float, default=4.0)
    ap.add_argument("--fmu-dir", type=Path, default=ROOT / "dist" / "fmus")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        # the tree's packages, not the installed checkout's: an editable install's import finder comes
        # before the path's, whatever PYTHONPATH says
        tree = Path.cwd()
        sys.path.insert(0, str(tree))
        sys.meta_path.insert(0, importlib.machinery.PathFinder)
        import fmus
        import orchestrate

        if not Path(orchestrate.__file__).resolve().is_relative_to(tree):
            raise SystemExit(f"step_cost: imported {orchestrate.__file__}, not the tree {tree}'s")
        # the cores' kernels interpreted would make the tree's core backend several times slower
        interpreted = [k for k in fmus.KERNELS if not any((tree / "fmus").glob(f"{k[:-3]}.*.so"))]
        if interpreted:
            raise SystemExit(f"step_cost: {tree}: kernels not compiled ({', '.join(interpreted)}): run "
                             "'orchestrate build' there")
        with tempfile.TemporaryDirectory(prefix="step_cost_") as tmp:
            print(json.dumps(one_pass(args.fmu_dir.resolve(), args.stop_time, Path(tmp))))
        return 0
    trees = [t.resolve() for t in (args.tree or [ROOT])]
    seen: dict[Path, list[dict]] = {t: [] for t in trees}
    for i in range(args.passes):
        for tree in (trees if i % 2 == 0 else trees[::-1]):
            p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", "--stop-time",
                                str(args.stop_time), "--fmu-dir", str(args.fmu_dir.resolve())],
                               capture_output=True, text=True, cwd=tree)
            if p.returncode != 0:
                sys.stderr.write(p.stderr)
                return 1
            seen[tree].append(json.loads(p.stdout.strip().splitlines()[-1]))
            print(f"pass {i + 1}/{args.passes} {tree}: " + ", ".join(
                f"{r} {w:.2f}/{c:.2f}" for r, (w, c) in seen[tree][-1].items()), file=sys.stderr, flush=True)
    summary = {}
    for tree, passes in seen.items():
        med = {row: {"wall_us": statistics.median(p[row][0] for p in passes),
                     "cpu_us": statistics.median(p[row][1] for p in passes)} for row in ROWS}
        ratios = {}
        for name, (a, b) in {"loop_over_floor": ("loop", "floor"), "loop_over_core": ("loop", "core")}.items():
            for k, kind in ((0, "wall"), (1, "cpu")):
                ratios[f"{name}_{kind}"] = statistics.median(p[a][k] / p[b][k] for p in passes)
        summary[str(tree)] = {"median_us_per_step": med, "median_ratios": ratios, "passes": len(passes)}
    if len(trees) == 2:
        a, b = seen[trees[0]], seen[trees[1]]
        summary["second_over_first"] = {row: {kind: statistics.median(y[row][k] / x[row][k] for x, y in zip(a, b))
                                              for k, kind in ((0, "wall"), (1, "cpu"))} for row in ROWS}
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
