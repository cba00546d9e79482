"""What resuming a tuning run costs (``python benchmarks/tune_resume.py [--trials 100]``): a finished run
of ``--trials`` trials on ch2-p2p-sdcarc (two conditions, 0.1 s runs, core backend) resumed with every
trial stored, which replays the optimizer over ``trials.csv``; then the same number of trials of a
synthetic study (9 log-uniform parameters, two objectives, TPE as ``tune`` configures it) in memory and in
Optuna's journal storage, and whether the trials asked after loading the journal are those of an
uninterrupted study (with a fresh sampler, and with the sampler pickled beside the journal).
"""
from __future__ import annotations

import argparse
import cProfile
import math
import pickle
import pstats
import tempfile
import time
from pathlib import Path

import optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend

from orchestrate import tune

SPACE = {f"x{i}": optuna.distributions.FloatDistribution(1e-3, 1e3, log=True) for i in range(9)}


def _sampler():
    return optuna.samplers.TPESampler(seed=0, multivariate=True, constant_liar=True, n_startup_trials=10)


def _trials(study, n: int) -> list[dict]:
    asked = []
    for _ in range(n):
        t = study.ask(SPACE)
        study.tell(t, [sum(math.log(v) ** 2 for v in t.params.values()),
                       sum(abs(math.log(v) - 1) for v in t.params.values())])
        asked.append(t.params)
    return asked


def _study(storage=None, sampler=None):
    return optuna.create_study(directions=["minimize"] * 2, sampler=sampler or _sampler(), storage=storage,
                               study_name="bench", load_if_exists=True)


def resume_by_replay(trials: int) -> None:
    conditions = (tune.Condition("nominal"), tune.Condition("m_high", {"plant.m": 4.2}))
    opts = dict(workers=1, stop_time=0.1, conditions=conditions, progress=False)
    out = Path(tempfile.mkdtemp()) / "tune"
    t0 = time.perf_counter()
    first = tune.tune("ch2-p2p-sdcarc", trials, out, **opts)
    print(f"tune, first session: {trials} trials ({first.simulated} simulated, {first.infeasible} refused by "
          f"the design check) in {time.perf_counter() - t0:.1f} s")
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    again = tune.tune("ch2-p2p-sdcarc", trials, out, **opts)
    prof.disable()
    wall = time.perf_counter() - t0
    cum = {(f[0].rsplit("/", 1)[-1], f[2]): v[3] for f, v in pstats.Stats(prof).stats.items()}
    print(f"tune, resumed with all {again.resumed} trials stored: {wall:.2f} s; replay loop "
          f"{cum.get(('tune.py', 'run'), 0):.2f} s (sampler ask {cum.get(('study.py', 'ask'), 0):.2f} s, design "
          f"checks {cum.get(('tune.py', 'design_check'), 0):.2f} s), files {cum.get(('tune.py', '_finish'), 0):.2f} s")


def journal(trials: int) -> None:
    straight = _trials(_study(), trials + 5)
    t0 = time.perf_counter()
    replayed = _trials(_study(), trials)
    print(f"synthetic study in memory: {trials} trials in {time.perf_counter() - t0:.2f} s")
    for pickled in (False, True):
        path = Path(tempfile.mkdtemp()) / "journal.log"
        study = _study(JournalStorage(JournalFileBackend(str(path))))
        t0 = time.perf_counter()
        first = _trials(study, trials)
        written = time.perf_counter() - t0
        sampler = pickle.loads(pickle.dumps(study.sampler)) if pickled else _sampler()
        t0 = time.perf_counter()
        loaded = _study(JournalStorage(JournalFileBackend(str(path))), sampler)
        load = time.perf_counter() - t0
        same = first + _trials(loaded, 5) == straight
        print(f"journal storage{' + pickled sampler' if pickled else ''}: {trials} trials written in {written:.2f} s, "
              f"loaded in {load * 1e3:.1f} ms; the 5 trials asked after loading are an uninterrupted study's: {same}")
    assert replayed == straight[:trials]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=100)
    args = ap.parse_args()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    resume_by_replay(args.trials)
    journal(args.trials)


if __name__ == "__main__":
    main()
