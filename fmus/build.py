"""Build every FMU into ``dist/fmus/`` (``orchestrate build`` or ``python -m fmus.build``).

Each FMU gets its adapter script (unique module name: all Python FMUs in a process share one module
cache) and a byte-identical copy of the whole ``fmus`` package.
"""
from __future__ import annotations

import argparse
import logging
import shutil
import sys
import tempfile
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
#: FMU name -> adapter script, relative to the package
SCRIPTS = {
    "Plant": "plant/plant_fmu.py",
    "Trajectory": "trajectory/trajectory_fmu.py",
    "Controller": "controller/controller_fmu.py",
    "Estimator": "estimator/estimator_fmu.py",
    "Signal": "signal/signal_fmu.py",
}
DEFAULT_DEST = PACKAGE.parent / "dist" / "fmus"

log = logging.getLogger(__name__)



class KernelBuildError(RuntimeError):
    """A kernel module could not be compiled (no C compiler, Cython missing, or a compile error)."""


def compile_kernels(force: bool = False) -> list[Path]:
    """Compile :data:`fmus.KERNELS` in place (``fmus/plant/rk4.cpython-311-...so``); skipped while up to date.

    ``-ffp-contract=off``: no fused multiply-add, so the compiled arithmetic rounds exactly like the
    interpreted source (tests/test_kernels.py). ``cdivision``: IEEE division without Python's zero
    check; the kernels' divisors (m, v_s, g(v), lambda_c, the step) are > 0 by the parameter ranges. The extension lands beside its source, so the in-process
    core backend imports it and every FMU's copy of the package carries it.
    """
    import sysconfig

    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    out = []
    from fmus import KERNELS

    for rel in KERNELS:
        src = PACKAGE / rel
        target = src.with_name(src.stem + suffix)
        if not force and target.exists() and target.stat().st_mtime >= src.stat().st_mtime:
            out.append(target)
            continue
        try:
            from Cython.Build import cythonize
            from setuptools import Distribution, Extension
            from setuptools.command.build_ext import build_ext
        except ImportError as exc:
            raise KernelBuildError(f"compiling {rel} needs Cython and setuptools: {exc}") from exc
        module = "fmus." + rel[:-3].replace("/", ".")
        with tempfile.TemporaryDirectory(prefix="sarc_kernel_") as tmp:
            ext = Extension(module, [str(src)], extra_compile_args=["-O2", "-ffp-contract=off"])
            try:
                mods = cythonize([ext], build_dir=tmp, quiet=True,
                                 compiler_directives={"language_level": 3, "binding": False,
                                                      "cdivision": True})
                cmd = build_ext(Distribution({"ext_modules": mods}))
                cmd.build_lib, cmd.build_temp = str(Path(tmp) / "lib"), str(Path(tmp) / "tmp")
                cmd.ensure_finalized()
                cmd.run()
            except Exception as exc:  # noqa: BLE001 - compiler and Cython errors, with their message
                raise KernelBuildError(f"compiling {rel} failed: {exc}") from exc
            built = Path(tmp) / "lib" / Path(*module.split(".")[:-1]) / (src.stem + suffix)
            shutil.copy2(built, target)
        log.info("compiled %s", target.relative_to(PACKAGE.parent))
        out.append(target)
    return out


def _clean_copy(dest: Path) -> Path:
    """A copy of the package without caches or build leftovers."""
    target = dest / "fmus"
    shutil.copytree(PACKAGE, target, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "native"))
    return target


def build(dest: Path = DEFAULT_DEST, names: list[str] | None = None) -> list[Path]:
    from pythonfmu.builder import FmuBuilder

    from fmus import native
    from fmus.registry import FMUS

    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    try:  # without them the FMUs compute the same numbers, interpreted (several times slower)
        compile_kernels()
    except KernelBuildError as exc:
        log.warning("the FMUs' kernels stay interpreted: %s", exc)
    launcher_dir = tempfile.TemporaryDirectory(prefix="sarc_launcher_")
    try:  # non-Python hosts need the launcher; without it the FMUs still work under fmpy
        launcher = native.compile_launcher(Path(launcher_dir.name) / "launcher.so")
    except native.LauncherUnavailable as exc:
        log.warning("FMUs will load in Python hosts only: %s", exc)
        launcher = None
    built = []
    for name in names or list(FMUS):
        if name not in FMUS:
            raise ValueError(f"unknown FMU {name!r}; known: {', '.join(FMUS)}")
        with tempfile.TemporaryDirectory(prefix="sarc_build_") as tmp:
            pkg = _clean_copy(Path(tmp))
            script = pkg / SCRIPTS[name]
            sys.path.insert(0, tmp)
            try:
                out = FmuBuilder.build_FMU(script, dest=dest / f"{name}.fmu", project_files=[pkg],
                                           canGetAndSetFMUstate=True, canSerializeFMUstate=True,
                                           canHandleVariableCommunicationStepSize=FMUS[name].core_class().VARIABLE_STEP)
            finally:
                sys.path.remove(tmp)
        if launcher is not None:
            native.add_launcher(Path(out), launcher)
        log.info("built %s", out)
        built.append(Path(out))
    launcher_dir.cleanup()
    return built


def main(argv: list[str] | None = None) -> int:
    from fmus.registry import FMUS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dest", type=Path, default=DEFAULT_DEST)
    ap.add_argument("names", nargs="*", help=f"FMUs to build (default all: {', '.join(FMUS)})")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for path in build(args.dest, args.names or None):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
