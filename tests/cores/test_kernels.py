"""The Cython-compiled kernels (fmus.KERNELS) give their interpreted source's numbers bit for bit."""
import importlib.util
import math
import os
import pickle
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fmubuild import build

ROOT = Path(build.PACKAGE)


def _interpreted(rel: str, name: str):
    """The kernel module run from its .py source (the compiled extension takes precedence on import)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / rel)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def compiled():
    """The compiled extensions, loaded from their files and, while the tests run, the modules of their names
    (pickle finds classes by name): a test run before the first build has imported the kernels from their
    source already."""
    import fmus

    mods, before = {}, {}
    for rel, path in zip(fmus.KERNELS, build.compile_kernels()):  # no-op when up to date
        name = "fmus." + rel[:-3].replace("/", ".")
        spec = importlib.util.spec_from_file_location(name, path)
        mods[rel] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mods[rel])
        assert mods[rel].__file__.endswith(".so"), f"{rel} is not the compiled extension: {mods[rel].__file__}"
        before[name] = sys.modules.get(name)
        sys.modules[name] = mods[rel]
    try:
        yield mods["plant/rk4.py"], mods["common/filters.py"]
    finally:
        for name, mod in before.items():
            if mod is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = mod


def test_rk4_kernels_match_the_source_on_random_states(compiled):
    rk4, _ = compiled
    py = _interpreted("plant/rk4.py", "rk4_interpreted")
    rng = random.Random(7)
    lugre = (3.34, 21.87, 0.03, 0.01, 7.615e-5, 3.8e-5, 1e5, 500.0, 49.63)
    cv = (3.34, 21.87, 0.03, 49.63, 7.615 * 2 / math.pi, 7.615)
    for _ in range(300):
        n, refine = rng.randint(1, 40), rng.choice((1, 4, 8))
        x, v, z = rng.uniform(-0.5, 0.5), rng.uniform(-1.5, 1.5) * rng.choice((1, 1e-4)), rng.uniform(-1e-4, 1e-4)
        f = rng.uniform(-300, 300)
        args = (n, refine, 4e-4 / n, x, v, z, f) + lugre
        assert rk4.rk4_lugre(*args) == py.rk4_lugre(*args)
        args = (4e-4, n, refine, 173.0, 100_000, x, v, z, f) + lugre
        assert rk4.lugre_step(*args) == py.lugre_step(*args)
        args = (n, 4e-4 / n, x, v, f) + cv
        assert rk4.rk4_cv(*args) == py.rk4_cv(*args)
    # the refusal path: more sub-steps than allowed, nothing integrated
    big = rk4.lugre_step(1.0, 10, 8, 173.0, 100, 0.0, 5.0, 0.0, 0.0, *lugre)
    assert big[5] == 0 and big[0] > 100


def test_filters_match_the_source(compiled):
    _, filters = compiled
    py = _interpreted("common/filters.py", "filters_interpreted")
    rng = random.Random(3)
    xs = [rng.uniform(-1, 1) for _ in range(2000)]
    for a, b in ((filters.LowPass2(188.5, 0.707, 4e-4), py.LowPass2(188.5, 0.707, 4e-4)),
                 (filters.HighPass1(0.1, 4e-4), py.HighPass1(0.1, 4e-4))):
        for x in xs:
            assert a.step(x) == b.step(x)
        assert pickle.loads(pickle.dumps(a)).y == a.y  # FMU states pickle the estimator's filters


_RUN = """
import importlib.abc, importlib.util, pickle, sys
from pathlib import Path
import fmus
kernels = {"fmus." + rel[:-3].replace("/", "."): rel for rel in fmus.KERNELS}
if sys.argv[2] == "interpreted":  # import the kernels from their .py source, not the extensions
    root = Path(sys.argv[3])
    class Source(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            rel = kernels.get(name)
            return importlib.util.spec_from_file_location(name, root / rel) if rel else None
    sys.meta_path.insert(0, Source())
from orchestrate import scenario
from orchestrate.cosim import Master, RunConfig
for name in kernels:
    assert importlib.import_module(name).__file__.endswith(".py" if sys.argv[2] == "interpreted" else ".so")
out = {}
for name in sys.argv[4:]:
    s = scenario.load(name)
    r = Master(s.system(), RunConfig(stop_time=1.0, step_size=s.step_size, signals=s.signals,
                                     fmu_dir=Path(sys.argv[1]), backend="core"), s.parameters).run()
    assert r.failure is None, r.failure
    out[name] = r.data
sys.stdout.buffer.write(pickle.dumps(out))
"""


@pytest.mark.fmu
def test_whole_runs_equal_compiled_and_interpreted(fmu_dir, compiled):
    names = ["ch2-p2p-sdcarc", "ch3-p2p-mass-a", "ch4-online-diarc", "ch5-lugre-set1",
             str(ROOT.parent / "orchestrate" / "scenarios" / "bench" / "ch2-p2p-sdcarc-estimator.toml")]
    runs = {}
    for mode in ("compiled", "interpreted"):
        p = subprocess.run([sys.executable, "-c", _RUN, str(fmu_dir), mode, str(ROOT), *names],
                           capture_output=True, timeout=600, env=dict(os.environ))
        assert p.returncode == 0, p.stderr.decode()[-2000:]
        runs[mode] = pickle.loads(p.stdout)
    for name in names:
        assert np.array_equal(runs["compiled"][name], runs["interpreted"][name], equal_nan=True), name


def test_a_kernel_edited_after_compiling_is_reported(tmp_path):
    import os
    import sysconfig

    import fmus

    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    for rel in fmus.KERNELS:
        src = tmp_path / rel
        src.parent.mkdir(parents=True, exist_ok=True)
        src.write_text("")
        src.with_name(src.stem + suffix).write_bytes(b"")
    assert fmus._stale_kernels(tmp_path) == []
    edited = tmp_path / fmus.KERNELS[0]
    os.utime(edited, (edited.stat().st_mtime + 10, edited.stat().st_mtime + 10))
    assert fmus._stale_kernels(tmp_path) == [fmus.KERNELS[0]]
