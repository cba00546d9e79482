"""The compiled kernels (fmus.common.jit, numba) give the interpreted functions' numbers bit for bit."""
import math
import os
import pickle
import random
import subprocess
import sys

import numpy as np
import pytest

from fmus.common import jit
from fmus.plant import model

needs_numba = pytest.mark.skipif(not jit.ENABLED, reason="numba not importable or SARC_JIT=0")


@needs_numba
def test_kernels_are_compiled_and_match_python_on_random_states():
    rng = random.Random(7)
    lugre = (3.34, 21.87, 0.03, 0.01, 7.615e-5, 3.8e-5, 1e5, 500.0, 49.63)
    cv = (3.34, 21.87, 0.03, 49.63, 7.615 * 2 / math.pi, 7.615)
    for _ in range(300):
        n, refine = rng.randint(1, 40), rng.choice((1, 4, 8))
        x, v, z, f = rng.uniform(-0.5, 0.5), rng.uniform(-1.5, 1.5) * rng.choice((1, 1e-4)), \
            rng.uniform(-1e-4, 1e-4), rng.uniform(-300, 300)
        args = (n, refine, 4e-4 / n, x, v, z, f) + lugre
        assert model._rk4_lugre(*args) == model._rk4_lugre.py_func(*args)
        args = (n, 4e-4 / n, x, v, f) + cv
        assert model._rk4_cv(*args) == model._rk4_cv.py_func(*args)
    assert model._rk4_lugre.signatures and model._rk4_cv.signatures  # really compiled


_RUN = """
import pickle, sys
from pathlib import Path
from orchestrate import scenario
from orchestrate.master import Master, RunConfig
out = {}
for name in sys.argv[2:]:
    s = scenario.load(name)
    r = Master(s.system(), RunConfig(stop_time=1.0, step_size=s.step_size, signals=s.signals,
                                     fmu_dir=Path(sys.argv[1]), backend="core"), s.parameters).run()
    assert r.failure is None, r.failure
    out[name] = r.data
sys.stdout.buffer.write(pickle.dumps(out))
"""


@needs_numba
@pytest.mark.fmu
def test_whole_runs_equal_with_and_without_compilation(fmu_dir):
    names = ["ch2-p2p-sdcarc", "ch3-p2p-mass-a", "ch5-lugre-set1"]
    runs = {}
    for flag in ("1", "0"):
        p = subprocess.run([sys.executable, "-c", _RUN, str(fmu_dir), *names], capture_output=True,
                           env=dict(os.environ, SARC_JIT=flag), timeout=600)
        assert p.returncode == 0, p.stderr.decode()[-2000:]
        runs[flag] = pickle.loads(p.stdout)
    for name in names:
        assert np.array_equal(runs["1"][name], runs["0"][name], equal_nan=True), name
