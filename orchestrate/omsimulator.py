"""Run an exported SSP archive with OMSimulator (OpenModelica's co-simulation tool) and return sampled signals.

A third SSP tool beside OSP libcosim (:mod:`orchestrate.libcosim`) and ecos (:mod:`orchestrate.ecos`), run on
the same exported archive through its command line, ``OMSimulator archive.ssp --stopTime=T --resultFile=r.mat``.
The executable is the ``OMSIMULATOR`` environment variable or ``OMSimulator`` on ``PATH``; this project does
not build or ship it (OpenModelica's releases carry it). What OMSimulator does with these archives, checked
by ``tests/tools/test_omsimulator.py``:

* The system's master and step come only from its own annotation on the ``ssd:System``
  (:data:`orchestrate.ssp.OMS_ANNOTATION`, ``oms:FixedStepMaster stepSize=...``), which the export writes
  beside the OSP one; its command line takes ``--stopTime`` (default 1 s) but not the step of an archive.
* ``ssv:Real``, ``ssv:Integer`` and ``ssv:Boolean`` bindings are applied; ``ssv:String`` ones are dropped
  (an ``error:`` line "Unknown ParameterBinding-type" each, the run goes on), so a String parameter runs the
  FMU's own default. An archive whose FMU defaults to another value than its String binding would run
  another system (PID for SDCARC): :func:`run_ssp` refuses it before the run, naming the bindings; where the
  FMU's default is the bound value, that line is expected and the run is taken.
* The fixed-step master steps every component from t_k, then sets the inputs from the new outputs in the
  order of the connections' dependencies (feed-through outputs after the outputs they depend on), the
  numbers of our Gauss–Seidel scheme. Initialization is ordered by the FMUs' InitialUnknowns.
* Time is advanced as ``t += h``, and the last step is cut to land on the stop time (4.5e-14 s after 2500
  steps of 0.4 ms); the FMUs take such a step as the rounding it is (:mod:`fmus.fmi.slave`).
* Results: every output, emitted after each step and again once the inputs are set, as doubles in a MAT v4
  file (the ``.csv`` result keeps 12 digits); signals are named ``<model>.<system>.<component>.<variable>``.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["DROPPED_STRING", "ENV", "OMSimulatorError", "OMSimulatorUnavailable", "executable", "read_mat4",
           "run_ssp", "simulate", "unavailable"]

#: the environment variable naming the OMSimulator executable (else ``OMSimulator`` on PATH)
ENV = "OMSIMULATOR"


class OMSimulatorUnavailable(RuntimeError):
    """No OMSimulator executable is found; the message says where it is looked for."""


class OMSimulatorError(RuntimeError):
    """OMSimulator refused the archive, failed while running it or reported an error; the message is its log."""


def executable() -> Path | None:
    """The OMSimulator executable: ``$OMSIMULATOR`` when set, else ``OMSimulator`` on PATH; None if neither."""
    named = os.environ.get(ENV)
    if named:
        path = Path(named)
        return path if path.is_file() and os.access(path, os.X_OK) else None
    found = shutil.which("OMSimulator")
    return Path(found) if found else None


def unavailable() -> str | None:
    """Why OMSimulator cannot run here, or None."""
    if executable() is not None:
        return None
    named = os.environ.get(ENV)
    if named:
        return f"{ENV} = {named!r} is not an executable file"
    return (f"OMSimulator is not on PATH and {ENV} is not set: install OpenModelica (its releases carry "
            f"OMSimulator) or set {ENV} to the executable")


def read_mat4(path: Path) -> dict[str, np.ndarray]:
    """The signals of an OMSimulator/OpenModelica MAT v4 result: name -> values (``time`` included).

    The file holds ``Aclass``, ``name`` and ``description`` (character matrices), ``dataInfo`` (per signal:
    table, 1-based column with sign), ``data_1`` (parameters) and ``data_2`` (one column per emitted instant).
    """
    raw = Path(path).read_bytes()
    mats, pos = {}, 0
    while pos < len(raw):
        mopt, rows, cols, imag, namelen = np.frombuffer(raw, "<i4", 5, pos)
        pos += 20
        name = raw[pos:pos + namelen - 1].decode()
        pos += namelen
        dtype = {0: "<f8", 10: "<f4", 20: "<i4", 30: "<i2", 40: "<u2", 50: "u1"}[int(mopt) % 100 // 10 * 10]
        count = int(rows) * int(cols)
        data = np.frombuffer(raw, dtype, count, pos).reshape((int(cols), int(rows)))  # column-major
        pos += count * np.dtype(dtype).itemsize
        mats[name] = data
    names = ["".join(chr(c) for c in row).rstrip("\0 ") for row in mats["name"]]
    info = mats["dataInfo"]
    out = {}
    for j, name in enumerate(names):
        table, column = int(info[j][0]), int(info[j][1])
        data = mats["data_2"] if table in (0, 2) else mats["data_1"]
        col = data[:, abs(column) - 1].astype(float)
        out[name] = -col if column < 0 else col
    return out


#: what OMSimulator logs for each ssv:String binding it drops
DROPPED_STRING = "Unknown ParameterBinding-type"


def _errors(log: str) -> list[str]:
    return [line for line in log.splitlines() if line.lstrip().startswith("error:")]


def _string_bindings(path: Path, system) -> list[tuple[str, str, str, str]]:
    """(component, parameter, bound value, the FMU's own start value) of every ssv:String binding."""
    import zipfile

    from fmpy import read_model_description

    found = []
    with tempfile.TemporaryDirectory(prefix="sarc_omsimulator_md_") as tmp, zipfile.ZipFile(path) as zf:
        for comp in system.components:
            strings = {k: v for k, v in comp.parameters.items() if isinstance(v, str)}
            if not strings:
                continue
            fmu = zf.extract(comp.source, tmp)
            start = {v.name: v.start for v in read_model_description(fmu).modelVariables}
            found += [(comp.name, k, v, start.get(k)) for k, v in strings.items()]
    return found


def run_ssp(ssp_path: str | Path, stop_time: float, step_size: float, signals: list[tuple[str, str]],
            timeout: float | None = None) -> dict[str, np.ndarray]:
    """Simulate the archive ``ssp_path`` with OMSimulator (its own process) from 0 to ``stop_time``.

    Returns ``"t"`` (s) and ``"<component>.<variable>"`` for each requested real signal, sampled at
    t_k = k step_size, k = 0..N (row 0 holds the initialized values; OMSimulator's own clock, t += h,
    differs from t_k by rounding only). ``step_size`` must be the archive's step (OMSimulator takes it from
    the archive). Raises ``ValueError`` for a bad time argument, a step that is not the archive's or an
    unknown signal, :class:`OMSimulatorUnavailable` without the executable, and :class:`OMSimulatorError`
    when OMSimulator reports an error or fails.
    """
    from orchestrate import ssp
    from orchestrate.export import run_arguments

    path, n = run_arguments(ssp_path, stop_time, step_size)
    exe = executable()
    if exe is None:
        raise OMSimulatorUnavailable(unavailable())
    system = ssp.read(path)
    if system.step_size != step_size:
        raise ValueError(f"step_size = {step_size!r} s: OMSimulator steps by the archive's step, "
                         f"{system.step_size!r} s (export the scenario with this step)")
    strings = _string_bindings(path, system)
    other = [f"{c}.{k} = {v!r} (the FMU's own default is {d!r})" for c, k, v, d in strings if v != d]
    if other:
        raise OMSimulatorError(f"{path.name}: OMSimulator drops ssv:String bindings and would run each FMU's own "
                               "default instead of " + ", ".join(other) + "; it runs archives whose FMUs carry "
                               "these values as their defaults")
    with tempfile.TemporaryDirectory(prefix="sarc_omsimulator_") as tmp:
        result = Path(tmp) / "result.mat"
        # the archive is unpacked and the FMUs extracted in the temporary and working folders: both in tmp
        cmd = [str(exe), str(path), f"--stopTime={stop_time!r}", f"--resultFile={result}",
               f"--tempDir={tmp}", f"--workingDir={tmp}"]
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=tmp)
        except subprocess.TimeoutExpired:
            raise OMSimulatorError(f"OMSimulator did not finish {path.name} within {timeout} s") from None
        log = (p.stdout + p.stderr).strip()
        errors = _errors(log)
        dropped = [e for e in errors if DROPPED_STRING in e]
        # one line per String binding, each checked above to equal the FMU's own default
        errors = [e for e in errors if DROPPED_STRING not in e] + dropped[len(strings):]
        if p.returncode != 0 or errors or not result.is_file():
            raise OMSimulatorError(f"OMSimulator ran {path.name} with status {p.returncode}: "
                                   + ("\n".join(errors) or log or "(no output)"))
        data = read_mat4(result)
    rows = _last_row_per_instant(data["time"], n, step_size)
    if rows is None:
        t = data["time"]
        raise OMSimulatorError(f"{path.name}: the {len(t)} samples from {t[0]!r} s to {t[-1]!r} s are not the "
                               f"{n + 1} instants k * {step_size!r} s from 0 to {stop_time!r} s")
    # names are <model>.<system>.<component>.<variable>; components and variables hold no dot
    by_signal = {k.split(".", 2)[2]: k for k in data if k.count(".") >= 3}
    out = {"t": np.arange(n + 1) * step_size}
    for comp, var in signals:
        key = by_signal.get(f"{comp}.{var}")
        if key is None:
            raise ValueError(f"{path.name} has no real output {var!r} of a component {comp!r}")
        out[f"{comp}.{var}"] = data[key][rows]
    return out


def _last_row_per_instant(t: np.ndarray, n: int, step_size: float) -> np.ndarray | None:
    """The row of each instant t_k, k = 0..n: OMSimulator emits after the step and again once the inputs are
    set, and its last, cut step ends at an instant it has already emitted to rounding; the last row of an
    instant is the one after its inputs were set. None when the times are not those instants."""
    k = np.rint(t / step_size).astype(np.int64)
    if len(t) == 0 or np.any(np.abs(t - k * step_size) > 1e-6 * step_size) or np.any(np.diff(k) < 0) or \
            k[0] != 0 or k[-1] != n or len(np.unique(k)) != n + 1:
        return None
    return np.r_[np.nonzero(np.diff(k))[0], len(k) - 1]


def simulate(prep) -> "Result":  # noqa: F821 - orchestrate.cosim.Result, imported lazily
    """A prepared scenario (:func:`orchestrate.scenario.prepare`) exported and run by OMSimulator.

    Row k of the returned record is OMSimulator's sample at t_k, k = 0..N, of every Real output of every
    component; an OMSimulator failure is the record's ``failure`` (component ``omsimulator``). Raises
    :class:`~orchestrate.cosim.ConfigurationError` before anything runs when OMSimulator cannot run here
    (a run with components at their own rates is refused by :func:`orchestrate.scenario.prepare`).
    """
    from orchestrate.cosim import ConfigurationError
    from orchestrate.export import run_exported

    why = unavailable()
    if why is not None:
        raise ConfigurationError([f"engine 'omsimulator': {why}"])
    return run_exported(prep, run_ssp, "omsimulator", (OMSimulatorError, OMSimulatorUnavailable, ValueError))
