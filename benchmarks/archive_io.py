"""What the exact outputs cost: ``orchestrate export`` with FMU variants against plain copies, and writing
``results.csv`` with every double exact against the old fixed ``%.15g`` (``python benchmarks/archive_io.py``).

Export: the scenario written ``--repeat`` times each way, alternating; plain copies are what the export
did before the variants (the defaults carried patched to none). CSV: one run on the core backend, then
its rows written both ways, alternating. The least time of each is printed, with the file sizes.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from orchestrate import api, export


def _least(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="ch2-p2p-dist1v-sdcarc", help="scenario to export")
    ap.add_argument("--run", default="ch2-p2p-sdcarc", help="scenario whose 40 s run is written as CSV")
    ap.add_argument("--record-all", action="store_true", help="write every output, not the default columns")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="sarc_archive_io_") as tmp:
        carried = export.carried_defaults
        times = {"variants": float("inf"), "plain copies": float("inf")}
        for _ in range(args.repeat):
            for mode in times:
                export.carried_defaults = carried if mode == "variants" else (lambda *a: {})
                out = Path(tmp, f"{mode.replace(' ', '_')}.ssp")
                try:
                    times[mode] = min(times[mode], _least(lambda: api.export_ssp(args.scenario, out), 1))
                finally:
                    export.carried_defaults = carried
        for mode, t in times.items():
            size = Path(tmp, f"{mode.replace(' ', '_')}.ssp").stat().st_size / 1e6
            print(f"export {args.scenario} with {mode}: {t:.2f} s, {size:.1f} MB")

        res = api.simulate(args.run, backend="core", plot=False, record_all=args.record_all)
        rec, cols = res.record, res.recorded_columns()
        idx = [rec.columns.index(c) for c in cols]
        old, new = Path(tmp, "old.csv"), Path(tmp, "new.csv")
        header = ",".join(["time"] + cols)
        t_old = t_new = float("inf")
        for _ in range(args.repeat):
            t_old = min(t_old, _least(lambda: np.savetxt(old, np.column_stack([rec.time, rec.data[:, idx]]),
                                                         delimiter=",", header=header, comments="", fmt="%.15g"), 1))
            t_new = min(t_new, _least(lambda: rec.write_csv(new, cols), 1))
        print(f"results.csv of {args.run} ({len(rec.time)} rows, time + {len(cols)} columns): %.15g {t_old:.2f} s "
              f"{old.stat().st_size / 1e6:.1f} MB; exact (repr) {t_new:.2f} s {new.stat().st_size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
