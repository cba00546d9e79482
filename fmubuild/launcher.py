"""The native binary of every FMU: the C launcher of ``native/`` (the FMI 2.0 functions over the Python slave).

pythonfmu's builder writes an FMU whose ``binaries/linux64/<id>.so`` is pythonfmu's prebuilt C++ bridge.
:func:`add_launcher` replaces it with ours, compiled once per build by :func:`compile_launcher`: pure C
(``fmi2.c`` the FMI entry points, one line each into the core: ``launcher.c`` instances, messages and
their life cycle, ``values.c`` the get and set calls, ``states.c`` FMU states, all through ``core.h``;
``python.c`` which Python runs it; ``text.c`` URIs, UTF-8, paths and the resources folder), built with
zig's C compiler (PyPI ``ziglang``) for glibc 2.28, so that it loads on every Linux of
the manylinux_2_28 floor (RHEL 8, Ubuntu 20.04, Debian 10 and later) and needs no C++ runtime. It reaches
Python only through ``dlsym`` (no undefined Python symbol, ``-z defs``): in a Python host it runs the
slave on the host's interpreter, in any other on the libpython ``SARC_FMU_LIBPYTHON`` names when it is
set, else on the runtime the FMU carries (:mod:`fmubuild.runtime`, ``binaries/linux64/python/``; see
``native/python.c``); it records no path of the build machine. The build writes into ``resources/`` the GUID of the model description
(:data:`GUID_FILE`, compared with the host's ``fmuGUID``) and the module of :mod:`fmus.fmi.launch` in
the FMU's own package (:data:`LAUNCH_FILE`), which makes the slave at ``fmi2Instantiate``.
"""
from __future__ import annotations

import os
import shlex
import subprocess
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree

from fmubuild import toolchain
from fmubuild.runtime import BUNDLED_LIBS, RUNTIME_DIR

NATIVE = Path(__file__).resolve().parent / "native"
SOURCE = NATIVE / "launcher.c"
#: the launcher's C files, compiled into one shared library
SOURCES = tuple(NATIVE / f for f in ("text.c", "ports.c", "python.c", "launcher.c", "values.c", "states.c", "fmi2.c"))
PLATFORM_DIR = "binaries/linux64/"
#: the file of ``resources/`` holding the FMU's GUID, which the launcher compares with the host's ``fmuGUID``
GUID_FILE = "fmu_guid.txt"
#: the file of ``resources/`` naming the launch module (``fmus_<tag>.fmi.launch``) the launcher imports
LAUNCH_FILE = "fmu_launch.txt"
#: every warning the launcher's files are held to (with gcc, the tests' sanitizer build, as with zig's clang),
#: each an error; -Wformat=2 and -Wformat-truncation check every formatted message
WARNINGS = ("-Wall", "-Wextra", "-Wformat=2", "-Wformat-truncation", "-Wshadow", "-Wconversion", "-Wcast-qual",
            "-Wstrict-prototypes", "-Wmissing-prototypes", "-Werror")

__all__ = ["GUID_FILE", "LAUNCH_FILE", "LauncherUnavailable", "SOURCE", "SOURCES", "add_launcher", "compile_command",
           "compile_launcher"]


class LauncherUnavailable(RuntimeError):
    """The launcher cannot be compiled here (no zig, a compile error); the message says which."""


def compile_command(out: Path, cc: list[str] | None = None, extra: tuple[str, ...] = ()) -> list[str]:
    """The command compiling the launcher into ``out`` with ``cc`` (default zig's, for the glibc floor:
    :func:`fmubuild.toolchain.cc`), plus ``extra``
    flags (the tests' sanitizer build)."""
    defines = {"GUID_FILE": GUID_FILE, "LAUNCH_FILE": LAUNCH_FILE, "SARC_BUNDLED_LIBS": ":".join(BUNDLED_LIBS)}
    if cc is None:
        try:
            cc = toolchain.cc()
        except toolchain.ToolchainUnavailable as exc:
            raise LauncherUnavailable(str(exc)) from None
    return [*cc, "-shared", "-fPIC", "-O2", "-g0", *WARNINGS, "-fvisibility=hidden",
            # no undefined symbol may remain: Python is reached only through dlsym
            "-Wl,-z,defs", f"-I{sysconfig.get_paths()['include']}", f"-I{NATIVE}",
            *(f'-D{k}="{v}"' for k, v in defines.items()), *extra,
            "-o", str(out), *map(str, SOURCES), "-ldl", "-lpthread"]


def compile_launcher(out: Path) -> Path:
    """Compile the launcher into the shared library ``out``; :class:`LauncherUnavailable` when it cannot."""
    cmd = compile_command(out, extra=("-s",))  # stripped: no path of the build machine stays in the binary
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise LauncherUnavailable(f"compiling the launcher failed:\n{shlex.join(cmd)}\n{res.stderr}")
    return out


def add_launcher(fmu: Path, launcher: Path, launch_module: str, runtime: Path | None = None) -> bool:
    """Make ``launcher`` the FMU's linux64 binary, in place of pythonfmu's (which is left out).

    ``launch_module``: the dotted name of :mod:`fmus.fmi.launch` in the FMU's package, recorded in
    ``resources/``:data:`LAUNCH_FILE`. The GUID pythonfmu wrote into ``modelDescription.xml`` (a new one
    per build) goes to ``resources/``:data:`GUID_FILE`, so that the launcher refuses a host whose
    ``fmuGUID`` is another. ``runtime``: a folder made by :func:`fmubuild.runtime.assemble`, added beside
    the launcher as ``binaries/linux64/python/``. Returns False (FMU untouched) if the FMU has no linux64
    binary or already has the launcher.
    """
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as zin:
        names = zin.namelist()
        binaries = [n for n in names if n.startswith(PLATFORM_DIR) and n.endswith(".so") and n.count("/") == 2]
        if len(binaries) != 1 or "resources/" + LAUNCH_FILE in names:
            return False
        binary = binaries[0]
        description = zin.getinfo("modelDescription.xml")
        guid = ElementTree.fromstring(zin.read(description)).get("guid")
        if not guid:
            raise LauncherUnavailable(f"{fmu} has no GUID in its modelDescription.xml")
        fd, tmp = tempfile.mkstemp(suffix=".fmu", dir=fmu.parent)
        os.close(fd)
        try:
            with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
                for info in zin.infolist():
                    if info.filename != binary:
                        zout.writestr(info, zin.read(info))
                launcher_info = zipfile.ZipInfo.from_file(launcher, binary)
                launcher_info.compress_type = zipfile.ZIP_DEFLATED
                zout.writestr(launcher_info, Path(launcher).read_bytes())
                for name, text in ((GUID_FILE, guid), (LAUNCH_FILE, launch_module)):
                    info = zipfile.ZipInfo("resources/" + name, description.date_time)
                    info.compress_type, info.external_attr = zipfile.ZIP_DEFLATED, 0o644 << 16
                    zout.writestr(info, text + "\n")
                for path in sorted(Path(runtime).rglob("*")) if runtime is not None else ():
                    if path.is_file():
                        info = zipfile.ZipInfo.from_file(path, PLATFORM_DIR + RUNTIME_DIR + "/"
                                                         + path.relative_to(runtime).as_posix())
                        info.compress_type = zipfile.ZIP_DEFLATED
                        zout.writestr(info, path.read_bytes())
            os.replace(tmp, fmu)
        except BaseException:
            os.unlink(tmp)
            raise
    return True
