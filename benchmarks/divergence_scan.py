"""What the divergence check costs per grid instant: its scan of one full block of a scenario's rows.

    .venv/bin/python benchmarks/divergence_scan.py [SCENARIO ...]   (default: the bench loop, ch2-p2p-pid)

Each scenario is run for 1 s (core backend); its first ``SCAN_ROWS`` rows are scanned again and again
by a check of the same plan, and the best of several timings (CPU time) is printed in µs per grid instant.
"""
from __future__ import annotations

import ctypes
import logging
import sys
import time
import timeit
from pathlib import Path

from orchestrate import api
from orchestrate.cosim import Master
from orchestrate.cosim.divergence import SCAN_ROWS, Watch
from orchestrate.scenario import RunOptions, prepare

log = logging.getLogger("orchestrate.bench")
DEFAULT = (str(Path(__file__).with_name("ch2-p2p-sdcarc-estimator.toml")), "ch2-p2p-pid")


def scan_us(name: str, repeat: int = 7, number: int = 50) -> float:
    """The best time of one scan of ``name``'s first full block, in µs per grid instant."""
    opts = RunOptions(stop_time=1.0, backend="core")
    res = api.simulate(name, opts, plot=False)
    prep = prepare(api.load(name), opts)
    plan = Master(prep.system, prep.run_config(backend="core"), prep.parameters).plan()
    watch = Watch(plan, (ctypes.c_double * len(plan.columns))())
    watch.data[:] = res.record.data[:SCAN_ROWS]

    def once() -> None:
        watch.base = 0
        watch.scan(SCAN_ROWS)

    # CPU time of this process: what other processes' load inflates least
    timer = timeit.Timer(once, timer=time.process_time)
    return min(timer.repeat(repeat=repeat, number=number)) / number / SCAN_ROWS * 1e6


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for name in argv or DEFAULT:
        log.info("%s: %.3f us per grid instant", name, scan_us(name))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
