"""Run an SSP system with ecos (PyPI ``ecospy``) and return sampled signals.

A second SSP tool beside OSP libcosim (:mod:`orchestrate.libcosim`), run on the same exported archive.
What ecos (ecospy 0.7.2) does with an SSP, checked by ``tests/tools/test_engines.py``:

* Parameter sets: ``init(parameter_set=NAME)`` applies the sets of that one name, merged across the
  components; without a name, none. The export gives every component's set the same name
  (:data:`orchestrate.ssp.PARAMETER_SET`), so that name applies all of them. An ``ssv:Integer`` bound to a
  Real is converted; an FMI Enumeration parameter is never applied (bound as ``ssv:Integer`` its start
  value runs; ``ssv:Enumeration`` is refused: "Unknown XML node in ssv:Parameter encountered!").
* ``ssc:LinearTransformation`` on Real connections is applied; the namespace prefixes ``ssd:``, ``ssc:``,
  ``ssv:`` are matched literally, as in libcosim.
* The step size comes from the caller only (the OSP annotation of DefaultExperiment is not read, nor is
  ``stopTime``). The algorithm is fixed-step Jacobi, the same numbers as ``--scheme jacobi``.
* Time is advanced as ``t += h`` in floating point (1.999999999999845 after 5000 steps of 0.4 ms); our
  FMUs keep their own clock t0 + n h (:mod:`fmus.fmi.slave`), so that drift changes no number.
* Variables are named ``component::variable``.

``libecosc.so`` links ``libtbb.so.12`` (Debian's ``libtbb12``), which a fresh machine does not have.
:func:`fetch` (``make ecos``) downloads the package with ``apt-get download`` and unpacks it into
``build/ecos/`` (nothing installed on the system); :func:`run_ssp_inprocess` loads it from there before
importing ecospy, or uses the system's when one is installed.
"""
from __future__ import annotations

import ctypes
import sys
from pathlib import Path

import numpy as np

from fmubuild import work_dir

__all__ = ["DEB_PACKAGES", "DEFAULT_ROOT", "TBB_SONAME", "EcosError", "EcosUnavailable", "fetch", "load_tbb", "main", "run_ssp",
           "run_ssp_inprocess", "simulate", "unavailable"]

#: the Debian package of the one library libecosc.so needs beyond the C/C++ runtime
DEB_PACKAGES = ("libtbb12",)
TBB_SONAME = "libtbb.so.12"
#: the checkout's build/ecos, or the user cache folder's ecos/ for an installed package
DEFAULT_ROOT = work_dir("ecos")


class EcosUnavailable(RuntimeError):
    """ecospy or the library it links (libtbb.so.12) is missing; the message says what to run."""


class EcosError(RuntimeError):
    """ecos refused the system or failed while running it; the message is ecos's."""


def fetch(root: Path = DEFAULT_ROOT) -> Path:
    """Download :data:`DEB_PACKAGES` and unpack them into ``root/tree``; the folder holding libtbb.so.12."""
    from fmubuild.runtime import RuntimeUnavailable, fetch_debs

    try:
        tree = fetch_debs(DEB_PACKAGES, root)
    except RuntimeUnavailable as exc:
        raise EcosUnavailable(str(exc)) from None
    return _tbb_dir(tree)


def _tbb_dir(tree: Path) -> Path:
    return tree / "usr" / "lib" / "x86_64-linux-gnu"


def unavailable(root: Path = DEFAULT_ROOT) -> str | None:
    """Why ecos cannot run here (ecospy not installed, libtbb.so.12 neither installed nor fetched), or None;
    nothing is loaded."""
    import ctypes.util
    import importlib.util

    if importlib.util.find_spec("ecospy") is None:
        return "ecospy is not installed: pip install 'sarc-fmi[ecos]'"
    if ctypes.util.find_library("tbb") != TBB_SONAME and not (_tbb_dir(root / "tree") / TBB_SONAME).is_file():
        return (f"ecos needs {TBB_SONAME} (Debian's libtbb12), which is neither installed nor in "
                f"{_tbb_dir(root / 'tree')}: run `make ecos` (python -m orchestrate.ecos fetch)")
    return None


def load_tbb(root: Path = DEFAULT_ROOT) -> str:
    """Make libtbb.so.12 resolvable for libecosc.so (loaded globally, so its soname is found); its path."""
    try:
        ctypes.CDLL(TBB_SONAME, mode=ctypes.RTLD_GLOBAL)
        return TBB_SONAME  # the system's
    except OSError:
        pass
    path = _tbb_dir(root / "tree") / TBB_SONAME
    if not path.is_file():
        raise EcosUnavailable(unavailable(root) or f"{path} is missing")
    ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    return str(path)


def run_ssp_inprocess(ssp_path: str | Path, stop_time: float, step_size: float,
                      signals: list[tuple[str, str]]) -> dict[str, np.ndarray]:
    """Simulate ``ssp_path`` (an .ssp archive or a folder holding SystemStructure.ssd) with ecos.

    Returns ``"t"`` (s) and ``"<component>.<variable>"`` for each requested real signal, sampled at
    t_k = k step_size, k = 0..N with N = stop_time / step_size (row 0 holds the initialized values; ecos's
    own clock, t += h, differs from t_k by rounding only). Raises ``ValueError`` for a bad time argument
    or an unknown component/variable, :class:`EcosUnavailable` without ecospy or libtbb, and
    :class:`EcosError` when ecos fails.
    """
    from orchestrate import ssp

    from orchestrate.export import run_arguments

    path, n = run_arguments(ssp_path, stop_time, step_size)
    load_tbb()
    try:
        from ecospy.EcosSimulation import EcosSimulation
        from ecospy.lib import EcosLib
    except ImportError as exc:
        raise EcosUnavailable(f"ecospy cannot be imported ({exc}): pip install 'sarc-fmi[ecos]'") from None

    EcosLib.set_log_level("warn")
    try:
        sim = EcosSimulation(ssp_path=str(path), step_size=step_size)
    except Exception as exc:  # noqa: BLE001 - ecospy raises bare Exception with ecos's message
        raise EcosError(f"cannot load {path.name}: {exc}") from None
    ids = [f"{comp}::{var}" for comp, var in signals]
    try:
        if not sim.init(parameter_set=ssp.PARAMETER_SET):
            raise EcosError(f"initialization of {path.name} failed: {EcosLib.get_last_error()}")
        for (comp, var), ident in zip(signals, ids):
            try:
                sim.get_real(ident)
            except Exception:  # noqa: BLE001 - see above
                raise ValueError(f"{path.name} has no real variable {var!r} of a component {comp!r}") from None
        data = np.empty((n + 1, len(ids)))
        get = sim.get_real
        data[0] = [get(i) for i in ids]
        for k in range(1, n + 1):
            sim.step()
            data[k] = [get(i) for i in ids]
        sim.terminate()
    except (EcosError, ValueError):
        raise
    except Exception as exc:  # noqa: BLE001 - see above
        raise EcosError(f"simulation of {path.name} failed: {exc}") from None
    out = {"t": np.arange(n + 1) * step_size}
    for j, (comp, var) in enumerate(signals):
        out[f"{comp}.{var}"] = data[:, j]
    return out


def run_ssp(ssp_path: str | Path, stop_time: float, step_size: float,
            signals: list[tuple[str, str]], timeout: float | None = None) -> dict[str, np.ndarray]:
    """:func:`run_ssp_inprocess` in a child process, which leaves with ``os._exit`` once the data are written.

    ecos loads the Python FMUs into this interpreter's process from C++; as with libcosim, a child keeps
    the caller safe from its teardown, and from a crash of a native component.
    """
    from orchestrate.export import run_in_child

    return run_in_child(__name__, ssp_path, stop_time, step_size, signals, timeout, EcosError, EcosUnavailable)


def simulate(prep) -> "Result":  # noqa: F821 - orchestrate.cosim.Result, imported lazily
    """A prepared scenario (:func:`orchestrate.scenario.prepare`) exported and run by ecos (Jacobi).

    Row k of the returned record is ecos's sample at t_k, k = 0..N, of every Real output of every
    component; an ecos failure is the record's ``failure`` (component ``ecos``). Raises
    :class:`~orchestrate.cosim.ConfigurationError` before anything runs when ecos cannot run here.
    """
    from orchestrate.cosim import ConfigurationError
    from orchestrate.export import run_exported
    from orchestrate.extras import require

    require("ecos", "--engine ecos")
    why = unavailable()
    if why is not None:
        raise ConfigurationError([f"engine 'ecos': {why}"])
    return run_exported(prep, run_ssp, "ecos", (EcosError, EcosUnavailable, ValueError))


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="Fetch (apt-get download + dpkg-deb -x) the library ecos links.")
    ap.add_argument("command", choices=("fetch",))
    ap.add_argument("--root", type=Path, default=DEFAULT_ROOT)
    args = ap.parse_args(argv)
    try:
        print(fetch(args.root))
    except EcosUnavailable as exc:
        print(f"orchestrate.ecos: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
