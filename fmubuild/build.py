"""Build the FMUs named in fmus/registry.py (``orchestrate build`` or ``python -m fmubuild.build``).

They are built into :func:`fmubuild.default_fmu_dir`: ``$SARC_FMU_DIR``, else a checkout's ``dist/fmus/``,
else (an installed package) a folder of the user's cache, where the master also builds them on first use.

Each FMU's adapter script is generated from the registry. The FMU carries only what runs inside it: the
modules of the ``fmus`` and ``pythonfmu`` packages that a fresh interpreter imports to load the script
and instantiate its slave, plus the Cython kernels among them, as source and compiled for CPython's
stable ABI (one extension for every Python from :data:`LIMITED_API` on; an interpreter that cannot load
it runs the source, with :mod:`fmus.cython_shim` when it has no Cython). All Python FMUs in a process
share one module cache, so each FMU's copy of the package and its script are renamed after a hash of
their sources (:mod:`fmubuild.rename`): ``fmus_<tag>`` and ``plant_fmu_<tag>``. Beside the C launcher
(:mod:`fmubuild.launcher`) each FMU carries the Python runtime of :mod:`fmubuild.runtime`, for hosts
without Python.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import types
import zipfile
from collections.abc import Iterable
from pathlib import Path

import fmus
from fmubuild import CHECKOUT, default_fmu_dir, installed_fmu_dir, launcher, runtime, toolchain
from fmubuild.rename import package_tag, rename_package
from fmus.registry import FMUS, FmuEntry

__all__ = ["ADAPTER_MODULE", "DEFAULT_DEST", "FmuBuildError", "KERNEL_SUFFIX", "KernelBuildError", "LIMITED_API",
           "PACKAGE", "adapter_script", "build", "build_isolated", "compile_kernel", "compile_kernels", "main", "runtime_files",
           "script_module", "shipped_names", "slave_class"]

#: the package the FMUs are made of (kernels are compiled in place there)
PACKAGE = Path(fmus.__file__).resolve().parent
#: where every generated script imports the generic slave class ``BlockSlave`` from
ADAPTER_MODULE = "fmus.fmi.slave"
#: where the FMUs go when neither ``--dest`` nor ``$SARC_FMU_DIR`` says: a checkout's dist/fmus, else the
#: user cache folder of this version (never the installed package)
DEFAULT_DEST = CHECKOUT / "dist" / "fmus" if CHECKOUT is not None else installed_fmu_dir()
#: the packages an FMU carries (pythonfmu embeds itself; of both, only the modules that are imported)
SHIPPED_PACKAGES = ("fmus", "pythonfmu")
#: FMU files are read by other users' tools
FMU_MODE = 0o644
#: the oldest CPython the compiled kernels load in: they use its stable ABI (``Py_LIMITED_API``) only
LIMITED_API = (3, 10)
#: file name ending of a kernel compiled for the stable ABI (imported by every CPython >= LIMITED_API)
KERNEL_SUFFIX = ".abi3.so"
#: the module the kernels fall back to when the interpreter has no Cython (shipped beside any kernel)
CYTHON_SHIM = "cython_shim.py"
#: pythonfmu's binaries of other platforms are left out: only linux64 is built and tested here
SHIPPED_PLATFORMS = ("linux64",)
#: the module of the package the native launcher imports to make the slave (fmus.fmi.launch)
LAUNCH_MODULE = "fmi/launch.py"

log = logging.getLogger(__name__)


class KernelBuildError(RuntimeError):
    """A kernel module could not be compiled (no C compiler, Cython missing, or a compile error)."""


class FmuBuildError(RuntimeError):
    """An FMU's script does not load from the package copy it is built from, or the build cannot run here."""


def _installed_pythonfmu() -> None:
    """Refuse to build with a pythonfmu that is not the installed one. The launcher puts an FMU's
    resources/ on sys.path when it instantiates, and every FMU ships a trimmed pythonfmu without the
    builder's binaries: once an FMU ran in this process, ``import pythonfmu`` may be that copy, and
    FmuBuilder would write FMUs without binaries/."""
    import importlib.metadata

    import pythonfmu

    here = Path(pythonfmu.__file__).resolve().parent
    installed = Path(importlib.metadata.distribution("pythonfmu").locate_file("pythonfmu")).resolve()
    if here != installed:
        raise FmuBuildError(f"pythonfmu is imported from {here}, an FMU's copy (an FMU was loaded in this "
                            f"process), not the installed {installed}: build in a process of its own "
                            "(build_isolated(), `orchestrate build` or `python -m fmubuild.build`)")


def build_isolated(dest: Path | None = None, names: list[str] | None = None) -> list[Path]:
    """:func:`build` in a fresh Python process (whatever this one has loaded); the built FMUs' paths."""
    dest = Path(dest) if dest is not None else default_fmu_dir()
    done = subprocess.run([sys.executable, "-m", "fmubuild.build", "--dest", str(dest), *(names or [])],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise FmuBuildError(f"building the FMUs into {dest} failed (exit {done.returncode}):\n{done.stderr[-4000:]}")
    return [Path(line) for line in done.stdout.splitlines() if line.endswith(".fmu")]


def compile_kernel(source: Path, module: str, target: Path) -> Path:
    """Compile the kernel ``source`` as module ``module`` (its dotted name) into the extension ``target``.

    Cython writes the C; :mod:`fmubuild.toolchain`'s compiler builds it for the FMUs' glibc floor, with no
    run path and no libpython (the interpreter that imports it provides Python's symbols). Stable ABI of
    :data:`LIMITED_API`: one extension serves every CPython 3.10 and later. ``-ffp-contract=off`` (in
    the toolchain): no fused multiply-add, so the compiled arithmetic rounds exactly like the interpreted
    source (tests/cores/test_kernels.py). ``cdivision``: IEEE division without Python's zero check; the
    kernels' divisors (m, v_s, g(v), lambda_c, the step) are > 0 by the parameter ranges.
    """
    import sysconfig

    try:
        from Cython.Compiler.Main import CompilationOptions, compile_single
    except ImportError as exc:
        raise KernelBuildError(f"compiling {source} needs Cython: {exc}") from exc
    try:
        compiler = toolchain.cc()
    except toolchain.ToolchainUnavailable as exc:
        raise KernelBuildError(f"compiling {source}: {exc}") from exc
    version = f"0x{LIMITED_API[0]:02X}{LIMITED_API[1]:02X}0000"
    with tempfile.TemporaryDirectory(prefix="sarc_kernel_") as tmp:
        c_file = Path(tmp) / (source.stem + ".c")
        options = CompilationOptions(language_level=3, output_file=str(c_file),
                                     compiler_directives={"binding": False, "cdivision": True})
        try:
            result = compile_single(str(source), options, full_module_name=module)
        except Exception as exc:  # noqa: BLE001 - Cython's errors, with their message
            raise KernelBuildError(f"cythonizing {source} failed: {exc}") from exc
        if result.num_errors or not c_file.is_file():
            raise KernelBuildError(f"cythonizing {source} failed with {result.num_errors} error(s)")
        built = Path(tmp) / (source.stem + KERNEL_SUFFIX)
        cmd = [*compiler, "-shared", "-fPIC", "-O2", "-fno-strict-aliasing", "-fwrapv", "-DNDEBUG",
               f"-DPy_LIMITED_API={version}", f"-I{sysconfig.get_paths()['include']}",
               # Python's symbols come from the interpreter that imports the kernel
               "-Wl,--allow-shlib-undefined", "-Wl,-z,undefs", "-o", str(built), str(c_file)]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=tmp)
        if res.returncode != 0 or not built.is_file():
            raise KernelBuildError(f"compiling {source} failed:\n{' '.join(cmd)}\n{res.stderr[-4000:]}")
        subprocess.run([*toolchain.tool("strip"), "--strip-unneeded", str(built)], check=True)
        shutil.copy2(built, target)
    return target


def compile_kernels(force: bool = False) -> list[Path]:
    """Compile :data:`fmus.KERNELS` in place (``fmus/plant/rk4.abi3.so``) for the in-process core backend.

    Only in a source checkout: an installed package is never written to, and its core backend runs the
    kernels' source (the same numbers, interpreted). Skipped while up to date. Extensions of this interpreter's own ABI beside the source (left by older
    builds) are removed: Python would import them in preference to the stable-ABI one.
    """
    import sysconfig

    if CHECKOUT is None or PACKAGE.parent != CHECKOUT:
        log.info("the core backend's kernels stay interpreted: %s is an installed package", PACKAGE)
        return []
    out = []
    for rel in fmus.KERNELS:
        src = PACKAGE / rel
        target = src.with_name(src.stem + KERNEL_SUFFIX)
        shadowing = src.with_name(src.stem + sysconfig.get_config_var("EXT_SUFFIX"))
        if shadowing.exists():
            shadowing.unlink()
        if force or not target.exists() or target.stat().st_mtime < src.stat().st_mtime:
            compile_kernel(src, "fmus." + rel[:-3].replace("/", "."), target)
            log.info("compiled %s", target.relative_to(PACKAGE.parent))
        out.append(target)
    return out


def _entry(name: str) -> FmuEntry:
    if name not in FMUS:
        raise ValueError(f"unknown FMU {name!r}; known: {', '.join(FMUS)}")
    return FMUS[name]


def script_module(name: str) -> str:
    """The module name of FMU ``name``'s adapter script before renaming (``plant_fmu``)."""
    return f"{_entry(name).name.lower()}_fmu"


def shipped_names(name: str, tag: str) -> tuple[str, str]:
    """The package and script module names FMU ``name`` ships under, for the hash ``tag`` of its sources."""
    return f"fmus_{tag}", f"{script_module(name)}_{tag}"


def adapter_script(name: str) -> str:
    """The source of FMU ``name``'s adapter script: the registry's core through ``BlockSlave``."""
    entry = _entry(name)
    module, cls = entry.core.split(":")
    parent, leaf = module.rsplit(".", 1)
    return (f'"""{entry.name} FMU: the core :class:`{module}.{cls}` through '
            f':class:`{ADAPTER_MODULE}.BlockSlave` (generated by fmubuild from fmus/registry.py)."""\n'
            f"from {ADAPTER_MODULE} import BlockSlave\n"
            f"from {parent} import {leaf}\n\n\n"
            f"class {entry.name}(BlockSlave):\n"
            f"    CORE = {leaf}.{cls}\n")


def slave_class(name: str) -> type:
    """FMU ``name``'s slave class as its generated script defines it, executed in this process."""
    module = types.ModuleType(f"fmubuild.generated.{script_module(name)}")
    # as if the script sat beside the package: there is no other folder to add to its path
    module.__file__ = str(PACKAGE.parent / f"{script_module(name)}.py")
    sys.modules[module.__name__] = module  # BlockSlave pins the defining module's namespace
    exec(compile(adapter_script(name), module.__file__, "exec"), module.__dict__)  # noqa: S102
    return getattr(module, name)


_PROBE = """
import importlib, json, os, sys
folder, script, cls, blocked, packages = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], sys.argv[5:]
for name in filter(None, blocked.split(",")):
    sys.modules[name] = None  # any import of it fails
sys.path.insert(0, folder)
getattr(importlib.import_module(script), cls)(instance_name="probe", resources=folder)
roots = {p: os.path.dirname(os.path.dirname(sys.modules[p].__file__)) for p in packages}
files = {n: os.path.relpath(m.__file__, roots[n.split(".")[0]]) for n, m in list(sys.modules.items())
         if n.split(".")[0] in packages and getattr(m, "__file__", None)}
print(json.dumps({"roots": roots, "files": files}))
"""


def _probe(folder: Path, script: str, name: str, packages: Iterable[str], blocked: Iterable[str] = ()) -> dict:
    """What a fresh interpreter imports from ``packages`` to load ``script`` and instantiate FMU ``name``'s
    slave, as pythonfmu does at ``fmi2Instantiate``; the packages ``blocked`` cannot be imported."""
    packages = list(packages)
    res = subprocess.run([sys.executable, "-I", "-B", "-c", _PROBE, str(folder), script, name, ",".join(blocked),
                          *packages], capture_output=True, text=True, check=False, timeout=300)
    if res.returncode != 0:
        raise FmuBuildError(f"the {name} FMU's script {script} does not load from {folder}:\n{res.stderr}")
    found = json.loads(res.stdout)
    package = packages[0]
    if Path(found["roots"][package]).resolve() != Path(folder).resolve():
        raise FmuBuildError(f"the {name} FMU's script imported {package} from {found['roots'][package]}, "
                            f"not from the copy in {folder}")
    return found


def runtime_files(folder: Path, name: str) -> set[str]:
    """Paths, relative to ``resources/``, of the package modules FMU ``name`` runs.

    ``folder`` holds the script and a copy of the ``fmus`` package. A fresh interpreter imports the
    script and instantiates the slave; the cores import all they use at module level, so that is
    everything the FMU executes. A kernel is listed as its source, with :data:`CYTHON_SHIM` (the build
    compiles it again under the FMU's package name).
    """
    found = _probe(folder, script_module(name), name, SHIPPED_PACKAGES)
    # the launcher makes the slave through the launch module, which the slave itself does not import
    files = {f for f in found["files"].values() if not f.endswith((".pyc", ".so"))} | {f"fmus/{LAUNCH_MODULE}"}
    kernels = {"fmus." + rel[:-3].replace("/", "."): rel for rel in fmus.KERNELS}
    for module, rel in kernels.items():
        if module in found["files"]:
            files |= {f"fmus/{rel}", f"fmus/{CYTHON_SHIM}"}
    return {f.replace(os.sep, "/") for f in files}


def _clean_copy(dest: Path) -> Path:
    """A copy of the package without caches and compiled kernels."""
    target = dest / "fmus"
    shutil.copytree(PACKAGE, target, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.so"))
    return target


def _stage(name: str, probe_dir: Path, keep: set[str], stage: Path) -> tuple[Path, str]:
    """Write FMU ``name``'s script and package into ``stage`` under their shipped names, kernels compiled.

    Returns the script's path and the package's name. The names come from a hash of the sources the FMU
    runs, before renaming: two builds of one FMU share modules only if they ship the same code.
    """
    sources = {rel: (probe_dir / rel).read_bytes() for rel in keep if rel.startswith("fmus/")}
    sources[f"{script_module(name)}.py"] = adapter_script(name).encode()
    package, module = shipped_names(name, package_tag(sources))
    for rel, data in sources.items():
        parts = rel.split("/")
        if parts[0] == "fmus":
            target = stage.joinpath(package, *parts[1:])
        else:
            target = stage / f"{module}.py"
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(rename_package(data.decode("utf-8"), "fmus", package), encoding="utf-8")
    for rel in fmus.KERNELS:
        if f"fmus/{rel}" in keep:
            src = stage.joinpath(package, rel)
            try:
                compile_kernel(src, package + "." + rel[:-3].replace("/", "."), src.with_name(src.stem + KERNEL_SUFFIX))
            except KernelBuildError as exc:  # the same numbers, interpreted (several times slower)
                log.warning("the %s FMU's kernel %s stays interpreted: %s", name, rel, exc)
    # the renamed copy must run without any module called fmus (this checkout's included)
    _probe(stage, module, name, (package, "pythonfmu"), blocked=("fmus",))
    return stage / f"{module}.py", package


def _repack(fmu: Path, package: str, keep: set[str]) -> None:
    """Rewrite ``fmu`` compressed: of pythonfmu only the files in ``keep``, no other platform's binary."""
    fd, tmp = tempfile.mkstemp(suffix=".fmu", dir=fmu.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
            for info in zin.infolist():
                parts = info.filename.split("/")
                if parts[0] == "resources" and len(parts) > 2 and parts[1] == "pythonfmu" \
                        and "/".join(parts[1:]) not in keep:
                    continue
                if parts[0] == "binaries" and len(parts) > 2 and parts[1] not in SHIPPED_PLATFORMS:
                    continue
                if parts[0] == "resources" and len(parts) > 2 and parts[1] == package and "__pycache__" in parts:
                    continue
                data = zin.read(info)
                info.compress_type = zipfile.ZIP_DEFLATED
                zout.writestr(info, data)
        os.replace(tmp, fmu)
    except BaseException:
        os.unlink(tmp)
        raise


def build(dest: Path | None = None, names: list[str] | None = None) -> list[Path]:
    """Build the FMUs ``names`` (default: all of the registry) into ``dest`` (default
    :func:`fmubuild.default_fmu_dir`); returns their paths."""
    _installed_pythonfmu()
    names = list(names or FMUS)
    for name in names:
        _entry(name)
    dest = Path(dest) if dest is not None else default_fmu_dir()
    dest.mkdir(parents=True, exist_ok=True)
    try:  # for the in-process core backend; without them it computes the same numbers, interpreted
        compile_kernels()
    except KernelBuildError as exc:
        log.warning("the core backend's kernels stay interpreted: %s", exc)
    with tempfile.TemporaryDirectory(prefix="sarc_launcher_") as launcher_dir:
        return _build_all(names, dest, Path(launcher_dir))


def _build_all(names: list[str], dest: Path, launcher_dir: Path) -> list[Path]:
    """Every FMU of ``names`` into ``dest``, with the launcher and runtime staged in ``launcher_dir``."""
    from pythonfmu.builder import FmuBuilder  # after build() checked which pythonfmu this is

    try:  # the FMUs' one native binary, in every host
        native = launcher.compile_launcher(launcher_dir / "launcher.so")
    except launcher.LauncherUnavailable as exc:
        raise FmuBuildError(str(exc)) from exc
    bundled = None
    try:  # hosts without Python run the FMU on the runtime it carries
        bundled = runtime.assemble(launcher_dir / runtime.RUNTIME_DIR)
    except runtime.RuntimeUnavailable as exc:
        log.warning("FMUs will run only in Python hosts or with SARC_FMU_LIBPYTHON set: %s", exc)
    built = []
    for name in names:
        with tempfile.TemporaryDirectory(prefix="sarc_build_") as tmp:
            probe_dir, stage = Path(tmp, "probe"), Path(tmp, "stage")
            _clean_copy(probe_dir)
            (probe_dir / f"{script_module(name)}.py").write_text(adapter_script(name), encoding="utf-8")
            keep = runtime_files(probe_dir, name)
            script, package = _stage(name, probe_dir, keep, stage)
            sys.path.insert(0, str(stage))
            try:
                out = Path(FmuBuilder.build_FMU(
                    script, dest=dest / f"{name}.fmu", project_files=[stage / package],
                    canGetAndSetFMUstate=True, canSerializeFMUstate=True,
                    canHandleVariableCommunicationStepSize=FMUS[name].core_class().VARIABLE_STEP,
                    # with its runtime the FMU runs anywhere on its own; without, a C host needs a
                    # Python installation (SARC_FMU_LIBPYTHON): an external tool in FMI's sense
                    needsExecutionTool=bundled is None))
            finally:
                sys.path.remove(str(stage))
        _repack(out, package, keep)
        launcher.add_launcher(out, native, f"{package}.{LAUNCH_MODULE[:-3].replace('/', '.')}", bundled)
        out.chmod(FMU_MODE)
        log.info("built %s", out)
        built.append(out)
    return built


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dest", type=Path, default=None,
                    help=f"the folder the FMUs are written into (default $SARC_FMU_DIR, else {DEFAULT_DEST})")
    ap.add_argument("names", nargs="*", help=f"FMUs to build (default all: {', '.join(FMUS)})")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for path in build(args.dest, args.names or None):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
